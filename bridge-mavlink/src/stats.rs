//! Counters of one bridge and its one-line exit summary.

use starling_util::percentile;

/// Most latency samples kept (16 MB); later ones are counted but not stored.
const MAX_SAMPLES: usize = 2_000_000;

/// What one bridge did.
#[derive(Debug, Clone, Default)]
pub struct Stats {
    /// Setpoint messages sent to the autopilot.
    pub setpoints_sent: u64,
    /// Time covered by consecutive sends (gaps longer than 3 periods left out), s.
    streaming_s: f64,
    /// Intervals counted in `streaming_s`.
    intervals: u64,
    /// Time of the last send, s.
    last_send_s: Option<f64>,
    /// States published on Zenoh.
    pub states_published: u64,
    /// Setpoints rejected by validation.
    pub setpoints_rejected: u64,
    /// MAVLink receive → zenoh put done, s.
    latencies_s: Vec<f64>,
}

impl Stats {
    /// A setpoint sent at `now_s`; `period_s` is the stream period.
    pub fn sent(&mut self, now_s: f64, period_s: f64) {
        self.setpoints_sent += 1;
        if let Some(last) = self.last_send_s {
            let dt = now_s - last;
            if dt > 0.0 && dt < 3.0 * period_s {
                self.streaming_s += dt;
                self.intervals += 1;
            }
        }
        self.last_send_s = Some(now_s);
    }

    /// The stream rate achieved while streaming, Hz.
    pub fn stream_rate_hz(&self) -> Option<f64> {
        (self.streaming_s > 0.0).then(|| self.intervals as f64 / self.streaming_s)
    }

    /// A state published `latency_s` after its MAVLink message arrived.
    pub fn published(&mut self, latency_s: f64) {
        self.states_published += 1;
        if self.latencies_s.len() < MAX_SAMPLES {
            self.latencies_s.push(latency_s);
        }
    }

    /// The one-line summary.
    pub fn summary(&self, uav: u32) -> String {
        let mut l = self.latencies_s.clone();
        l.sort_by(f64::total_cmp);
        let us =
            |q: f64| percentile(&l, q).map_or("-".to_string(), |x| format!("{:.0} µs", x * 1e6));
        let rate = self
            .stream_rate_hz()
            .map_or("-".to_string(), |r| format!("{r:.1} Hz"));
        format!(
            "bridge-mavlink uav {uav}: setpoints sent {}, stream rate {rate}, states published {}, rejected setpoints {}, state latency p50 {} p99 {}",
            self.setpoints_sent,
            self.states_published,
            self.setpoints_rejected,
            us(0.5),
            us(0.99)
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rate_ignores_gaps() {
        let mut s = Stats::default();
        for i in 0..21 {
            s.sent(f64::from(i) * 0.05, 0.05);
        }
        // A 10 s pause (link lost), then 11 more.
        for i in 0..11 {
            s.sent(11.0 + f64::from(i) * 0.05, 0.05);
        }
        let r = s.stream_rate_hz().unwrap_or(0.0);
        // 30 intervals over 1.5 s = 20 Hz: the pause is left out.
        assert!((r - 20.0).abs() < 1e-9, "{r}");
        s.published(0.001);
        s.published(0.003);
        let line = s.summary(4);
        assert!(
            line.contains("uav 4") && line.contains("setpoints sent 32"),
            "{line}"
        );
        assert!(
            line.contains("p50 1000 µs") || line.contains("p50 3000 µs"),
            "{line}"
        );
        assert_eq!(percentile(&[], 0.5), None);
    }
}
