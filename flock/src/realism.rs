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

use std::fmt;

use nalgebra::Vector3;
use serde::{de, Deserialize, Deserializer, Serialize, Serializer};

use crate::airframe::{Airframe, GRAVITY_M_S2};
use crate::dynamics::QuadState;
use crate::error::{Check, ConfigError};
use crate::obs::Observation;
use crate::rng::{derive_seed, hash_uniform, splitmix64, Rng};
use crate::world::Corridor;

/// Seed label of the per-episode draws of range keys.
const DRAW_STREAM: u64 = 0x4452_4157; // "DRAW"
/// Seed label of the gusts.
const WIND_STREAM: u64 = 0x5749_4E44; // "WIND"
/// Seed label of the own-state estimate errors.
const ESTIMATE_STREAM: u64 = 0x4553_544D; // "ESTM"
/// Seed label of the neighbour-state noise.
const NEIGHBOUR_STREAM: u64 = 0x4E42_5253; // "NBRS"
/// Seed label of the scan noise and dropout.
const SCAN_STREAM: u64 = 0x5343_414E; // "SCAN"
/// Seed label of the airframe factors.
const AIRFRAME_STREAM: u64 = 0x4149_5246; // "AIRF"

/// A uniform number in [0, 1) from 64 random bits.
#[inline]
fn unit(h: u64) -> f64 {
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// FNV-1a of a dotted key name: the label of its per-episode draw.
fn key_label(key: &str) -> u64 {
    key.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// The per-episode uniform in [0, 1) of key `key`.
fn draw_unit(episode_seed: u64, key: &str) -> f64 {
    unit(derive_seed(episode_seed, &[DRAW_STREAM, key_label(key)]))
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

/// A scenario number given either as a fixed value (`key = 0.3`) or as a range
/// (`key = [0.1, 0.5]`) from which each episode draws uniformly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Param {
    /// The same value in every episode.
    Fixed(f64),
    /// Each episode draws uniformly from [lo, hi).
    Range([f64; 2]),
}

impl Default for Param {
    fn default() -> Self {
        Param::Fixed(0.0)
    }
}

impl Param {
    /// The value in the episode with seed `episode_seed`; `key` is the key's dotted name
    /// (its draw stream). A fixed value is returned as is (bit for bit).
    pub fn draw(&self, episode_seed: u64, key: &str) -> f64 {
        match *self {
            Param::Fixed(v) => v,
            Param::Range([lo, hi]) => lo + (hi - lo) * draw_unit(episode_seed, key),
        }
    }

    /// The largest value any episode can draw.
    pub fn max(&self) -> f64 {
        match *self {
            Param::Fixed(v) => v,
            Param::Range([_, hi]) => hi,
        }
    }

    /// Validates the value (or both ends of the range, and lo ≤ hi) against [lo, hi].
    pub(crate) fn check(&self, ck: &Check, key: &str, lo: f64, hi: f64) -> Result<(), ConfigError> {
        match *self {
            Param::Fixed(v) => ck.range(key, v, lo, hi),
            Param::Range([a, b]) => {
                ck.range(&format!("{key}[0]"), a, lo, hi)?;
                ck.range(&format!("{key}[1]"), b, lo, hi)?;
                if a > b {
                    return Err(ConfigError::invalid(
                        ck.file,
                        key,
                        format!("range [{a}, {b}]: lo must not exceed hi"),
                    ));
                }
                Ok(())
            }
        }
    }
}

impl Serialize for Param {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Param::Fixed(v) => s.serialize_f64(*v),
            Param::Range(r) => r.serialize(s),
        }
    }
}

/// A number, from a TOML float or integer.
struct Num(f64);

impl<'de> Deserialize<'de> for Num {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl de::Visitor<'_> for V {
            type Value = Num;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a number")
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<Num, E> {
                Ok(Num(v))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<Num, E> {
                Ok(Num(v as f64))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<Num, E> {
                Ok(Num(v as f64))
            }
        }
        d.deserialize_any(V)
    }
}

/// Reads `[lo, hi]` (exactly two elements) from a sequence.
fn two<'de, T: Deserialize<'de>, A: de::SeqAccess<'de>>(
    mut seq: A,
    exp: &dyn de::Expected,
) -> Result<[T; 2], A::Error> {
    let lo = seq
        .next_element()?
        .ok_or_else(|| de::Error::invalid_length(0, exp))?;
    let hi = seq
        .next_element()?
        .ok_or_else(|| de::Error::invalid_length(1, exp))?;
    if seq.next_element::<de::IgnoredAny>()?.is_some() {
        return Err(de::Error::invalid_length(3, exp));
    }
    Ok([lo, hi])
}

impl<'de> Deserialize<'de> for Param {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> de::Visitor<'de> for V {
            type Value = Param;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a number or a range [lo, hi] of two numbers")
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<Param, E> {
                Ok(Param::Fixed(v))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<Param, E> {
                Ok(Param::Fixed(v as f64))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<Param, E> {
                Ok(Param::Fixed(v as f64))
            }
            fn visit_seq<A: de::SeqAccess<'de>>(self, seq: A) -> Result<Param, A::Error> {
                let [Num(lo), Num(hi)] = two(seq, &self)?;
                Ok(Param::Range([lo, hi]))
            }
        }
        d.deserialize_any(V)
    }
}

/// An integer scenario number: fixed (`key = 2`) or a range of integers (`key = [0, 2]`),
/// from which each episode draws uniformly, both ends included.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IntParam {
    /// The same value in every episode.
    Fixed(usize),
    /// Each episode draws uniformly from {lo, …, hi}.
    Range([usize; 2]),
}

impl Default for IntParam {
    fn default() -> Self {
        IntParam::Fixed(0)
    }
}

impl IntParam {
    /// The value in the episode with seed `episode_seed`; `key` is its dotted name.
    pub fn draw(&self, episode_seed: u64, key: &str) -> usize {
        match *self {
            IntParam::Fixed(v) => v,
            IntParam::Range([lo, hi]) => {
                let n = (hi - lo + 1) as f64;
                lo + ((draw_unit(episode_seed, key) * n) as usize).min(hi - lo)
            }
        }
    }

    /// Validates the value (or both ends, and lo ≤ hi) against [lo, hi].
    pub(crate) fn check(
        &self,
        ck: &Check,
        key: &str,
        lo: usize,
        hi: usize,
    ) -> Result<(), ConfigError> {
        match *self {
            IntParam::Fixed(v) => ck.range_usize(key, v, lo, hi),
            IntParam::Range([a, b]) => {
                ck.range_usize(&format!("{key}[0]"), a, lo, hi)?;
                ck.range_usize(&format!("{key}[1]"), b, lo, hi)?;
                if a > b {
                    return Err(ConfigError::invalid(
                        ck.file,
                        key,
                        format!("range [{a}, {b}]: lo must not exceed hi"),
                    ));
                }
                Ok(())
            }
        }
    }
}

impl Serialize for IntParam {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            IntParam::Fixed(v) => s.serialize_u64(*v as u64),
            IntParam::Range([a, b]) => [*a as u64, *b as u64].serialize(s),
        }
    }
}

impl<'de> Deserialize<'de> for IntParam {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> de::Visitor<'de> for V {
            type Value = IntParam;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a non-negative integer or a range [lo, hi] of two")
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<IntParam, E> {
                usize::try_from(v)
                    .map(IntParam::Fixed)
                    .map_err(|_| E::invalid_value(de::Unexpected::Unsigned(v), &self))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<IntParam, E> {
                usize::try_from(v)
                    .map(IntParam::Fixed)
                    .map_err(|_| E::invalid_value(de::Unexpected::Signed(v), &self))
            }
            fn visit_seq<A: de::SeqAccess<'de>>(self, seq: A) -> Result<IntParam, A::Error> {
                Ok(IntParam::Range(two(seq, &self)?))
            }
        }
        d.deserialize_any(V)
    }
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
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// Mean, variance and autocovariance at `lag` of `xs`.
    fn stats(xs: &[f64], lag: usize) -> (f64, f64, f64) {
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

    #[test]
    fn range_keys_draw_within_bounds_differently_per_seed_identically_per_seed() {
        let p = Param::Range([0.5, 2.5]);
        let q = IntParam::Range([0, 3]);
        let mut seen = [0usize; 4];
        let mut distinct = std::collections::BTreeSet::new();
        for seed in 0..4000u64 {
            let v = p.draw(seed, "realism.wind.gust_std_m_s");
            assert!((0.5..2.5).contains(&v), "{v}");
            assert_eq!(v, p.draw(seed, "realism.wind.gust_std_m_s"));
            distinct.insert(v.to_bits());
            let k = q.draw(seed, "sensing.delay_ticks");
            assert_eq!(k, q.draw(seed, "sensing.delay_ticks"));
            seen[k] += 1;
        }
        assert_eq!(distinct.len(), 4000, "every seed draws its own value");
        // Each of the 4 integers about 1000 times (binomial sd 27): every end is reachable.
        assert!(seen.iter().all(|&c| (850..1150).contains(&c)), "{seen:?}");
        // Two keys draw independently in one episode.
        assert_ne!(p.draw(1, "a"), p.draw(1, "b"));
        assert_eq!(Param::Fixed(0.3).draw(9, "x"), 0.3);
        assert_eq!(IntParam::Fixed(2).draw(9, "x"), 2);
        assert_eq!(Param::Range([1.0, 1.0]).draw(9, "x"), 1.0);
    }

    #[test]
    fn params_parse_from_numbers_and_ranges_strictly() {
        #[derive(Deserialize, Serialize, Debug, PartialEq)]
        struct T {
            a: Param,
            b: IntParam,
        }
        let t: T = toml::from_str("a = 2\nb = [1, 3]").unwrap();
        assert_eq!(
            t,
            T {
                a: Param::Fixed(2.0),
                b: IntParam::Range([1, 3])
            }
        );
        let t: T = toml::from_str("a = [0.5, 1]\nb = 4").unwrap();
        assert_eq!(
            t,
            T {
                a: Param::Range([0.5, 1.0]),
                b: IntParam::Fixed(4)
            }
        );
        let back: T = toml::from_str(&toml::to_string(&t).unwrap()).unwrap();
        assert_eq!(back, t);
        for bad in [
            "a = [1, 2, 3]\nb = 1",
            "a = [1]\nb = 1",
            "a = \"x\"\nb = 1",
            "a = 1\nb = -1",
            "a = 1\nb = 1.5",
        ] {
            assert!(toml::from_str::<T>(bad).is_err(), "{bad}");
        }
    }
}
