//! Realism: wind, state-estimate noise, scan noise and dropout, airframe variation per
//! episode, and the per-episode draws of domain randomization. Everything is off by
//! default, and off means bit for bit the perfect world of a scenario without `[realism]`.
//!
//! # Keys (`[realism]` of a scenario; every number a [`Param`])
//!
//! | table | key | default | meaning |
//! |---|---|---|---|
//! | `wind` | `steady_speed_m_s` | 0 | steady horizontal wind speed, shared by all drones |
//! | `wind` | `steady_toward_deg` | 0 | direction the steady wind blows *toward*, ENU degrees counter-clockwise from east |
//! | `wind` | `gust_std_m_s` | 0 | stationary std of the horizontal gust velocity, per axis |
//! | `wind` | `gust_vertical_std_m_s` | 0 | stationary std of the vertical gust velocity |
//! | `wind` | `gust_time_constant_s` | 2 | correlation time τ of the gusts |
//! | `wind` | `gust_shared_fraction` | 0 | share ρ of the gust variance common to all drones |
//! | `noise` | `position_std_m`, `velocity_std_m_s` | 0 | white noise of the own-state estimate, per axis |
//! | `noise` | `position_bias_std_m`, `velocity_bias_std_m_s` | 0 | stationary std of the estimate's slowly varying bias, per axis |
//! | `noise` | `bias_time_constant_s` | 60 | correlation time of that bias |
//! | `noise` | `neighbour_position_std_m`, `neighbour_velocity_std_m_s` | 0 | white noise on each neighbour's relative position and velocity as received |
//! | `scan` | `range_std_m` | 0 | Gaussian noise on the range of a ray that hits something |
//! | `scan` | `dropout` | 0 | probability that a ray returns nothing (reads d_scan) |
//! | `airframe` | `mass_spread`, `thrust_spread`, `drag_spread` | 0 | per drone and episode, the mass, k_t and k_d are scaled by a factor uniform in [1 − s, 1 + s] |
//!
//! # Models
//!
//! * **Wind** enters the rigid body as aerodynamic drag on the air-relative velocity,
//!   `F = −k_d (v − w)` ([`crate::dynamics::step_in_wind`]), with the airframe's own linear
//!   drag k_d, at the physics rate. `w_i = w_steady + √ρ g_shared + √(1−ρ) g_i`: the steady
//!   wind and a shared gust field are common to the swarm, each drone adds its own gust.
//!   Every gust is an Ornstein–Uhlenbeck process per axis, integrated exactly over the
//!   physics step: `g ← a g + σ √(1 − a²) z`, `a = e^(−dt/τ)`, started from its stationary
//!   law; its stationary std is σ and its autocorrelation `e^(−lag/τ)`. A mix of independent
//!   OU processes of the same τ is again one, so `w_i − w_steady` has std σ and
//!   autocorrelation `e^(−lag/τ)` for any ρ.
//! * **State estimate** (GPS/EKF-like): drone i's estimate error is a bias (OU per axis,
//!   time constant `bias_time_constant_s`, stationary std `*_bias_std`) plus white noise
//!   (`*_std`), sampled once per control tick ([`EstimateError`]). The observation's own
//!   part (velocity, corridor offsets, goal direction and distance) is built from the
//!   estimate, and the cascade controller flies on it too, as a real autopilot does: its
//!   velocity loop sees the true velocity plus the tick's velocity error (held over the
//!   tick's physics sub-steps); attitude and body rates stay true (IMU-grade). Neighbours
//!   are selected (range d_com, K nearest, loss) on true positions — radio reach is
//!   physical — and each received relative position and velocity gets white noise
//!   (`neighbour_*`, per tick, receiver, sender and axis); the own-estimate error does not
//!   enter relative states (nearby GPS receivers share most of their error). The distance
//!   is recomputed from the noisy relative position; the order stays the true one.
//! * **Scan**: a ray is dropped with probability `dropout` (reads d_scan, "nothing seen");
//!   a ray that hits something gets Gaussian range noise, clamped to [0, d_scan]. A ray that
//!   hits nothing keeps reading d_scan (no return, no range to corrupt).
//! * **Airframe**: the plant's mass, thrust coefficient and linear drag are scaled per
//!   drone; the controller keeps the nominal airframe (it does not know the true mass),
//!   the inertia stays nominal.
//!
//! Truth stays truth: collisions, separation, corridor, arrival, metrics and the reward are
//! computed on true states and noise-free sensing; only what a drone observes is noisy.
//! Every draw is a function of the episode seed (streams of [`crate::rng::derive_seed`]);
//! the observation noise is a pure function of (episode seed, tick, drone ids), so a
//! distributed agent applies exactly the same noise ([`StateNoise`], [`EstimateError`]).
//!
//! # Domain randomization
//! Each key above, and `[sensing] packet_loss` and `delay_ticks`, is a fixed value or a
//! range `[lo, hi]` from which each episode draws uniformly ([`Param::draw`], keyed by the
//! episode seed and the dotted key name, so adding a key never changes another's draw).
//!
//! ```
//! let text = std::fs::read_to_string("../configs/scenarios/obstacles-5.toml").unwrap()
//!     + "\n[realism.wind]\nsteady_speed_m_s = [0.0, 4.0]\n";
//! let s = flock::scenario::Scenario::parse(&text, std::path::Path::new("x.toml")).unwrap();
//! let env = flock::env::Env::new(&s, 7);
//! let w = env.realism().steady_wind_enu().unwrap();
//! assert!(w.norm() < 4.0);
//! ```

mod noise;
mod param;
mod wind;

pub use noise::{EstimateError, ScanNoise, StateNoise};
pub use param::{IntParam, Param};
pub use wind::Wind;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::airframe::{Airframe, GRAVITY_M_S2};
use crate::dynamics::QuadState;
use crate::error::{Check, ConfigError};
use crate::obs::Observation;
use crate::rng::{derive_seed, splitmix64, Rng};
use crate::world::Corridor;

/// Seed label of the airframe factors.
const AIRFRAME_STREAM: u64 = 0x4149_5246; // "AIRF"

/// A uniform number in [0, 1) from 64 random bits.
#[inline]
pub(crate) fn unit(h: u64) -> f64 {
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// A standard normal from a hash of `(seed, a, b, c)` (Box–Muller on two hashed uniforms):
/// no state, so the value does not depend on the order of the calls.
#[inline]
pub fn hash_normal(seed: u64, a: u64, b: u64, c: u64) -> f64 {
    let h = splitmix64(splitmix64(splitmix64(seed ^ a) ^ b) ^ c);
    let u1 = 1.0 - unit(h);
    let u2 = unit(splitmix64(h));
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The `[realism]` table of a scenario: everything off by default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RealismConfig {
    /// Steady wind and gusts.
    pub wind: WindConfig,
    /// Noise on the own-state estimate and on neighbours' shared states.
    pub noise: NoiseConfig,
    /// Noise and dropout on the range scan.
    pub scan: ScanConfig,
    /// Airframe variation per episode and drone.
    pub airframe: AirframeVariationConfig,
}

/// `[realism.wind]` (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WindConfig {
    /// Steady horizontal wind speed (m/s), 0..=30.
    pub steady_speed_m_s: Param,
    /// Direction the steady wind blows toward (ENU degrees from east, counter-clockwise),
    /// −360..=360.
    pub steady_toward_deg: Param,
    /// Stationary std of each horizontal gust component (m/s), 0..=10.
    pub gust_std_m_s: Param,
    /// Stationary std of the vertical gust component (m/s), 0..=10.
    pub gust_vertical_std_m_s: Param,
    /// Gust correlation time τ (s), 0.01..=600 (default 2).
    pub gust_time_constant_s: Param,
    /// Share of the gust variance common to all drones, 0..=1 (0: independent gusts).
    pub gust_shared_fraction: Param,
}

impl Default for WindConfig {
    fn default() -> Self {
        Self {
            steady_speed_m_s: Param::Fixed(0.0),
            steady_toward_deg: Param::Fixed(0.0),
            gust_std_m_s: Param::Fixed(0.0),
            gust_vertical_std_m_s: Param::Fixed(0.0),
            gust_time_constant_s: Param::Fixed(2.0),
            gust_shared_fraction: Param::Fixed(0.0),
        }
    }
}

/// `[realism.noise]` (see the module docs). Stds are per axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseConfig {
    /// White noise on the own position estimate (m), 0..=10.
    pub position_std_m: Param,
    /// Stationary std of the own position bias (m), 0..=10.
    pub position_bias_std_m: Param,
    /// White noise on the own velocity estimate (m/s), 0..=5.
    pub velocity_std_m_s: Param,
    /// Stationary std of the own velocity bias (m/s), 0..=5.
    pub velocity_bias_std_m_s: Param,
    /// Correlation time of both biases (s), 0.01..=3600 (default 60).
    pub bias_time_constant_s: Param,
    /// White noise on a received neighbour's relative position (m), 0..=10.
    pub neighbour_position_std_m: Param,
    /// White noise on a received neighbour's relative velocity (m/s), 0..=5.
    pub neighbour_velocity_std_m_s: Param,
}

impl Default for NoiseConfig {
    fn default() -> Self {
        Self {
            position_std_m: Param::Fixed(0.0),
            position_bias_std_m: Param::Fixed(0.0),
            velocity_std_m_s: Param::Fixed(0.0),
            velocity_bias_std_m_s: Param::Fixed(0.0),
            bias_time_constant_s: Param::Fixed(60.0),
            neighbour_position_std_m: Param::Fixed(0.0),
            neighbour_velocity_std_m_s: Param::Fixed(0.0),
        }
    }
}

/// `[realism.scan]` (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct ScanConfig {
    /// Std of the range noise of a ray that hits something (m), 0..=100.
    pub range_std_m: Param,
    /// Probability that a ray is dropped (reads d_scan), 0..=1.
    pub dropout: Param,
}

/// `[realism.airframe]`: relative spreads, each 0..=0.2 ("a few %").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct AirframeVariationConfig {
    /// Mass factor in [1 − s, 1 + s].
    pub mass_spread: Param,
    /// Thrust coefficient factor in [1 − s, 1 + s].
    pub thrust_spread: Param,
    /// Linear drag factor in [1 − s, 1 + s].
    pub drag_spread: Param,
}

/// Validates `[realism]`; errors name `file` and the dotted key.
pub(crate) fn validate(c: &RealismConfig, file: &std::path::Path) -> Result<(), ConfigError> {
    let ck = Check { file };
    let w = &c.wind;
    w.steady_speed_m_s
        .check(&ck, "realism.wind.steady_speed_m_s", 0.0, 30.0)?;
    w.steady_toward_deg
        .check(&ck, "realism.wind.steady_toward_deg", -360.0, 360.0)?;
    w.gust_std_m_s
        .check(&ck, "realism.wind.gust_std_m_s", 0.0, 10.0)?;
    w.gust_vertical_std_m_s
        .check(&ck, "realism.wind.gust_vertical_std_m_s", 0.0, 10.0)?;
    w.gust_time_constant_s
        .check(&ck, "realism.wind.gust_time_constant_s", 0.01, 600.0)?;
    w.gust_shared_fraction
        .check(&ck, "realism.wind.gust_shared_fraction", 0.0, 1.0)?;
    let n = &c.noise;
    for (k, p, hi) in [
        ("realism.noise.position_std_m", &n.position_std_m, 10.0),
        (
            "realism.noise.position_bias_std_m",
            &n.position_bias_std_m,
            10.0,
        ),
        ("realism.noise.velocity_std_m_s", &n.velocity_std_m_s, 5.0),
        (
            "realism.noise.velocity_bias_std_m_s",
            &n.velocity_bias_std_m_s,
            5.0,
        ),
        (
            "realism.noise.neighbour_position_std_m",
            &n.neighbour_position_std_m,
            10.0,
        ),
        (
            "realism.noise.neighbour_velocity_std_m_s",
            &n.neighbour_velocity_std_m_s,
            5.0,
        ),
    ] {
        p.check(&ck, k, 0.0, hi)?;
    }
    n.bias_time_constant_s
        .check(&ck, "realism.noise.bias_time_constant_s", 0.01, 3600.0)?;
    c.scan
        .range_std_m
        .check(&ck, "realism.scan.range_std_m", 0.0, 100.0)?;
    c.scan
        .dropout
        .check(&ck, "realism.scan.dropout", 0.0, 1.0)?;
    let a = &c.airframe;
    a.mass_spread
        .check(&ck, "realism.airframe.mass_spread", 0.0, 0.2)?;
    a.thrust_spread
        .check(&ck, "realism.airframe.thrust_spread", 0.0, 0.2)?;
    a.drag_spread
        .check(&ck, "realism.airframe.drag_spread", 0.0, 0.2)?;
    Ok(())
}

/// Checks that the heaviest, weakest drone the spreads allow can still lift itself with
/// the margin [`Airframe::from_config`] demands (max thrust > 1.05 × weight).
pub(crate) fn check_airframe(
    c: &AirframeVariationConfig,
    af: &Airframe,
    file: &std::path::Path,
) -> Result<(), ConfigError> {
    let (m, t) = (1.0 + c.mass_spread.max(), 1.0 - c.thrust_spread.max());
    let thrust = af.max_collective_thrust_n() * t;
    let weight = af.mass_kg() * m * GRAVITY_M_S2;
    if thrust <= 1.05 * weight {
        return Err(ConfigError::invalid(
            file,
            "realism.airframe.thrust_spread",
            format!(
                "the weakest, heaviest drone (thrust x{t}, mass x{m}) has {thrust} N of thrust for a weight of {weight} N: needs more than 1.05 x weight"
            ),
        ));
    }
    Ok(())
}

/// Per-drone airframe factors of one episode (plant = nominal × factor).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AirframeFactors {
    /// Mass factor.
    pub mass: f64,
    /// Thrust-coefficient factor.
    pub thrust: f64,
    /// Linear-drag factor.
    pub drag: f64,
}

impl AirframeFactors {
    /// Drone `drone`'s factors in the episode with seed `episode_seed`: spreads drawn per
    /// episode, factors uniform in [1 − s, 1 + s) per drone.
    pub fn draw(c: &AirframeVariationConfig, episode_seed: u64, drone: usize) -> Self {
        let sm = c
            .mass_spread
            .draw(episode_seed, "realism.airframe.mass_spread");
        let st = c
            .thrust_spread
            .draw(episode_seed, "realism.airframe.thrust_spread");
        let sd = c
            .drag_spread
            .draw(episode_seed, "realism.airframe.drag_spread");
        let mut r = Rng::new(derive_seed(episode_seed, &[AIRFRAME_STREAM, drone as u64]));
        let mut f = |s: f64| 1.0 + s * (2.0 * r.uniform() - 1.0);
        Self {
            mass: f(sm),
            thrust: f(st),
            drag: f(sd),
        }
    }

    /// No variation.
    pub fn is_nominal(&self) -> bool {
        self.mass == 1.0 && self.thrust == 1.0 && self.drag == 1.0
    }
}

/// Everything realism needs during one episode of [`crate::env::Env`].
#[derive(Debug, Clone)]
pub struct Realism {
    wind: Option<Wind>,
    factors: Vec<AirframeFactors>,
    /// One plant airframe per drone, empty without airframe variation.
    plants: Vec<Airframe>,
    state_noise: Option<StateNoise>,
    estimates: Vec<EstimateError>,
    scan_noise: Option<ScanNoise>,
}

impl Realism {
    /// The realism of `scenario`'s episode with seed `episode_seed` for `drones` drones.
    pub fn new(scenario: &crate::scenario::Scenario, episode_seed: u64, drones: usize) -> Self {
        let c = &scenario.config.realism;
        let wind = Wind::new(
            &c.wind,
            episode_seed,
            drones,
            scenario.physics_dt_s(),
            scenario.substeps(),
        );
        let factors: Vec<AirframeFactors> = (0..drones)
            .map(|i| AirframeFactors::draw(&c.airframe, episode_seed, i))
            .collect();
        let plants = if factors.iter().all(AirframeFactors::is_nominal) {
            Vec::new()
        } else {
            factors
                .iter()
                .map(|f| scenario.airframe.scaled(f.mass, f.thrust, f.drag))
                .collect()
        };
        let state_noise = StateNoise::new(&c.noise, episode_seed, scenario.control_dt_s());
        let estimates = match &state_noise {
            Some(n) if n.has_own() => (0..drones).map(|i| n.estimate(i)).collect(),
            _ => Vec::new(),
        };
        Self {
            wind,
            factors,
            plants,
            state_noise,
            estimates,
            scan_noise: ScanNoise::new(&c.scan, episode_seed),
        }
    }

    /// Whether anything changes the physics (wind, airframe variation, or a noisy
    /// velocity estimate the controller flies on).
    pub fn affects_physics(&self) -> bool {
        self.wind.is_some()
            || !self.plants.is_empty()
            || self
                .state_noise
                .as_ref()
                .is_some_and(StateNoise::has_velocity)
    }

    /// The episode's steady wind (ENU, m/s), `None` without wind.
    pub fn steady_wind_enu(&self) -> Option<Vector3<f64>> {
        self.wind.as_ref().map(Wind::steady_enu)
    }

    /// Each drone's airframe factors.
    pub fn airframe_factors(&self) -> &[AirframeFactors] {
        &self.factors
    }

    /// Drone `i`'s plant airframe, `None` when it is the scenario's.
    pub fn plant(&self, i: usize) -> Option<&Airframe> {
        self.plants.get(i)
    }

    /// Drone `i`'s own-state estimate error, `None` without own-state noise.
    pub fn estimate_error(&self, i: usize) -> Option<&EstimateError> {
        self.estimates.get(i)
    }

    /// The velocity error the controller of drone `i` flies with this tick.
    pub(crate) fn velocity_error(&self, i: usize) -> Option<Vector3<f64>> {
        match &self.state_noise {
            Some(n) if n.has_velocity() => self.estimates.get(i).map(EstimateError::velocity_m_s),
            _ => None,
        }
    }

    /// Starts a control tick's physics.
    pub(crate) fn begin_tick(&mut self) {
        if let Some(w) = &mut self.wind {
            w.begin_tick();
        }
    }

    /// The wind at drone `i`'s physics sub-step `k` (advances its gust).
    pub(crate) fn wind_next(&mut self, i: usize, k: usize) -> Option<Vector3<f64>> {
        self.wind.as_mut().map(|w| w.next(i, k))
    }

    /// Applies observation noise to the active observations of `tick`, built from the
    /// true `states`.
    pub(crate) fn observe(
        &mut self,
        tick: u64,
        obs: &mut [Observation],
        states: &[QuadState],
        corridor: &Corridor,
        goal: &Vector3<f64>,
        d_scan_m: f64,
    ) {
        if self.state_noise.is_none() && self.scan_noise.is_none() {
            return;
        }
        for (i, o) in obs.iter_mut().enumerate() {
            if !o.active {
                continue;
            }
            if let Some(n) = &self.state_noise {
                let zero = n.estimate(i);
                let err = match self.estimates.get_mut(i) {
                    Some(e) => {
                        e.advance_to(n, tick);
                        &*e
                    }
                    None => &zero,
                };
                n.apply(o, &states[i], err, tick, corridor, goal);
            }
            if let Some(s) = &self.scan_noise {
                s.apply(o, tick, d_scan_m);
            }
        }
    }
}

#[cfg(test)]
pub(crate) mod testing {
    /// Mean, variance and autocovariance at `lag` of `xs`.
    pub fn stats(xs: &[f64], lag: usize) -> (f64, f64, f64) {
        let n = xs.len() as f64;
        let m = xs.iter().sum::<f64>() / n;
        let v = xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n;
        let c = xs
            .windows(lag + 1)
            .map(|w| (w[0] - m) * (w[lag] - m))
            .sum::<f64>()
            / (xs.len() - lag) as f64;
        (m, v, c)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn airframe_factors_lie_within_the_spread_and_are_deterministic_per_seed() {
        let c = AirframeVariationConfig {
            mass_spread: Param::Fixed(0.05),
            thrust_spread: Param::Fixed(0.03),
            drag_spread: Param::Range([0.1, 0.2]),
        };
        let mut mean = 0.0;
        for i in 0..2000 {
            let f = AirframeFactors::draw(&c, 77, i);
            assert!((0.95..=1.05).contains(&f.mass), "{f:?}");
            assert!((0.97..=1.03).contains(&f.thrust), "{f:?}");
            assert!((0.8..=1.2).contains(&f.drag), "{f:?}");
            assert_eq!(f, AirframeFactors::draw(&c, 77, i));
            mean += f.mass / 2000.0;
        }
        // Uniform on [0.95, 1.05]: sd of the mean 0.1/√12/√2000 = 0.00065.
        assert!((mean - 1.0).abs() < 0.003, "{mean}");
        assert_ne!(
            AirframeFactors::draw(&c, 77, 0),
            AirframeFactors::draw(&c, 78, 0)
        );
        assert_ne!(
            AirframeFactors::draw(&c, 77, 0),
            AirframeFactors::draw(&c, 77, 1)
        );
        assert!(AirframeFactors::draw(&AirframeVariationConfig::default(), 77, 0).is_nominal());
    }
}
