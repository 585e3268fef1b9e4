//! Airframe parameters, presets and the rotor mixer.
//!
//! Owns [`AirframeConfig`] (one TOML file in `configs/airframes/`), the controller gains
//! [`ControlGains`] (its `[gains]` table) and [`Airframe`], the validated config plus every
//! quantity the per-step code needs precomputed (inverse mass and inertia, mixer
//! coefficients, the motor-lag factor for the physics step, `tan(max_tilt)`).
//!
//! # Rotor layout (PX4 quad-x numbering)
//!
//! Body frame FLU (x forward, y left, z up). Rotor *i* sits at distance `arm_m` = l from the
//! centre at ±45°, with d = l/√2:
//!
//! | rotor | position (x, y) | place       | spin (seen from above) | yaw sign s_i |
//! |-------|-----------------|-------------|------------------------|--------------|
//! | 1     | ( d, −d)        | front right | CCW                    | −1           |
//! | 2     | (−d,  d)        | rear left   | CCW                    | −1           |
//! | 3     | ( d,  d)        | front left  | CW                     | +1           |
//! | 4     | (−d, −d)        | rear right  | CW                     | +1           |
//!
//! Rotor *i* at speed ω_i pushes F_i = k_t ω_i² along +z body and reacts on the body with
//! s_i k_q ω_i² about +z body (a CCW rotor turns the body CW). With u_i = ω_i²:
//!
//! ```text
//! T  = k_t   ( u1 + u2 + u3 + u4)          collective thrust  [N]
//! τx = k_t d (−u1 + u2 + u3 − u4)          roll  torque (r × F)_x = y F  [N·m]
//! τy = k_t d (−u1 + u2 − u3 + u4)          pitch torque (r × F)_y = −x F (τy > 0: nose down)
//! τz = k_q   (−u1 − u2 + u3 + u4)          yaw   torque
//! ```
//!
//! i.e. `[T, τ] = diag(k_t, k_t d, k_t d, k_q) · S · u` where the ±1 matrix S has orthogonal
//! rows, so the mixer inverse is exact and cheap: `u = Sᵀ/4 · diag(1/k_t, 1/(k_t d),
//! 1/(k_t d), 1/k_q) · [T, τ]`. [`Airframe::mix`] adds saturation with priorities
//! roll/pitch > thrust > yaw.

use std::path::Path;

use nalgebra::Vector3;

use crate::error::{load_toml, parse_toml, Check, ConfigError};

/// Standard gravity [m/s²] (CGPM 1901), used everywhere in the model.
pub const GRAVITY_M_S2: f64 = 9.80665;

/// The physics step [s] whose motor-lag factor is precomputed by [`Airframe::from_config`]
/// (500 Hz, the design's physics rate). Other steps work too; see
/// [`Airframe::set_physics_dt`].
pub const DEFAULT_PHYSICS_DT_S: f64 = 0.002;

/// Rotor yaw-torque signs s_i (see the module docs).
pub const ROTOR_YAW_SIGN: [f64; 4] = [-1.0, -1.0, 1.0, 1.0];

/// Rotor positions in the body FLU frame in units of d = l/√2: `(x, y)` signs.
pub const ROTOR_POSITION_SIGN: [(f64, f64); 4] =
    [(1.0, -1.0), (-1.0, 1.0), (1.0, 1.0), (-1.0, -1.0)];

/// `max` compiled to a single `maxsd`: returns `b` when `a` is NaN (the NaN-propagation
/// rules of `f64::max` cost several instructions on the hot path).
#[inline(always)]
pub(crate) fn fmax(a: f64, b: f64) -> f64 {
    if a > b {
        a
    } else {
        b
    }
}

/// `min` compiled to a single `minsd`: returns `b` when `a` is NaN.
#[inline(always)]
pub(crate) fn fmin(a: f64, b: f64) -> f64 {
    if a < b {
        a
    } else {
        b
    }
}

/// Clamps `x` to `[lo, hi]` (`lo <= hi`); NaN maps to `lo`.
#[inline(always)]
pub(crate) fn fclamp(x: f64, lo: f64, hi: f64) -> f64 {
    fmin(fmax(x, lo), hi)
}

/// Gains and limits of the cascaded controller ([`crate::control::CascadeController`]), the
/// `[gains]` table of an airframe file.
///
/// The attitude gains are normalised by the inertia (the torque is
/// `J·(−k̂_R e_R − k̂_Ω e_Ω) + Ω×JΩ`), so they are natural frequencies squared and damping
/// rates, and similar numbers suit airframes of very different size.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct ControlGains {
    /// Velocity-loop proportional gain per ENU axis [1/s]: `a = k_p ∘ (v_sp − v) + …`.
    pub velocity_p: [f64; 3],
    /// Velocity-loop integral gain per ENU axis [1/s²].
    pub velocity_i: [f64; 3],
    /// Bound on each component of the integral term [m/s²] (anti-windup clamp).
    pub velocity_i_limit_m_s2: f64,
    /// Bound on the commanded horizontal acceleration magnitude and on the upward
    /// acceleration [m/s²]; downward it is also limited to 0.75 g.
    pub max_accel_m_s2: f64,
    /// Attitude gain k̂_R = J⁻¹ k_R per body axis (roll, pitch, yaw) [1/s²].
    pub attitude_p: [f64; 3],
    /// Angular-rate damping k̂_Ω = J⁻¹ k_Ω per body axis (roll, pitch, yaw) [1/s].
    pub rate_d: [f64; 3],
    /// Bound on the roll and pitch rates the attitude error may demand [rad/s] (see
    /// [`crate::control`]: the proportional attitude term is clamped as a rate setpoint).
    pub tilt_rate_max_rad_s: f64,
    /// Bound on a commanded yaw rate, and on the yaw rate a heading error may demand [rad/s].
    pub yaw_rate_max_rad_s: f64,
}

/// An airframe as written in `configs/airframes/*.toml` (body FLU, SI units).
#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct AirframeConfig {
    /// Preset name, e.g. `sih-quadx`.
    pub name: String,
    /// Total mass [kg].
    pub mass_kg: f64,
    /// Principal moments of inertia (Ixx, Iyy, Izz) about the body FLU axes [kg·m²].
    pub inertia_kg_m2: [f64; 3],
    /// Distance of each rotor from the centre [m] (rotors at ±45° in the X layout).
    pub arm_m: f64,
    /// Rotor thrust coefficient k_t [N/(rad/s)²]: thrust = k_t ω².
    pub thrust_coeff: f64,
    /// Rotor reaction-torque coefficient k_q [N·m/(rad/s)²]: torque = k_q ω².
    pub torque_coeff: f64,
    /// Maximum rotor speed [rad/s].
    pub max_rotor_speed_rad_s: f64,
    /// First-order motor time constant τ [s]: ω̇ = (ω_cmd − ω)/τ.
    pub motor_time_constant_s: f64,
    /// Linear translational drag k_d [N·s/m]: force −k_d v.
    pub linear_drag_n_s_per_m: f64,
    /// Angular drag k_w [N·m·s/rad]: torque −k_w Ω.
    pub angular_drag_n_m_s_per_rad: f64,
    /// Radius of the collision sphere [m].
    pub collision_radius_m: f64,
    /// Maximum tilt the velocity controller commands [deg].
    pub max_tilt_deg: f64,
    /// Controller gains (`[gains]`).
    pub gains: ControlGains,
}

/// A validated airframe with the precomputed quantities used every physics step.
#[derive(Debug, Clone, PartialEq)]
pub struct Airframe {
    /// The configuration it was built from.
    pub config: AirframeConfig,
    pub(crate) inertia: Vector3<f64>,
    pub(crate) inv_inertia: Vector3<f64>,
    pub(crate) inv_mass: f64,
    /// k_d / m [1/s].
    pub(crate) lin_drag_per_mass: f64,
    pub(crate) hover_rotor_speed: f64,
    pub(crate) max_rotor_speed_sq: f64,
    /// k_t · d with d = l/√2.
    pub(crate) kt_d: f64,
    /// 1/(4 k_t), 1/(4 k_t d), 1/(4 k_q): mixer inverse coefficients.
    pub(crate) mix_t: f64,
    pub(crate) mix_xy: f64,
    pub(crate) mix_z: f64,
    /// 4 k_t ω_max² [N].
    pub(crate) max_collective_thrust: f64,
    pub(crate) tan_max_tilt: f64,
    /// k̂_R / k̂_Ω per axis [1/s]: attitude error → rate setpoint.
    pub(crate) att_rate_gain: Vector3<f64>,
    /// Rate-setpoint bounds per body axis [rad/s] (tilt, tilt, yaw).
    pub(crate) att_rate_max: Vector3<f64>,
    /// Physics step whose motor factor is cached, and the factor 1 − e^(−dt/τ).
    cached_dt: f64,
    cached_motor_alpha: f64,
}

const SIH_QUADX_TOML: &str = include_str!("../../configs/airframes/sih-quadx.toml");
const CF2X_TOML: &str = include_str!("../../configs/airframes/cf2x.toml");

impl Airframe {
    /// Validates `c` (every field; errors name `file` and the key, e.g. `gains.velocity_p`)
    /// and precomputes the derived quantities.
    pub fn from_config(c: AirframeConfig, file: &Path) -> Result<Airframe, ConfigError> {
        let ck = Check { file };
        if c.name.trim().is_empty() {
            return Err(ConfigError::invalid(file, "name", "must not be empty"));
        }
        ck.range("mass_kg", c.mass_kg, 1e-4, 1e3)?;
        ck.positive("mass_kg", c.mass_kg)?;
        for &i in &c.inertia_kg_m2 {
            ck.range("inertia_kg_m2", i, 1e-9, 1e3)?;
        }
        ck.range("arm_m", c.arm_m, 1e-3, 10.0)?;
        ck.range("thrust_coeff", c.thrust_coeff, 1e-15, 1.0)?;
        ck.range("torque_coeff", c.torque_coeff, 1e-15, 1.0)?;
        ck.range("max_rotor_speed_rad_s", c.max_rotor_speed_rad_s, 1.0, 1e5)?;
        ck.range("motor_time_constant_s", c.motor_time_constant_s, 1e-4, 10.0)?;
        ck.range("linear_drag_n_s_per_m", c.linear_drag_n_s_per_m, 0.0, 1e3)?;
        ck.range(
            "angular_drag_n_m_s_per_rad",
            c.angular_drag_n_m_s_per_rad,
            0.0,
            1e3,
        )?;
        ck.range("collision_radius_m", c.collision_radius_m, 1e-3, 100.0)?;
        ck.range("max_tilt_deg", c.max_tilt_deg, 1.0, 80.0)?;
        let max_collective_thrust =
            4.0 * c.thrust_coeff * c.max_rotor_speed_rad_s * c.max_rotor_speed_rad_s;
        let weight = c.mass_kg * GRAVITY_M_S2;
        if max_collective_thrust <= 1.05 * weight {
            return Err(ConfigError::invalid(
                file,
                "max_rotor_speed_rad_s",
                format!(
                    "max collective thrust 4 k_t w_max^2 = {max_collective_thrust} N must exceed 1.05 x weight ({weight} N)"
                ),
            ));
        }
        let g = &c.gains;
        for &k in &g.velocity_p {
            ck.range("gains.velocity_p", k, 0.0, 100.0)?;
        }
        for &k in &g.velocity_i {
            ck.range("gains.velocity_i", k, 0.0, 100.0)?;
        }
        ck.range(
            "gains.velocity_i_limit_m_s2",
            g.velocity_i_limit_m_s2,
            0.0,
            100.0,
        )?;
        ck.range("gains.max_accel_m_s2", g.max_accel_m_s2, 0.1, 100.0)?;
        for &k in &g.attitude_p {
            ck.range("gains.attitude_p", k, 1e-3, 1e5)?;
        }
        for &k in &g.rate_d {
            ck.range("gains.rate_d", k, 1e-3, 1e4)?;
        }
        ck.range(
            "gains.tilt_rate_max_rad_s",
            g.tilt_rate_max_rad_s,
            1e-3,
            100.0,
        )?;
        ck.range(
            "gains.yaw_rate_max_rad_s",
            g.yaw_rate_max_rad_s,
            1e-3,
            100.0,
        )?;

        Ok(Self::derive(c))
    }

    /// The precomputed quantities of a (validated) config, motor factor cached for
    /// [`DEFAULT_PHYSICS_DT_S`].
    fn derive(c: AirframeConfig) -> Airframe {
        let g = &c.gains;
        let weight = c.mass_kg * GRAVITY_M_S2;
        let max_collective_thrust =
            4.0 * c.thrust_coeff * c.max_rotor_speed_rad_s * c.max_rotor_speed_rad_s;
        let inertia = Vector3::from(c.inertia_kg_m2);
        let d = c.arm_m * std::f64::consts::FRAC_1_SQRT_2;
        let mut af = Airframe {
            inertia,
            inv_inertia: inertia.map(|i| 1.0 / i),
            inv_mass: 1.0 / c.mass_kg,
            lin_drag_per_mass: c.linear_drag_n_s_per_m / c.mass_kg,
            hover_rotor_speed: (weight / (4.0 * c.thrust_coeff)).sqrt(),
            max_rotor_speed_sq: c.max_rotor_speed_rad_s * c.max_rotor_speed_rad_s,
            kt_d: c.thrust_coeff * d,
            mix_t: 0.25 / c.thrust_coeff,
            mix_xy: 0.25 / (c.thrust_coeff * d),
            mix_z: 0.25 / c.torque_coeff,
            max_collective_thrust,
            tan_max_tilt: c.max_tilt_deg.to_radians().tan(),
            att_rate_gain: Vector3::from(g.attitude_p).component_div(&Vector3::from(g.rate_d)),
            att_rate_max: Vector3::new(
                g.tilt_rate_max_rad_s,
                g.tilt_rate_max_rad_s,
                g.yaw_rate_max_rad_s,
            ),
            cached_dt: 0.0,
            cached_motor_alpha: 0.0,
            config: c,
        };
        af.set_physics_dt(DEFAULT_PHYSICS_DT_S);
        af
    }

    /// This airframe with its mass, thrust coefficient k_t and linear drag k_d scaled by
    /// the given factors (a perturbed plant; [`crate::realism`]), everything derived from
    /// them recomputed and the physics step's motor factor kept. The caller keeps the
    /// factors near 1 (the scenario validates that the weakest, heaviest drone can lift
    /// itself); the inertia, the gains and the limits stay as they are.
    pub fn scaled(&self, mass: f64, thrust: f64, drag: f64) -> Airframe {
        let mut c = self.config.clone();
        c.mass_kg *= mass;
        c.thrust_coeff *= thrust;
        c.linear_drag_n_s_per_m *= drag;
        let mut af = Self::derive(c);
        af.set_physics_dt(self.cached_dt);
        af
    }

    /// Reads, parses (strictly) and validates an airframe TOML file.
    pub fn load(path: &Path) -> Result<Airframe, ConfigError> {
        let c: AirframeConfig = load_toml(path)?;
        Airframe::from_config(c, path)
    }

    /// A built-in preset: `"sih-quadx"` or `"cf2x"`. The numbers are those of
    /// `configs/airframes/<name>.toml`, embedded at compile time (one source of truth).
    pub fn preset(name: &str) -> Option<Airframe> {
        let text = match name {
            "sih-quadx" => SIH_QUADX_TOML,
            "cf2x" => CF2X_TOML,
            _ => return None,
        };
        let path = Path::new("configs/airframes").join(format!("{name}.toml"));
        let c: AirframeConfig = parse_toml(text, &path).ok()?;
        Airframe::from_config(c, &path).ok()
    }

    /// Names of the built-in presets.
    pub const PRESETS: [&'static str; 2] = ["sih-quadx", "cf2x"];

    /// Rotor speed at which the four rotors carry the weight: √(m g / (4 k_t)) [rad/s].
    pub fn hover_rotor_speed_rad_s(&self) -> f64 {
        self.hover_rotor_speed
    }

    /// Radius of the collision sphere [m].
    pub fn collision_radius_m(&self) -> f64 {
        self.config.collision_radius_m
    }

    /// Mass [kg].
    pub fn mass_kg(&self) -> f64 {
        self.config.mass_kg
    }

    /// Maximum collective thrust 4 k_t ω_max² [N].
    pub fn max_collective_thrust_n(&self) -> f64 {
        self.max_collective_thrust
    }

    /// Precomputes the motor-lag factor for physics step `dt_s` (done for
    /// [`DEFAULT_PHYSICS_DT_S`] at construction). [`crate::dynamics::step`] works with any
    /// step, but a step other than the cached one costs an `exp` per call.
    pub fn set_physics_dt(&mut self, dt_s: f64) {
        self.cached_dt = dt_s;
        self.cached_motor_alpha = self.compute_motor_alpha(dt_s);
    }

    fn compute_motor_alpha(&self, dt_s: f64) -> f64 {
        1.0 - (-dt_s / self.config.motor_time_constant_s).exp()
    }

    /// The exact discretisation factor of the first-order motor lag over `dt_s`:
    /// ω ← ω + α (ω_cmd − ω), α = 1 − e^(−dt/τ) (cached for the physics step).
    #[inline]
    pub fn motor_alpha(&self, dt_s: f64) -> f64 {
        if dt_s == self.cached_dt {
            self.cached_motor_alpha
        } else {
            self.compute_motor_alpha(dt_s)
        }
    }

    /// Collective thrust [N] and body torque [N·m, FLU] of the rotors given the squared
    /// rotor speeds `u_i = ω_i²` (the forward mixer of the module docs).
    #[inline]
    pub fn rotor_wrench(&self, rotor_speed_sq: &[f64; 4]) -> (f64, Vector3<f64>) {
        let [u1, u2, u3, u4] = *rotor_speed_sq;
        let c = &self.config;
        let thrust = c.thrust_coeff * (u1 + u2 + u3 + u4);
        let torque = Vector3::new(
            self.kt_d * (-u1 + u2 + u3 - u4),
            self.kt_d * (-u1 + u2 - u3 + u4),
            c.torque_coeff * (-u1 - u2 + u3 + u4),
        );
        (thrust, torque)
    }

    /// Rotor speed commands [rad/s] that produce collective thrust `thrust_n` and body
    /// torque `torque_flu` (inverse mixer), saturated to `[0, ω_max]`.
    ///
    /// Saturation priorities: roll/pitch torque first (scaled down only if it alone does
    /// not fit), then collective thrust (shifted into the range the roll/pitch spread
    /// leaves), and yaw torque last (clipped to the headroom that remains). No division
    /// or trig; four square roots for the speeds.
    #[inline]
    pub fn mix(&self, thrust_n: f64, torque_flu: &Vector3<f64>) -> [f64; 4] {
        let u = self.mix_squared(thrust_n, torque_flu);
        [u[0].sqrt(), u[1].sqrt(), u[2].sqrt(), u[3].sqrt()]
    }

    /// As [`Airframe::mix`] but returns the squared rotor speeds ω_i² [(rad/s)²].
    #[inline]
    pub fn mix_squared(&self, thrust_n: f64, torque_flu: &Vector3<f64>) -> [f64; 4] {
        let umax = self.max_rotor_speed_sq;
        // Roll/pitch parts: rotor i gets sx_i*a + sy_i*b with (sx, sy) = Sᵀ columns.
        let mut a = self.mix_xy * torque_flu.x;
        let mut b = self.mix_xy * torque_flu.y;
        // Max over rotors of the roll/pitch part is |a| + |b| (and the min is its negative).
        let mut spread = a.abs() + b.abs();
        let half = 0.5 * umax;
        if spread > half {
            let k = half / spread;
            a *= k;
            b *= k;
            spread = half;
        }
        let base = fclamp(self.mix_t * thrust_n, spread, umax - spread);
        // rotors: 1: −a−b, 2: a+b, 3: a−b, 4: −a+b
        let v = [base - a - b, base + a + b, base + a - b, base - a + b];
        // Yaw part c enters with signs (−, −, +, +); clip c to the common headroom.
        let c = self.mix_z * torque_flu.z;
        let lo = fmax(fmax(v[0] - umax, v[1] - umax), fmax(-v[2], -v[3]));
        let hi = fmin(fmin(v[0], v[1]), fmin(umax - v[2], umax - v[3]));
        // lo <= 0 <= hi because every v_i is in [0, umax]; NaN c maps to lo.
        let c = fclamp(c, lo, hi);
        [
            fclamp(v[0] - c, 0.0, umax),
            fclamp(v[1] - c, 0.0, umax),
            fclamp(v[2] + c, 0.0, umax),
            fclamp(v[3] + c, 0.0, umax),
        ]
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn config_path(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../configs/airframes")
            .join(format!("{name}.toml"))
    }

    #[test]
    fn presets_load_and_equal_files() {
        for name in Airframe::PRESETS {
            let loaded = Airframe::load(&config_path(name)).unwrap();
            let preset = Airframe::preset(name).unwrap();
            assert_eq!(loaded, preset, "{name}");
            assert_eq!(preset.config.name, name);
        }
        assert!(Airframe::preset("nope").is_none());
    }

    #[test]
    fn preset_numbers_match_sources() {
        let sih = Airframe::preset("sih-quadx").unwrap();
        // SIH_T_MAX = 5 N and SIH_Q_MAX = 0.1 N·m per rotor.
        let w = sih.config.max_rotor_speed_rad_s;
        assert!((sih.config.thrust_coeff * w * w - 5.0).abs() < 1e-12);
        assert!((sih.config.torque_coeff * w * w - 0.1).abs() < 1e-12);
        let cf = Airframe::preset("cf2x").unwrap();
        // Thrust-to-weight 2.25 in cf2x.urdf.
        let t2w = cf.max_collective_thrust_n() / (cf.mass_kg() * GRAVITY_M_S2);
        assert!((t2w - 2.25).abs() < 0.01, "{t2w}");
        // Hover speed of gym-pybullet-drones: ~14468 RPM.
        let rpm = cf.hover_rotor_speed_rad_s() * 60.0 / (2.0 * std::f64::consts::PI);
        assert!((rpm - 14468.0).abs() < 20.0, "{rpm}");
    }

    #[test]
    fn unknown_key_is_a_parse_error_naming_it() {
        let text = format!("{SIH_QUADX_TOML}\nbogus_key = 1.0\n");
        // Top-level key after the [gains] table lands in [gains]; put it first instead.
        let text2 = format!("bogus_key = 1.0\n{SIH_QUADX_TOML}");
        for t in [text, text2] {
            let e = parse_toml::<AirframeConfig>(&t, Path::new("x.toml")).unwrap_err();
            match e {
                ConfigError::Parse { message, .. } => {
                    assert!(message.contains("bogus_key"), "{message}")
                }
                other => panic!("expected Parse, got {other:?}"),
            }
        }
    }

    #[test]
    fn negative_mass_is_invalid_naming_the_key() {
        let mut c = Airframe::preset("sih-quadx").unwrap().config;
        c.mass_kg = -1.0;
        match Airframe::from_config(c, Path::new("x.toml")).unwrap_err() {
            ConfigError::Invalid { key, file, .. } => {
                assert_eq!(key, "mass_kg");
                assert_eq!(file, PathBuf::from("x.toml"));
            }
            other => panic!("expected Invalid, got {other:?}"),
        }
        let mut c = Airframe::preset("cf2x").unwrap().config;
        c.gains.velocity_p[1] = f64::NAN;
        match Airframe::from_config(c, Path::new("x.toml")).unwrap_err() {
            ConfigError::Invalid { key, .. } => assert_eq!(key, "gains.velocity_p"),
            other => panic!("expected Invalid, got {other:?}"),
        }
    }

    #[test]
    fn mixer_inverts_wrench_when_feasible() {
        for name in Airframe::PRESETS {
            let af = Airframe::preset(name).unwrap();
            let t = 1.1 * af.mass_kg() * GRAVITY_M_S2;
            let tau = Vector3::new(0.01, -0.02, 0.003) * af.config.arm_m * t;
            let u = af.mix_squared(t, &tau);
            let (t2, tau2) = af.rotor_wrench(&u);
            assert!((t2 - t).abs() < 1e-9 * t, "{name}");
            assert!((tau2 - tau).norm() < 1e-9 * t, "{name}: {tau2} vs {tau}");
        }
    }

    #[test]
    fn mixer_sacrifices_yaw_first_at_max_thrust() {
        let af = Airframe::preset("sih-quadx").unwrap();
        let tmax = af.max_collective_thrust_n();
        // Thrust near max with a small roll torque and a large yaw torque.
        let t = 0.9 * tmax;
        let tau = Vector3::new(0.05, 0.0, 0.3);
        let u = af.mix_squared(t, &tau);
        let (t2, tau2) = af.rotor_wrench(&u);
        assert!((t2 - t).abs() < 1e-9, "thrust kept: {t2} vs {t}");
        assert!((tau2.x - tau.x).abs() < 1e-9, "roll kept: {}", tau2.x);
        assert!(tau2.y.abs() < 1e-9);
        assert!(
            tau2.z > 0.0 && tau2.z < 0.5 * tau.z,
            "yaw reduced, same sign: {}",
            tau2.z
        );
        // At full thrust there is no yaw authority at all.
        let u = af.mix_squared(tmax, &Vector3::new(0.0, 0.0, 0.3));
        let (t3, tau3) = af.rotor_wrench(&u);
        assert!((t3 - tmax).abs() < 1e-9 && tau3.z.abs() < 1e-9);
        // Roll/pitch beyond capacity is scaled (direction kept), thrust shifted.
        let u = af.mix_squared(tmax, &Vector3::new(10.0, 5.0, 0.0));
        let (_, tau4) = af.rotor_wrench(&u);
        assert!((tau4.x / tau4.y - 2.0).abs() < 1e-9, "{tau4}");
    }

    proptest::proptest! {
        #[test]
        fn mixer_output_stays_in_range(t in -50.0f64..100.0, x in -5.0f64..5.0, y in -5.0f64..5.0, z in -1.0f64..1.0) {
            for name in Airframe::PRESETS {
                let af = Airframe::preset(name).unwrap();
                let s = af.config.arm_m * af.mass_kg();
                let w = af.mix(t * af.mass_kg(), &Vector3::new(x * s, y * s, z * s * 0.1));
                for wi in w {
                    proptest::prop_assert!(wi >= 0.0 && wi <= af.config.max_rotor_speed_rad_s, "{name}: {w:?}");
                }
            }
        }
    }
}
