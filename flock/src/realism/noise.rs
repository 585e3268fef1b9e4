//! [`StateNoise`], [`EstimateError`] and [`ScanNoise`]: what a drone's estimator and
//! range sensor get wrong (module docs of [`crate::realism`]); pure functions of (episode
//! seed, tick, drone ids), shared by the in-process env and the distributed agent.

use nalgebra::Vector3;

use super::{hash_normal, NoiseConfig, Param, ScanConfig};
use crate::dynamics::QuadState;
use crate::obs::Observation;
use crate::rng::{derive_seed, hash_uniform};
use crate::world::Corridor;

/// Seed label of the own-state estimate errors.
const ESTIMATE_STREAM: u64 = 0x4553_544D; // "ESTM"
/// Seed label of the neighbour-state noise.
const NEIGHBOUR_STREAM: u64 = 0x4E42_5253; // "NBRS"
/// Seed label of the scan noise and dropout.
const SCAN_STREAM: u64 = 0x5343_414E; // "SCAN"

/// The own-state estimate and neighbour-state noise of one episode (module docs). Pure
/// given the episode seed: an in-process environment and a distributed agent build the
/// same noise from the same scenario and seed.
#[derive(Debug, Clone, PartialEq)]
pub struct StateNoise {
    position_std_m: f64,
    position_bias_std_m: f64,
    velocity_std_m_s: f64,
    velocity_bias_std_m_s: f64,
    /// a = e^(−dt_control/τ_bias) and √(1 − a²).
    decay: f64,
    drive: f64,
    neighbour_position_std_m: f64,
    neighbour_velocity_std_m_s: f64,
    own_seed: u64,
    neighbour_seed: u64,
}

impl StateNoise {
    /// The noise of the episode with seed `episode_seed` (estimates sampled every
    /// `control_dt_s`); `None` when every std is zero.
    pub fn new(c: &NoiseConfig, episode_seed: u64, control_dt_s: f64) -> Option<Self> {
        let d = |p: &Param, k: &str| p.draw(episode_seed, k);
        let tau = d(
            &c.bias_time_constant_s,
            "realism.noise.bias_time_constant_s",
        );
        let decay = (-control_dt_s / tau).exp();
        let n = Self {
            position_std_m: d(&c.position_std_m, "realism.noise.position_std_m"),
            position_bias_std_m: d(&c.position_bias_std_m, "realism.noise.position_bias_std_m"),
            velocity_std_m_s: d(&c.velocity_std_m_s, "realism.noise.velocity_std_m_s"),
            velocity_bias_std_m_s: d(
                &c.velocity_bias_std_m_s,
                "realism.noise.velocity_bias_std_m_s",
            ),
            decay,
            drive: (1.0 - decay * decay).sqrt(),
            neighbour_position_std_m: d(
                &c.neighbour_position_std_m,
                "realism.noise.neighbour_position_std_m",
            ),
            neighbour_velocity_std_m_s: d(
                &c.neighbour_velocity_std_m_s,
                "realism.noise.neighbour_velocity_std_m_s",
            ),
            own_seed: derive_seed(episode_seed, &[ESTIMATE_STREAM]),
            neighbour_seed: derive_seed(episode_seed, &[NEIGHBOUR_STREAM]),
        };
        (n.has_own() || n.has_neighbour()).then_some(n)
    }

    /// Whether the own-state estimate is noisy.
    pub fn has_own(&self) -> bool {
        self.position_std_m > 0.0 || self.position_bias_std_m > 0.0 || self.has_velocity()
    }

    /// Whether the own velocity estimate (what the controller flies on) is noisy.
    pub fn has_velocity(&self) -> bool {
        self.velocity_std_m_s > 0.0 || self.velocity_bias_std_m_s > 0.0
    }

    /// Whether received neighbour states are noisy.
    pub fn has_neighbour(&self) -> bool {
        self.neighbour_position_std_m > 0.0 || self.neighbour_velocity_std_m_s > 0.0
    }

    /// Drone `drone`'s estimate error before its first tick (call
    /// [`EstimateError::advance_to`]).
    pub fn estimate(&self, drone: usize) -> EstimateError {
        EstimateError {
            drone: drone as u64,
            next_tick: 0,
            position_bias_m: Vector3::zeros(),
            velocity_bias_m_s: Vector3::zeros(),
            position_m: Vector3::zeros(),
            velocity_m_s: Vector3::zeros(),
        }
    }

    /// Applies the noise to observation `o`, built from the true state `truth` of its
    /// drone at `tick` (the estimate error `err` already advanced to `tick`): the own part
    /// is rebuilt from the estimate (with `corridor` and `goal`, as
    /// [`Observation::reset_from_state`] does), the neighbours' relative states get their
    /// link noise. Rays are left alone ([`ScanNoise`]).
    pub fn apply(
        &self,
        o: &mut Observation,
        truth: &QuadState,
        err: &EstimateError,
        tick: u64,
        corridor: &Corridor,
        goal: &Vector3<f64>,
    ) {
        if self.has_own() {
            let mut est = *truth;
            est.position_enu += err.position_m;
            est.velocity_enu += err.velocity_m_s;
            let neighbours = std::mem::take(&mut o.neighbours);
            let rays = std::mem::take(&mut o.rays_m);
            o.reset_from_state(o.id, o.active, &est, corridor, goal);
            o.neighbours = neighbours;
            o.rays_m = rays;
        }
        if self.has_neighbour() {
            let (sp, sv) = (
                self.neighbour_position_std_m,
                self.neighbour_velocity_std_m_s,
            );
            let receiver = o.id as u64;
            for n in &mut o.neighbours {
                let link = (receiver << 32) | n.id as u64;
                let z = |c: u64| hash_normal(self.neighbour_seed, tick, link, c);
                n.rel_position_enu += Vector3::new(z(0), z(1), z(2)) * sp;
                n.rel_velocity_enu += Vector3::new(z(3), z(4), z(5)) * sv;
                n.distance_m = n.rel_position_enu.norm();
            }
        }
    }
}

/// One drone's own-state estimate error (bias + white noise, per axis), sampled per
/// control tick from [`StateNoise`]; a pure function of (episode seed, drone, tick).
#[derive(Debug, Clone, PartialEq)]
pub struct EstimateError {
    drone: u64,
    next_tick: u64,
    position_bias_m: Vector3<f64>,
    velocity_bias_m_s: Vector3<f64>,
    position_m: Vector3<f64>,
    velocity_m_s: Vector3<f64>,
}

impl EstimateError {
    /// Advances the error to `tick` (through every tick not yet sampled; an earlier or
    /// the same tick changes nothing).
    pub fn advance_to(&mut self, noise: &StateNoise, tick: u64) {
        while self.next_tick <= tick {
            let t = self.next_tick;
            let z = |c: u64| hash_normal(noise.own_seed, t, self.drone, c);
            let zp = Vector3::new(z(0), z(1), z(2));
            let zv = Vector3::new(z(3), z(4), z(5));
            if t == 0 {
                // Start from the stationary law of the bias.
                self.position_bias_m = zp * noise.position_bias_std_m;
                self.velocity_bias_m_s = zv * noise.velocity_bias_std_m_s;
            } else {
                self.position_bias_m = self.position_bias_m * noise.decay
                    + zp * (noise.position_bias_std_m * noise.drive);
                self.velocity_bias_m_s = self.velocity_bias_m_s * noise.decay
                    + zv * (noise.velocity_bias_std_m_s * noise.drive);
            }
            self.position_m =
                self.position_bias_m + Vector3::new(z(6), z(7), z(8)) * noise.position_std_m;
            self.velocity_m_s =
                self.velocity_bias_m_s + Vector3::new(z(9), z(10), z(11)) * noise.velocity_std_m_s;
            self.next_tick += 1;
        }
    }

    /// Position estimate minus truth (ENU, m) at the last tick advanced to.
    pub fn position_m(&self) -> Vector3<f64> {
        self.position_m
    }

    /// Velocity estimate minus truth (ENU, m/s) at the last tick advanced to.
    pub fn velocity_m_s(&self) -> Vector3<f64> {
        self.velocity_m_s
    }

    /// The slowly varying part of the position error (m).
    pub fn position_bias_m(&self) -> Vector3<f64> {
        self.position_bias_m
    }
}

/// Scan noise and dropout of one episode (module docs), a pure function of (episode
/// seed, tick, drone, ray).
#[derive(Debug, Clone, PartialEq)]
pub struct ScanNoise {
    range_std_m: f64,
    dropout: f64,
    seed: u64,
}

impl ScanNoise {
    /// The scan noise of the episode with seed `episode_seed`; `None` when off.
    pub fn new(c: &ScanConfig, episode_seed: u64) -> Option<Self> {
        let n = Self {
            range_std_m: c.range_std_m.draw(episode_seed, "realism.scan.range_std_m"),
            dropout: c.dropout.draw(episode_seed, "realism.scan.dropout"),
            seed: derive_seed(episode_seed, &[SCAN_STREAM]),
        };
        (n.range_std_m > 0.0 || n.dropout > 0.0).then_some(n)
    }

    /// Applies noise and dropout to the rays of `o` at `tick` (range `d_scan_m`).
    pub fn apply(&self, o: &mut Observation, tick: u64, d_scan_m: f64) {
        let id = o.id as u64;
        for (k, r) in o.rays_m.iter_mut().enumerate() {
            let k = k as u64;
            if self.dropout > 0.0 && hash_uniform(self.seed, tick, id, 2 * k) < self.dropout {
                *r = d_scan_m;
            } else if self.range_std_m > 0.0 && *r < d_scan_m {
                let z = hash_normal(self.seed, tick, id, 2 * k + 1);
                *r = (*r + self.range_std_m * z).clamp(0.0, d_scan_m);
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::super::testing::stats;
    use super::*;

    #[test]
    fn own_state_error_is_bias_plus_white_with_the_configured_stats() {
        // Bias σ_b = 0.3 m with τ = 1 s at 50 Hz (φ = e^(−0.02), n_τ = 50), white σ_w =
        // 0.1 m. Var(e) = σ_b² + σ_w² = 0.1; Cov(e_k, e_{k+L}) = σ_b² e^(−L/50) for L ≥ 1.
        // Over 3 axes × 4e5 ticks (24,000 correlation times) the variance has relative sd
        // √(2·50/1.2e6) ≈ 0.9 %: 5 % tolerance. The lag-50 covariance / σ_b² should be
        // e^(−1); its sd is ≈ 0.006: tolerance 0.03.
        let c = NoiseConfig {
            position_std_m: Param::Fixed(0.1),
            position_bias_std_m: Param::Fixed(0.3),
            bias_time_constant_s: Param::Fixed(1.0),
            velocity_std_m_s: Param::Fixed(0.05),
            ..NoiseConfig::default()
        };
        let n = StateNoise::new(&c, 9, 0.02).unwrap();
        assert!(n.has_own() && n.has_velocity() && !n.has_neighbour());
        let mut e = n.estimate(3);
        let ticks = 400_000u64;
        let mut axes = [Vec::new(), Vec::new(), Vec::new()];
        let mut white_v = Vec::new();
        for t in 0..ticks {
            e.advance_to(&n, t);
            let p = e.position_m();
            for (k, ax) in axes.iter_mut().enumerate() {
                ax.push(p[k]);
            }
            white_v.push(e.velocity_m_s().x);
        }
        let (mut var, mut cov) = (0.0, 0.0);
        for ax in &axes {
            let (_, v, c) = stats(ax, 50);
            var += v / 3.0;
            cov += c / 3.0;
        }
        assert!((var - 0.1).abs() < 0.05 * 0.1, "variance {var}");
        let r = cov / 0.09;
        assert!(
            (r - (-1.0f64).exp()).abs() < 0.03,
            "bias autocorrelation {r}"
        );
        // The velocity error is white (no bias configured): std 0.05, no lag-1 memory
        // (sd of the lag-1 correlation 1/√N = 0.0016).
        let (_, v, c1) = stats(&white_v, 1);
        assert!((v.sqrt() - 0.05).abs() < 0.02 * 0.05, "{}", v.sqrt());
        assert!((c1 / v).abs() < 0.01, "{}", c1 / v);
        // Pure in (seed, drone, tick): a fresh error advanced straight to the last tick
        // equals the one advanced tick by tick; another drone differs.
        let mut f = n.estimate(3);
        f.advance_to(&n, ticks - 1);
        assert_eq!(f, e);
        let mut g = n.estimate(4);
        g.advance_to(&n, ticks - 1);
        assert_ne!(g.position_m(), e.position_m());
        // Advancing to an earlier tick changes nothing.
        f.advance_to(&n, 5);
        assert_eq!(f, e);
    }

    #[test]
    fn scan_dropout_rate_matches_p_and_noise_is_clamped() {
        let c = ScanConfig {
            range_std_m: Param::Fixed(0.5),
            dropout: Param::Fixed(0.2),
        };
        let s = ScanNoise::new(&c, 1).unwrap();
        let d_scan = 6.0;
        let (mut dropped, mut total, mut hits) = (0usize, 0usize, Vec::new());
        for tick in 0..5000u64 {
            let mut o = Observation {
                id: 2,
                active: true,
                rays_m: vec![3.0; 20],
                ..Observation::default()
            };
            o.rays_m[19] = 0.1; // close hit: noise must clamp at 0
            s.apply(&mut o, tick, d_scan);
            for (k, &r) in o.rays_m.iter().enumerate() {
                assert!((0.0..=d_scan).contains(&r), "{r}");
                total += 1;
                if r == d_scan {
                    dropped += 1;
                } else if k < 19 {
                    hits.push(r - 3.0);
                }
            }
        }
        // Binomial: N = 1e5, p = 0.2, sd = √(p(1−p)/N) = 0.0013 (a noisy hit at 3 m
        // reaching 6 m is a 6σ event, negligible): 0.007 is 5σ.
        let p = dropped as f64 / total as f64;
        assert!((p - 0.2).abs() < 0.007, "dropout {p}");
        let (m, v, _) = stats(&hits, 1);
        assert!(
            m.abs() < 0.01 && (v.sqrt() - 0.5).abs() < 0.01,
            "{m} {}",
            v.sqrt()
        );
        // A ray that saw nothing stays "nothing seen".
        let mut o = Observation {
            rays_m: vec![d_scan; 50],
            ..Observation::default()
        };
        s.apply(&mut o, 7, d_scan);
        assert!(o.rays_m.iter().all(|&r| r == d_scan));
        assert!(ScanNoise::new(&ScanConfig::default(), 1).is_none());
    }
}
