//! Rotor-level quadcopter rigid-body dynamics (Newton–Euler) and its integrator.
//!
//! Owns [`QuadState`] and [`step`]. World frame ENU (z up), body frame FLU; the attitude q
//! rotates body vectors into the world (R = R(q)). With u_i = ω_i² and the rotor wrench
//! `(T, τ)` of [`crate::airframe`]:
//!
//! ```text
//! motors:      ω̇_i = (ω_cmd,i − ω_i) / τ_m,                ω_i ∈ [0, ω_max]
//! translation: m v̇ = T R e3 − m g e3 − k_d (v − w),        ṗ = v   (w: wind, 0 in `step`)
//! rotation:    J Ω̇ = τ − Ω × JΩ − k_w Ω,                   q̇ = ½ q ⊗ (0, Ω)
//! ```
//!
//! # Integrator (first order)
//!
//! * Motors: exact discretisation of the lag for a command held over the step,
//!   `ω ← ω + (1 − e^(−dt/τ_m))(ω_cmd − ω)`, then clamped; the forces use the new ω.
//! * Translation: semi-implicit (symplectic) Euler, `v ← v + dt·a(p, v, q)`,
//!   then `p ← p + dt·v` with the *new* v.
//! * Rotation: explicit Euler on Ω, then the attitude is advanced with the new Ω by the
//!   exact exponential map `q ← q ⊗ exp(Ω dt / 2)` (Ω constant over the step), evaluated by
//!   a Taylor series of cos θ and sin θ / θ in θ² (no trig, no square root, exact to
//!   rounding for θ = |Ω| dt / 2 < 0.1) and renormalised by one Newton step
//!   `q ← q (3 − |q|²)/2`.
//!
//! The global error is O(dt) (first order; the tests check the error halves with dt).
//!
//! # Ground
//!
//! The ground is the plane z = 0. After a step that ends below it, z is set to 0, a
//! downward velocity is removed (its magnitude is reported as the impact speed) and the
//! horizontal velocity is damped by viscous friction (rate [`GROUND_FRICTION_PER_S`]). A
//! drone resting on the ground with thrust below its weight stays there.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::airframe::{fclamp, fmax, Airframe, GRAVITY_M_S2};

/// Viscous friction rate [1/s] applied to the horizontal velocity while touching the ground.
pub const GROUND_FRICTION_PER_S: f64 = 20.0;

/// The full state of one quadcopter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuadState {
    /// Position of the centre of mass in the world ENU frame [m].
    pub position_enu: Vector3<f64>,
    /// Velocity in the world ENU frame [m/s].
    pub velocity_enu: Vector3<f64>,
    /// Attitude: rotation from the body FLU frame to the world ENU frame.
    pub attitude: UnitQuaternion<f64>,
    /// Angular velocity in the body FLU frame [rad/s].
    pub angular_velocity_flu: Vector3<f64>,
    /// Rotor speeds [rad/s], PX4 quad-x order (see [`crate::airframe`]).
    pub rotor_speed_rad_s: [f64; 4],
}

impl QuadState {
    /// At rest at `position_enu`, level, heading `yaw_rad` (0 = nose east, positive
    /// counter-clockwise seen from above), rotors spinning at the hover speed.
    pub fn hover(position_enu: Vector3<f64>, yaw_rad: f64, af: &Airframe) -> Self {
        let w = af.hover_rotor_speed_rad_s();
        Self {
            position_enu,
            velocity_enu: Vector3::zeros(),
            attitude: UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_rad),
            angular_velocity_flu: Vector3::zeros(),
            rotor_speed_rad_s: [w; 4],
        }
    }

    /// Heading [rad] in (−π, π]: angle of the nose projected on the horizontal plane,
    /// from east, counter-clockwise (the Z of the Z-Y-X Euler angles).
    pub fn yaw_rad(&self) -> f64 {
        let q = self.attitude.quaternion();
        let (w, x, y, z) = (q.w, q.i, q.j, q.k);
        (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
    }

    /// Roll and pitch [rad] of the Z-Y-X (yaw, pitch, roll) Euler angles: roll about body
    /// x (positive: left side up), pitch about body y (positive: nose down, since y points
    /// left in FLU).
    pub fn roll_pitch_rad(&self) -> (f64, f64) {
        let (r, p, _) = self.attitude.euler_angles();
        (r, p)
    }

    /// The body z axis (thrust direction) in the world frame, R e3.
    #[inline]
    pub fn body_z_enu(&self) -> Vector3<f64> {
        body_z(&self.attitude)
    }
}

/// What happened during one [`step`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepOutcome {
    /// The drone touched the ground (ended the step at z ≤ 0) this step.
    pub ground_contact: bool,
    /// Downward speed removed by the ground this step [m/s] (0 without contact). A drone
    /// resting on the ground reports about g·dt.
    pub ground_impact_speed_m_s: f64,
}

#[inline]
fn body_z(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let q = q.quaternion();
    let (w, x, y, z) = (q.w, q.i, q.j, q.k);
    Vector3::new(
        2.0 * (x * z + w * y),
        2.0 * (y * z - w * x),
        1.0 - 2.0 * (x * x + y * y),
    )
}

/// `exp` of the pure quaternion (0, h): (cos|h|, sin|h|/|h| · h).
#[inline]
fn exp_pure(h: &Vector3<f64>) -> Quaternion<f64> {
    let t2 = h.norm_squared();
    let (c, sinc) = if t2 < 0.01 {
        // Taylor series in θ² (Horner, constant coefficients: no division); truncation
        // error < θ^10/10! ≈ 3e-17 for θ < 0.1.
        const C: [f64; 4] = [-1.0 / 2.0, 1.0 / 24.0, -1.0 / 720.0, 1.0 / 40320.0];
        const S: [f64; 4] = [-1.0 / 6.0, 1.0 / 120.0, -1.0 / 5040.0, 1.0 / 362880.0];
        let c = 1.0 + t2 * (C[0] + t2 * (C[1] + t2 * (C[2] + t2 * C[3])));
        let s = 1.0 + t2 * (S[0] + t2 * (S[1] + t2 * (S[2] + t2 * S[3])));
        (c, s)
    } else {
        let t = t2.sqrt();
        let (s, c) = t.sin_cos();
        (c, s / t)
    };
    Quaternion::new(c, sinc * h.x, sinc * h.y, sinc * h.z)
}

/// Advances `s` by `dt_s` with rotor speed commands `rotor_cmd_rad_s` held over the step
/// (commands are clamped to `[0, ω_max]`; NaN counts as 0). See the module docs for the
/// equations and the integrator.
#[inline]
pub fn step(
    af: &Airframe,
    s: &mut QuadState,
    rotor_cmd_rad_s: &[f64; 4],
    dt_s: f64,
) -> StepOutcome {
    step_in_wind(af, s, rotor_cmd_rad_s, dt_s, &Vector3::zeros())
}

/// [`step`] in wind: the linear drag acts on the air-relative velocity, force
/// `−k_d (v − w)` with `wind_enu` = w (world ENU, m/s) held over the step. With zero wind
/// it is `step` bit for bit (v − 0 = v exactly).
#[inline]
pub fn step_in_wind(
    af: &Airframe,
    s: &mut QuadState,
    rotor_cmd_rad_s: &[f64; 4],
    dt_s: f64,
    wind_enu: &Vector3<f64>,
) -> StepOutcome {
    let c = &af.config;
    let wmax = c.max_rotor_speed_rad_s;
    let alpha = af.motor_alpha(dt_s);
    let mut u = [0.0; 4];
    for i in 0..4 {
        let cmd = fclamp(rotor_cmd_rad_s[i], 0.0, wmax);
        let w = s.rotor_speed_rad_s[i];
        let w = fclamp(w + alpha * (cmd - w), 0.0, wmax);
        s.rotor_speed_rad_s[i] = w;
        u[i] = w * w;
    }
    let (thrust, torque) = af.rotor_wrench(&u);

    // Translation: semi-implicit Euler.
    let bz = body_z(&s.attitude);
    let mut acc = bz * (thrust * af.inv_mass) - (s.velocity_enu - wind_enu) * af.lin_drag_per_mass;
    acc.z -= GRAVITY_M_S2;
    s.velocity_enu += acc * dt_s;
    s.position_enu += s.velocity_enu * dt_s;

    // Rotation: Euler on Ω, exponential map on q.
    let om = s.angular_velocity_flu;
    let j_om = af.inertia.component_mul(&om);
    let net = torque - om.cross(&j_om) - om * c.angular_drag_n_m_s_per_rad;
    let om = om + af.inv_inertia.component_mul(&net) * dt_s;
    s.angular_velocity_flu = om;
    let q = s.attitude.quaternion() * exp_pure(&(om * (0.5 * dt_s)));
    let q = q * (1.5 - 0.5 * q.norm_squared());
    s.attitude = UnitQuaternion::new_unchecked(q);

    // Ground contact.
    if s.position_enu.z <= 0.0 {
        s.position_enu.z = 0.0;
        let impact = fmax(-s.velocity_enu.z, 0.0);
        s.velocity_enu.z = fmax(s.velocity_enu.z, 0.0);
        let keep = fmax(1.0 - GROUND_FRICTION_PER_S * dt_s, 0.0);
        s.velocity_enu.x *= keep;
        s.velocity_enu.y *= keep;
        StepOutcome {
            ground_contact: true,
            ground_impact_speed_m_s: impact,
        }
    } else {
        StepOutcome::default()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn sih() -> Airframe {
        Airframe::preset("sih-quadx").unwrap()
    }

    #[test]
    fn hover_equilibrium() {
        let af = sih();
        // √(m g / (4 k_t)) = √(9.80665 / (4 · 5e-6)) = √490332.5 = 700.23746 rad/s.
        assert!((af.hover_rotor_speed_rad_s() - 700.237_459_7).abs() < 1e-6);
        for name in Airframe::PRESETS {
            let af = Airframe::preset(name).unwrap();
            let w = af.hover_rotor_speed_rad_s();
            let m = af.mass_kg();
            assert!((w - (m * GRAVITY_M_S2 / (4.0 * af.config.thrust_coeff)).sqrt()).abs() < 1e-9);
            let mut s = QuadState::hover(Vector3::new(1.0, 2.0, 10.0), 0.7, &af);
            let s0 = s;
            for _ in 0..500 {
                let o = step(&af, &mut s, &[w; 4], 0.002);
                assert!(!o.ground_contact);
            }
            assert!(
                (s.position_enu - s0.position_enu).norm() < 1e-9,
                "{name}: {}",
                s.position_enu
            );
            assert!(s.angular_velocity_flu.norm() < 1e-12);
            assert!((s.yaw_rad() - 0.7).abs() < 1e-12);
        }
    }

    /// Closed form of a fall from rest with linear drag k: v(t) = −(g m/k)(1 − e^{−kt/m}),
    /// z(t) = z0 − (g m/k)(t − (m/k)(1 − e^{−kt/m})).
    fn free_fall_error(dt: f64) -> (f64, f64) {
        let af = sih();
        let (m, k) = (af.mass_kg(), af.config.linear_drag_n_s_per_m);
        let z0 = 100.0;
        let mut s = QuadState::hover(Vector3::new(0.0, 0.0, z0), 0.0, &af);
        s.rotor_speed_rad_s = [0.0; 4];
        let t_end = 2.0;
        let n = (t_end / dt).round() as usize;
        for _ in 0..n {
            step(&af, &mut s, &[0.0; 4], dt);
        }
        let g = GRAVITY_M_S2;
        let e = (-k * t_end / m).exp();
        let v = -(g * m / k) * (1.0 - e);
        let z = z0 - (g * m / k) * (t_end - (m / k) * (1.0 - e));
        assert!(s.position_enu.xy().norm() < 1e-12 && s.velocity_enu.xy().norm() < 1e-12);
        ((s.position_enu.z - z).abs(), (s.velocity_enu.z - v).abs())
    }

    #[test]
    fn free_fall_with_linear_drag_is_first_order() {
        let (ez1, ev1) = free_fall_error(0.002);
        let (ez2, ev2) = free_fall_error(0.001);
        // At 500 Hz: z(2 s) = 100 − 9.80665(2 − 0.8647) = 88.867 m; errors a few mm.
        assert!(ez1 < 0.02 && ev1 < 0.01, "{ez1} {ev1}");
        let rz = ez1 / ez2;
        let rv = ev1 / ev2;
        assert!((1.7..=2.3).contains(&rz), "z ratio {rz}");
        assert!((1.7..=2.3).contains(&rv), "v ratio {rv}");
    }

    #[test]
    fn angular_drag_decay_matches_closed_form() {
        let af = sih();
        let mut s = QuadState::hover(Vector3::new(0.0, 0.0, 100.0), 0.0, &af);
        s.rotor_speed_rad_s = [0.0; 4];
        s.angular_velocity_flu = Vector3::new(0.0, 0.0, 5.0);
        let dt = 0.002;
        for _ in 0..500 {
            step(&af, &mut s, &[0.0; 4], dt);
        }
        // Ω_z(t) = Ω0 e^{−k_w t / Izz} = 5 e^{−0.025/0.030} = 2.1728 rad/s at t = 1 s.
        let expect = 5.0 * (-0.025f64 / 0.030).exp();
        let got = s.angular_velocity_flu.z;
        assert!((got - expect).abs() < 2e-3 * expect, "{got} vs {expect}");
        // Heading integrates Ω_z: ψ = Ω0 Izz/k_w (1 − e^{−k_w t/Izz}).
        let psi = 5.0 * 0.030 / 0.025 * (1.0 - (-0.025f64 / 0.030).exp());
        // ψ = 3.392 rad, reported wrapped to (−π, π].
        let psi = psi - 2.0 * std::f64::consts::PI;
        let got_psi = s.yaw_rad();
        assert!((got_psi - psi).abs() < 1e-2, "{got_psi} vs {psi}");
    }

    #[test]
    fn torque_free_axisymmetric_spin_precesses() {
        let mut c = sih().config;
        c.angular_drag_n_m_s_per_rad = 0.0;
        let af = Airframe::from_config(c, std::path::Path::new("<test>")).unwrap();
        let mut s = QuadState::hover(Vector3::new(0.0, 0.0, 100.0), 0.0, &af);
        s.rotor_speed_rad_s = [0.0; 4];
        let (a, wz) = (0.5, 10.0);
        s.angular_velocity_flu = Vector3::new(a, 0.0, wz);
        // Ixx = Iyy: Ω_z const, (Ω_x, Ω_y) = a (cos λt, sin λt), λ = (Izz − Ixx)/Ixx Ω_z = 2 rad/s.
        let lambda = (0.030 - 0.025) / 0.025 * wz;
        let dt = 0.002;
        for n in 1..=500 {
            step(&af, &mut s, &[0.0; 4], dt);
            let t = n as f64 * dt;
            let e = Vector3::new(a * (lambda * t).cos(), a * (lambda * t).sin(), wz);
            assert!(
                (s.angular_velocity_flu - e).norm() < 0.01 * a,
                "t={t}: {} vs {e}",
                s.angular_velocity_flu
            );
        }
        assert!((s.attitude.quaternion().norm() - 1.0).abs() < 1e-14);
    }

    #[test]
    fn rotor_numbering_and_torque_signs() {
        let af = sih();
        let w = 500.0f64;
        let u = |i: usize| {
            let mut u = [w * w; 4];
            u[i] *= 1.1;
            af.rotor_wrench(&u)
        };
        // Equal rotors: pure +z thrust.
        let (t, tau) = af.rotor_wrench(&[w * w; 4]);
        assert!(t > 0.0 && tau.norm() < 1e-12);
        // Rotor 1 (front right, CCW): right side lifts -> roll left-down is τx<0; nose lifts -> τy<0;
        // reaction of a CCW rotor is CW -> τz<0.
        let (_, t1) = u(0);
        assert!(t1.x < 0.0 && t1.y < 0.0 && t1.z < 0.0, "{t1}");
        let (_, t2) = u(1); // rear left, CCW
        assert!(t2.x > 0.0 && t2.y > 0.0 && t2.z < 0.0, "{t2}");
        let (_, t3) = u(2); // front left, CW
        assert!(t3.x > 0.0 && t3.y < 0.0 && t3.z > 0.0, "{t3}");
        let (_, t4) = u(3); // rear right, CW
        assert!(t4.x < 0.0 && t4.y > 0.0 && t4.z > 0.0, "{t4}");
    }

    #[test]
    fn world_response_to_body_torques() {
        let af = sih();
        let h = af.hover_rotor_speed_rad_s();
        let run = |tau: Vector3<f64>, yaw: f64| {
            let mut s = QuadState::hover(Vector3::new(0.0, 0.0, 50.0), yaw, &af);
            let w = af.mix(af.mass_kg() * GRAVITY_M_S2, &tau);
            for _ in 0..100 {
                step(&af, &mut s, &w, 0.002);
            }
            // Level the torques off and coast a little with hover thrust.
            for _ in 0..100 {
                step(&af, &mut s, &[h; 4], 0.002);
            }
            s
        };
        // Positive pitch torque (about +y left) tilts the nose down: accelerates +x body.
        let s = run(Vector3::new(0.0, 0.02, 0.0), 0.0);
        assert!(
            s.velocity_enu.x > 0.01 && s.roll_pitch_rad().1 > 0.0,
            "{}",
            s.velocity_enu
        );
        // With yaw = 90° the nose points north: same torque accelerates +y world.
        let s = run(Vector3::new(0.0, 0.02, 0.0), std::f64::consts::FRAC_PI_2);
        assert!(
            s.velocity_enu.y > 0.01 && s.velocity_enu.x.abs() < 1e-3,
            "{}",
            s.velocity_enu
        );
        // Positive roll torque (about +x forward) lifts the left side: accelerates −y body.
        let s = run(Vector3::new(0.02, 0.0, 0.0), 0.0);
        assert!(
            s.velocity_enu.y < -0.01 && s.roll_pitch_rad().0 > 0.0,
            "{}",
            s.velocity_enu
        );
        // Positive yaw torque turns counter-clockwise seen from above (yaw increases).
        let s = run(Vector3::new(0.0, 0.0, 0.01), 0.0);
        assert!(s.yaw_rad() > 0.01 && s.angular_velocity_flu.z > 0.0);
        // Full equal rotors lift the drone.
        let mut s = QuadState::hover(Vector3::new(0.0, 0.0, 1.0), 0.3, &af);
        for _ in 0..100 {
            step(&af, &mut s, &[1.1 * h; 4], 0.002);
        }
        assert!(s.velocity_enu.z > 0.0 && s.velocity_enu.xy().norm() < 1e-12);
    }

    #[test]
    fn motor_lag_is_exact_first_order() {
        let af = sih();
        let mut s = QuadState::hover(Vector3::new(0.0, 0.0, 100.0), 0.0, &af);
        s.rotor_speed_rad_s = [0.0; 4];
        let cmd = [800.0; 4];
        // After one time constant: ω = 800 (1 − e^{−1}) = 505.69 rad/s, for any dt.
        for dt in [0.002f64, 0.001, 0.0125] {
            let mut s = s;
            let n = (0.05 / dt).round() as usize;
            for _ in 0..n {
                step(&af, &mut s, &cmd, dt);
            }
            let e = 800.0 * (1.0 - (-1.0f64).exp());
            assert!(
                (s.rotor_speed_rad_s[0] - e).abs() < 1e-9,
                "{dt}: {:?}",
                s.rotor_speed_rad_s
            );
        }
        // Commands are clamped to [0, ω_max].
        step(&af, &mut s, &[5000.0, -5.0, f64::NAN, 100.0], 10.0);
        assert_eq!(s.rotor_speed_rad_s[0], af.config.max_rotor_speed_rad_s);
        assert_eq!(s.rotor_speed_rad_s[1], 0.0);
        assert_eq!(s.rotor_speed_rad_s[2], 0.0);
    }

    #[test]
    fn ground_contact_stops_and_holds() {
        let af = sih();
        let mut s = QuadState::hover(Vector3::new(0.0, 0.0, 0.5), 0.0, &af);
        s.velocity_enu = Vector3::new(2.0, 0.0, -3.0);
        let low = [0.5 * af.hover_rotor_speed_rad_s(); 4];
        let mut impact = 0.0f64;
        let mut contacts = 0;
        for _ in 0..1000 {
            let o = step(&af, &mut s, &low, 0.002);
            assert!(s.position_enu.z >= 0.0);
            if o.ground_contact {
                contacts += 1;
                impact = impact.max(o.ground_impact_speed_m_s);
            }
        }
        assert!(contacts > 800);
        // v_z at impact ≈ −√(3² + 2·g_eff·0.5), above 3 m/s.
        assert!(impact > 3.0, "{impact}");
        assert_eq!(s.position_enu.z, 0.0);
        assert!(s.velocity_enu.norm() < 1e-3, "{}", s.velocity_enu);
        let o = step(&af, &mut s, &low, 0.002);
        assert!(o.ground_contact && o.ground_impact_speed_m_s < 0.02);
    }
}
