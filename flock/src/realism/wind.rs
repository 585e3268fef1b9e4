//! [`Wind`]: the steady wind, the shared gust field and each drone's gust (module docs
//! of [`crate::realism`]).

use nalgebra::Vector3;

use super::WindConfig;
use crate::rng::{derive_seed, Rng};

/// Seed label of the gusts.
const WIND_STREAM: u64 = 0x5749_4E44; // "WIND"

/// Wind of one episode: the steady wind, the shared gust field and each drone's gust.
#[derive(Debug, Clone)]
pub struct Wind {
    steady_enu: Vector3<f64>,
    /// Stationary std per axis (σ_h, σ_h, σ_v); zero: no gusts.
    sigma: Vector3<f64>,
    gusty: bool,
    /// a = e^(−dt/τ) and √(1 − a²).
    decay: f64,
    drive: f64,
    /// √ρ and √(1 − ρ).
    shared_weight: f64,
    own_weight: f64,
    shared: Vector3<f64>,
    shared_rng: Rng,
    /// The shared gust at each physics sub-step of the current tick.
    shared_seq: Vec<Vector3<f64>>,
    own: Vec<Vector3<f64>>,
    rngs: Vec<Rng>,
    substeps: usize,
}

fn gauss3(rng: &mut Rng, sigma: &Vector3<f64>) -> Vector3<f64> {
    let x = rng.normal();
    let y = rng.normal();
    let z = rng.normal();
    Vector3::new(sigma.x * x, sigma.y * y, sigma.z * z)
}

impl Wind {
    /// The wind of the episode with seed `episode_seed` for `drones` drones, stepped at
    /// `physics_dt_s` with `substeps` physics steps per control tick; `None` when there is
    /// neither steady wind nor gusts.
    pub fn new(
        c: &WindConfig,
        episode_seed: u64,
        drones: usize,
        physics_dt_s: f64,
        substeps: usize,
    ) -> Option<Self> {
        let speed = c
            .steady_speed_m_s
            .draw(episode_seed, "realism.wind.steady_speed_m_s");
        let toward = c
            .steady_toward_deg
            .draw(episode_seed, "realism.wind.steady_toward_deg")
            .to_radians();
        let sh = c
            .gust_std_m_s
            .draw(episode_seed, "realism.wind.gust_std_m_s");
        let sv = c
            .gust_vertical_std_m_s
            .draw(episode_seed, "realism.wind.gust_vertical_std_m_s");
        let tau = c
            .gust_time_constant_s
            .draw(episode_seed, "realism.wind.gust_time_constant_s");
        let rho = c
            .gust_shared_fraction
            .draw(episode_seed, "realism.wind.gust_shared_fraction");
        let gusty = sh > 0.0 || sv > 0.0;
        if speed <= 0.0 && !gusty {
            return None;
        }
        let sigma = Vector3::new(sh, sh, sv);
        let decay = (-physics_dt_s / tau).exp();
        let seed = derive_seed(episode_seed, &[WIND_STREAM]);
        let mut shared_rng = Rng::new(derive_seed(seed, &[u64::MAX]));
        let mut rngs: Vec<Rng> = (0..drones as u64)
            .map(|i| Rng::new(derive_seed(seed, &[i])))
            .collect();
        // Start every gust from its stationary law.
        let (shared, own) = if gusty {
            let shared = gauss3(&mut shared_rng, &sigma);
            let own = rngs.iter_mut().map(|r| gauss3(r, &sigma)).collect();
            (shared, own)
        } else {
            (Vector3::zeros(), vec![Vector3::zeros(); drones])
        };
        Some(Self {
            steady_enu: Vector3::new(speed * toward.cos(), speed * toward.sin(), 0.0),
            sigma,
            gusty,
            decay,
            drive: (1.0 - decay * decay).sqrt(),
            shared_weight: rho.sqrt(),
            own_weight: (1.0 - rho).sqrt(),
            shared,
            shared_rng,
            shared_seq: Vec::with_capacity(substeps),
            own,
            rngs,
            substeps,
        })
    }

    /// The steady wind (ENU, m/s).
    pub fn steady_enu(&self) -> Vector3<f64> {
        self.steady_enu
    }

    /// Advances the shared gust field through the physics sub-steps of a new control tick.
    pub fn begin_tick(&mut self) {
        self.shared_seq.clear();
        if !self.gusty {
            return;
        }
        let s = self.sigma * self.drive;
        for _ in 0..self.substeps {
            self.shared = self.shared * self.decay + gauss3(&mut self.shared_rng, &s);
            self.shared_seq.push(self.shared);
        }
    }

    /// The wind drone `i` meets at physics sub-step `substep` of this tick (ENU, m/s);
    /// advances drone i's own gust by one physics step. Call it once per drone and
    /// sub-step, after [`Wind::begin_tick`].
    pub fn next(&mut self, i: usize, substep: usize) -> Vector3<f64> {
        if !self.gusty {
            return self.steady_enu;
        }
        let s = self.sigma * self.drive;
        let g = self.own[i] * self.decay + gauss3(&mut self.rngs[i], &s);
        self.own[i] = g;
        let shared = self.shared_seq.get(substep).copied().unwrap_or(self.shared);
        self.steady_enu + shared * self.shared_weight + g * self.own_weight
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::super::{testing::stats, Param};
    use super::*;

    #[test]
    fn ou_gusts_have_the_stationary_std_and_the_autocorrelation_at_lag_tau() {
        // τ = 0.1 s at dt = 2 ms: n_τ = 50 samples per correlation time, φ = e^(−1/50).
        // For an AR(1) series of N samples the sample variance has relative std
        // √(2 (1 + φ²)/(1 − φ²) / N) = √(2·50/N); pooling the two horizontal axes of
        // N = 1e6 samples each gives 0.7 %, so the std is within 0.35 % (1σ): 2 % is > 5σ.
        // Bartlett's formula for the lag-L autocorrelation of AR(1), L = n_τ:
        // var ≈ [(1 + φ²)(1 − φ^(2L))/(1 − φ²) − 2 L φ^(2L)] / N = 29.7 / 2e6, sd 0.004:
        // a tolerance of 0.02 is 5σ.
        let c = WindConfig {
            gust_std_m_s: Param::Fixed(1.5),
            gust_vertical_std_m_s: Param::Fixed(0.5),
            gust_time_constant_s: Param::Fixed(0.1),
            ..WindConfig::default()
        };
        let mut w = Wind::new(&c, 42, 1, 0.002, 10).unwrap();
        assert_eq!(w.steady_enu(), Vector3::zeros());
        let n = 1_000_000;
        let (mut xs, mut ys, mut zs) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..n / 10 {
            w.begin_tick();
            for k in 0..10 {
                let g = w.next(0, k);
                xs.push(g.x);
                ys.push(g.y);
                zs.push(g.z);
            }
        }
        let lag = 50;
        let (mx, vx, cx) = stats(&xs, lag);
        let (my, vy, cy) = stats(&ys, lag);
        let (_, vz, _) = stats(&zs, lag);
        let std_h = ((vx + vy) / 2.0).sqrt();
        assert!((std_h - 1.5).abs() < 0.02 * 1.5, "horizontal std {std_h}");
        assert!(
            (vz.sqrt() - 0.5).abs() < 0.02 * 0.5,
            "vertical std {}",
            vz.sqrt()
        );
        // Mean: sd of the mean of an AR(1) is σ √(n_τ·2/N) = 1.5·0.01 = 0.015 per axis.
        assert!(mx.abs() < 0.075 && my.abs() < 0.075, "{mx} {my}");
        let rho = (cx + cy) / (vx + vy);
        assert!(
            (rho - (-1.0f64).exp()).abs() < 0.02,
            "autocorrelation {rho}"
        );
    }

    #[test]
    fn shared_gusts_correlate_drones_as_configured() {
        // Two drones, ρ = 0.6: corr(g_0, g_1) = ρ at equal times, each std σ. With τ =
        // 0.1 s and 2e5 samples (4000 correlation times), the correlation estimate has
        // sd ≈ (1 − ρ²)√(n_τ/N)·√2 ≈ 0.64·0.016·1.4 = 0.014: 0.07 is 5σ.
        let c = WindConfig {
            gust_std_m_s: Param::Fixed(1.0),
            gust_time_constant_s: Param::Fixed(0.1),
            gust_shared_fraction: Param::Fixed(0.6),
            steady_speed_m_s: Param::Fixed(2.0),
            steady_toward_deg: Param::Fixed(90.0),
            ..WindConfig::default()
        };
        let mut w = Wind::new(&c, 5, 2, 0.002, 10).unwrap();
        let steady = w.steady_enu();
        assert!(
            (steady - Vector3::new(0.0, 2.0, 0.0)).norm() < 1e-12,
            "{steady}"
        );
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for _ in 0..20_000 {
            w.begin_tick();
            for k in 0..10 {
                a.push(w.next(0, k).x);
                b.push(w.next(1, k).x);
            }
        }
        let (ma, va, _) = stats(&a, 1);
        let (mb, vb, _) = stats(&b, 1);
        let cov = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x - ma) * (y - mb))
            .sum::<f64>()
            / a.len() as f64;
        let corr = cov / (va * vb).sqrt();
        assert!((corr - 0.6).abs() < 0.07, "{corr}");
        assert!((va.sqrt() - 1.0).abs() < 0.1 && (vb.sqrt() - 1.0).abs() < 0.1);
        // No gusts and no steady wind: no wind at all.
        assert!(Wind::new(&WindConfig::default(), 5, 2, 0.002, 10).is_none());
    }
}
