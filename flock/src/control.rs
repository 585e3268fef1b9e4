//! Cascaded quadcopter controller: velocity loop → thrust vector and attitude → geometric
//! SO(3) attitude loop → mixer with rotor saturation.
//!
//! Owns [`Setpoint`] (the two setpoint kinds an autopilot takes over MAVLink) and
//! [`CascadeController`] (its integrator and yaw-reference state). Gains come from the
//! airframe's `[gains]` table ([`crate::airframe::ControlGains`]). Run it every physics step.
//!
//! # Velocity loop (world ENU)
//!
//! ```text
//! e_v  = v_sp − v
//! I   ← clamp(I + k_i ∘ e_v dt, ±i_limit)                (frozen while a is saturated)
//! a_d  = k_p ∘ e_v + I + (k_d/m) v_sp                    (drag feed-forward)
//! a_d,z ∈ [−min(a_max, 0.75 g), a_max],  |a_d,xy| ≤ min(a_max, (g + a_d,z) tan θ_max)
//! f    = m (a_d + g e3)                                  desired thrust vector
//! T    = f_z / b3_z          (b3 = R e3; b3_z > ½; else 4 f_z max(b3_z, 0))
//! b3_d = f/|f|,  b1_d = b2_c × b3_d / |b2_c × b3_d|,
//!        b2_c = (−sin ψ_d, cos ψ_d, 0)
//! ```
//!
//! (This is Lee's construction with the heading reference taken through b2_c, as PX4
//! does: the nose b1_d then lies in the vertical plane of heading ψ_d, so the Z-Y-X Euler
//! yaw of R_d = [b1_d b3_d×b1_d b3_d] is exactly ψ_d at any tilt.) The collective keeps
//! the *vertical* thrust at m (g + a_d,z) while the body lags behind b3_d (Lee's
//! projection f·b3 gives away vertical thrust whenever the tilt is off, and loses height
//! in every manoeuvre); when b3 = b3_d it is |f|.
//!
//! An attitude setpoint replaces this with `(b1_d, b3_d)` = the first and third columns of
//! `R(q_sp)` and `T = thrust_normalised · 4 k_t ω_max²`.
//!
//! # Attitude loop: tilt first, then yaw (body FLU)
//!
//! Lee's error `e_R = ½ vee(R_dᵀR − RᵀR_d)` mixes a large heading error into its roll and
//! pitch parts (a pure 180° heading error with a tilt is even a symmetric R_dᵀR, e_R = 0:
//! the drone neither turns nor tilts), and clamping it per axis turns the tilt correction
//! further. So, like PX4's reduced attitude, the error is split into the shortest rotation
//! Q taking the thrust axis onto b3_d and a heading error about it:
//!
//! ```text
//! z = Rᵀ b3_d,  x = Rᵀ b1_d,  c = z_3 = cos θ                (θ the tilt error)
//! n sin θ = e3 × z = (−z_2, z_1, 0)                          (unit n if c ≤ 0)
//! Qᵀ x = (h_1, h_2, 0) = (cos ψ_e, sin ψ_e, 0),  h_i = x_i − x_3 z_i / (1 + c)
//! ε(ψ_e) = 2 h_2 / (1 + h_1)  if h_1 > 0 (= 2 tan(ψ_e/2)),  else ±2 (1 − h_1)
//! Ω_c,xy = sat_norm(k̂_R,xy/k̂_Ω,xy ∘ n sin θ, tilt_rate_max)      (direction kept)
//! Ω_c,z  = clamp((k̂_R,z/k̂_Ω,z) c ε(ψ_e), ±yaw_rate_max)        (0 if c ≤ 0)
//! e_Ω = Ω − Rᵀ R_d Ω_d   (R_d Ω_d = ψ̇_d e3)
//! τ   = J k̂_Ω ∘ (Ω_c − e_Ω) + Ω × JΩ
//! ```
//!
//! For small errors this is Lee's law `τ = J (−k̂_R ∘ e_R − k̂_Ω ∘ e_Ω) + Ω × JΩ` (k_R =
//! J k̂_R, k_Ω = J k̂_Ω of the paper, per axis) to first order. The tilt rate is clamped in
//! norm, so a saturated correction still turns the thrust axis straight towards b3_d; the
//! heading is corrected about body z, which does not move the thrust axis, with a gain
//! weighted by cos θ (yaw waits while the tilt is far off; ε is monotone in |ψ_e| up to
//! 180°, so a reversal turns at the full yaw rate, never stalls at ψ_e = π, where the sign
//! is taken positive). The rate clamps keep the loop from demanding torques the rotors
//! (behind their lag) cannot give.
//!
//! # Mixer
//!
//! [`Airframe::mix`] solves `[T', τ] = M ω²` with saturation (roll/pitch > thrust > yaw),
//! with the collective compensated for the motor lag, `T' = T + (T − k_t Σ ω_i²)` from the
//! rotors' present speeds: large torque swings through lagging rotors (ω² is convex) give
//! less thrust than the commands ask for, and without this an aggressive flight sinks.
//!
//! # Yaw
//!
//! [`YawCommand::Angle`] tracks a heading; [`YawCommand::Rate`] integrates a heading
//! reference (started at the current heading) at the clamped rate, and stops advancing it
//! while the drone lags more than ~37° behind. Headings are kept as unit vectors
//! (cos ψ, sin ψ) so the loop needs no trig per step.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use crate::airframe::{fclamp, fmax, fmin, Airframe, GRAVITY_M_S2};
use crate::dynamics::QuadState;

/// What the heading should do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum YawCommand {
    /// Hold this heading [rad] (0 = nose east, counter-clockwise positive).
    Angle(f64),
    /// Turn at this rate [rad/s] about world z (clamped to `gains.yaw_rate_max_rad_s`).
    Rate(f64),
}

/// A controller setpoint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Setpoint {
    /// Track a world ENU velocity [m/s] and a heading command.
    Velocity {
        /// Desired velocity, world ENU [m/s].
        velocity_enu: Vector3<f64>,
        /// Heading command.
        yaw: YawCommand,
    },
    /// Track an attitude with a collective thrust.
    Attitude {
        /// Desired attitude, body FLU → world ENU.
        attitude: UnitQuaternion<f64>,
        /// Collective thrust as a fraction (clamped to 0..1) of 4 k_t ω_max².
        thrust_normalised: f64,
    },
}

/// Cascaded velocity/attitude controller state (one per drone).
#[derive(Debug, Clone, Default)]
pub struct CascadeController {
    /// Velocity-loop integral term [m/s²], world ENU.
    integral_m_s2: Vector3<f64>,
    /// Heading reference (cos ψ, sin ψ) of the yaw-rate mode; `None` until first used.
    rate_heading: Option<(f64, f64)>,
    /// Last heading angle of the angle mode and its (cos, sin).
    angle_heading: Option<(f64, f64, f64)>,
}

/// Lag beyond which a yaw-rate reference stops advancing: cos² of ~37°.
const RATE_REF_MAX_LAG_COS_SQ: f64 = 0.64;

impl CascadeController {
    /// A controller at rest (zero integrator, no yaw reference).
    pub fn new() -> Self {
        Self::default()
    }

    /// Clears the integrator and the yaw reference (e.g. at an episode start).
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// The velocity-loop integral term [m/s²] (world ENU).
    pub fn integral_m_s2(&self) -> Vector3<f64> {
        self.integral_m_s2
    }

    /// Rotor speed commands [rad/s] for state `s` and setpoint `sp`; advances the
    /// controller state by `dt_s`. See the module docs for the control law.
    #[inline]
    pub fn update(&mut self, af: &Airframe, s: &QuadState, sp: &Setpoint, dt_s: f64) -> [f64; 4] {
        let r = *s.attitude.to_rotation_matrix().matrix();
        let (thrust, b1_d, b3_d, yaw_rate) = match *sp {
            Setpoint::Velocity { velocity_enu, yaw } => {
                let a = self.velocity_loop(af, s, &velocity_enu, dt_s);
                let f = (a + Vector3::new(0.0, 0.0, GRAVITY_M_S2)) * af.mass_kg();
                let bz = r[(2, 2)];
                let thrust = if bz > 0.5 {
                    f.z / bz
                } else {
                    4.0 * f.z * fmax(bz, 0.0)
                };
                let (c, sn, rate) = self.heading(af, &r, yaw, dt_s);
                // f.z >= 0.25 m g > 0 after the clamps, so |f| > 0.
                let b3 = f * (1.0 / f.norm());
                // b1 = b2_c × b3 / |b2_c × b3| with b2_c = (−sin ψ, cos ψ, 0), computed from
                // f (same direction as b3) so the two square roots run in parallel;
                // |b2_c × f|² = f_z² + (f_x c + f_y s)² >= f_z² > 0.
                let b1 = Vector3::new(c * f.z, sn * f.z, -sn * f.y - c * f.x);
                let b1 = b1 * (1.0 / b1.norm());
                (thrust, b1, b3, rate)
            }
            Setpoint::Attitude {
                attitude,
                thrust_normalised,
            } => {
                self.integral_m_s2 = Vector3::zeros();
                self.rate_heading = None;
                let t = fclamp(thrust_normalised, 0.0, 1.0) * af.max_collective_thrust_n();
                let rd = attitude.to_rotation_matrix();
                let rd = rd.matrix();
                (t, rd.column(0).into_owned(), rd.column(2).into_owned(), 0.0)
            }
        };
        let tau = attitude_torque(af, &r, &b1_d, &b3_d, yaw_rate, &s.angular_velocity_flu);
        // Motor-lag compensation of the collective: T + (T − T_rotors), T_rotors = k_t Σ ω_i²
        // of the rotors' present speeds (module docs).
        let w = &s.rotor_speed_rad_s;
        let t_rotors =
            af.config.thrust_coeff * (w[0] * w[0] + w[1] * w[1] + w[2] * w[2] + w[3] * w[3]);
        af.mix(2.0 * thrust - t_rotors, &tau)
    }

    #[inline]
    fn velocity_loop(
        &mut self,
        af: &Airframe,
        s: &QuadState,
        v_sp: &Vector3<f64>,
        dt: f64,
    ) -> Vector3<f64> {
        let g = &af.config.gains;
        let e = v_sp - s.velocity_enu;
        let lim = g.velocity_i_limit_m_s2;
        let mut i_new = self.integral_m_s2;
        for k in 0..3 {
            i_new[k] = fclamp(i_new[k] + g.velocity_i[k] * e[k] * dt, -lim, lim);
        }
        let mut a = Vector3::new(
            g.velocity_p[0] * e.x,
            g.velocity_p[1] * e.y,
            g.velocity_p[2] * e.z,
        ) + i_new
            + v_sp * af.lin_drag_per_mass;
        let amax = g.max_accel_m_s2;
        let az_min = -fmin(amax, 0.75 * GRAVITY_M_S2);
        let mut sat_z = false;
        if a.z > amax {
            a.z = amax;
            sat_z = true;
        } else if a.z < az_min {
            a.z = az_min;
            sat_z = true;
        }
        let h_lim = fmin((GRAVITY_M_S2 + a.z) * af.tan_max_tilt, amax);
        let h2 = a.x * a.x + a.y * a.y;
        let mut sat_xy = false;
        if h2 > h_lim * h_lim {
            let k = h_lim / h2.sqrt();
            a.x *= k;
            a.y *= k;
            sat_xy = true;
        }
        if !sat_xy {
            self.integral_m_s2.x = i_new.x;
            self.integral_m_s2.y = i_new.y;
        }
        if !sat_z {
            self.integral_m_s2.z = i_new.z;
        }
        a
    }

    /// Desired heading (cos ψ, sin ψ) and the feed-forward yaw rate.
    #[inline]
    fn heading(
        &mut self,
        af: &Airframe,
        r: &Matrix3<f64>,
        yaw: YawCommand,
        dt: f64,
    ) -> (f64, f64, f64) {
        match yaw {
            YawCommand::Angle(psi) => {
                self.rate_heading = None;
                match self.angle_heading {
                    Some((a, c, s)) if a == psi => (c, s, 0.0),
                    _ => {
                        let (s, c) = psi.sin_cos();
                        self.angle_heading = Some((psi, c, s));
                        (c, s, 0.0)
                    }
                }
            }
            YawCommand::Rate(rate) => {
                let m = af.config.gains.yaw_rate_max_rad_s;
                let rate = fclamp(rate, -m, m);
                // Nose direction projected on the horizontal plane.
                let (hx, hy) = (r[(0, 0)], r[(1, 0)]);
                let (c, s) = match self.rate_heading {
                    Some(h) => h,
                    None => {
                        let n2 = hx * hx + hy * hy;
                        if n2 > 1e-12 {
                            let n = n2.sqrt();
                            (hx / n, hy / n)
                        } else {
                            (1.0, 0.0)
                        }
                    }
                };
                let dot = c * hx + s * hy;
                let lagging =
                    dot < 0.0 || dot * dot < RATE_REF_MAX_LAG_COS_SQ * (hx * hx + hy * hy);
                let (c, s) = if lagging {
                    (c, s)
                } else {
                    let d = rate * dt;
                    let d2 = d * d;
                    let (sd, cd) = if d2 < 0.01 {
                        // Taylor series (error < 1e-16 for |d| < 0.1), no division.
                        (
                            d * (1.0
                                + d2 * (-1.0 / 6.0 + d2 * (1.0 / 120.0 - d2 * (1.0 / 5040.0)))),
                            1.0 + d2 * (-0.5 + d2 * (1.0 / 24.0 - d2 * (1.0 / 720.0))),
                        )
                    } else {
                        d.sin_cos()
                    };
                    let (c2, s2) = (c * cd - s * sd, s * cd + c * sd);
                    let k = 1.5 - 0.5 * (c2 * c2 + s2 * s2);
                    (c2 * k, s2 * k)
                };
                self.rate_heading = Some((c, s));
                (c, s, if lagging { 0.0 } else { rate })
            }
        }
    }
}

/// The attitude control torque [N·m, body FLU] for the desired nose `b1_d` and thrust
/// axis `b3_d` (world, unit, orthogonal): tilt first, then yaw (module docs).
#[inline]
fn attitude_torque(
    af: &Airframe,
    r: &Matrix3<f64>,
    b1_d: &Vector3<f64>,
    b3_d: &Vector3<f64>,
    yaw_rate: f64,
    om: &Vector3<f64>,
) -> Vector3<f64> {
    let g = &af.config.gains;
    // The desired axes in the body frame: z = Rᵀ b3_d, x = Rᵀ b1_d.
    let body =
        |v: &Vector3<f64>| Vector3::new(r.column(0).dot(v), r.column(1).dot(v), r.column(2).dot(v));
    let z = body(b3_d);
    let x = body(b1_d);
    let cos_tilt = z.z;
    // Tilt error: e3 × z = sin θ n, n the (horizontal, body) axis of the shortest rotation
    // taking the thrust axis onto b3_d.
    let (mut tx, mut ty) = (-z.y, z.x);
    let yaw_err = if cos_tilt > 0.0 {
        // Nose error left after that rotation Q: Qᵀ x = (h_x, h_y, 0) = (cos ψ_e, sin ψ_e, 0).
        let k = x.z / (1.0 + cos_tilt);
        let (hx, hy) = (x.x - k * z.x, x.y - k * z.y);
        // A monotone odd function of ψ_e: 2 tan(ψ_e/2) up to 90°, then 2 (1 − cos ψ_e);
        // weighted by cos θ (tilt before yaw).
        let e = if hx > 0.0 {
            2.0 * hy / (1.0 + hx)
        } else if hy >= 0.0 {
            2.0 * (1.0 - hx)
        } else {
            -2.0 * (1.0 - hx)
        };
        e * cos_tilt
    } else {
        // Tilt error beyond 90°: rotate upright at the full rate, no yaw.
        let n2 = tx * tx + ty * ty;
        if n2 > 1e-12 {
            let k = 1.0 / n2.sqrt();
            tx *= k;
            ty *= k;
        } else {
            tx = 1.0;
        }
        0.0
    };
    let (k, m) = (&af.att_rate_gain, &af.att_rate_max);
    // Rate command: the tilt part clamped in norm (its direction kept), yaw on its own.
    let (mut ox, mut oy) = (k.x * tx, k.y * ty);
    let h2 = ox * ox + oy * oy;
    if h2 > m.x * m.x {
        let s = m.x / h2.sqrt();
        ox *= s;
        oy *= s;
    }
    let om_c = Vector3::new(ox, oy, fclamp(k.z * yaw_err, -m.z, m.z));
    // Rᵀ (ψ̇ e3) = ψ̇ × (third row of R).
    let e_om = om - Vector3::new(r[(2, 0)], r[(2, 1)], r[(2, 2)]) * yaw_rate;
    let j_om = af.inertia.component_mul(om);
    let alpha = Vector3::new(
        g.rate_d[0] * (om_c.x - e_om.x),
        g.rate_d[1] * (om_c.y - e_om.y),
        g.rate_d[2] * (om_c.z - e_om.z),
    );
    af.inertia.component_mul(&alpha) + om.cross(&j_om)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::dynamics::step;

    const DT: f64 = 0.002;

    fn vel(v: Vector3<f64>) -> Setpoint {
        Setpoint::Velocity {
            velocity_enu: v,
            yaw: YawCommand::Angle(0.0),
        }
    }

    /// Runs `n` steps with setpoint `sp`, calling `f` after each step.
    fn run(
        af: &Airframe,
        s: &mut QuadState,
        c: &mut CascadeController,
        sp: &Setpoint,
        n: usize,
        mut f: impl FnMut(usize, &QuadState),
    ) {
        for k in 0..n {
            let w = c.update(af, s, sp, DT);
            for wi in w {
                assert!(wi >= 0.0 && wi <= af.config.max_rotor_speed_rad_s);
            }
            step(af, s, &w, DT);
            f(k, s);
        }
    }

    /// Velocity step of 1 m/s along `axis` from hover: (5 % settling time [s], peak,
    /// largest speed along the other axes).
    fn step_response(af: &Airframe, axis: usize) -> (f64, f64, f64) {
        let mut s = QuadState::hover(Vector3::new(0.0, 0.0, 20.0), 0.0, af);
        let mut c = CascadeController::new();
        let mut v_sp = Vector3::zeros();
        v_sp[axis] = 1.0;
        let mut last_out = 0.0;
        let mut peak = 0.0f64;
        let mut cross = 0.0f64;
        run(af, &mut s, &mut c, &vel(v_sp), 2000, |k, s| {
            let v = s.velocity_enu[axis];
            peak = peak.max(v);
            if (v - 1.0).abs() > 0.05 {
                last_out = (k + 1) as f64 * DT;
            }
            for j in 0..3 {
                if j != axis {
                    cross = cross.max(s.velocity_enu[j].abs());
                }
            }
        });
        (last_out, peak, cross)
    }

    #[test]
    fn velocity_step_response_both_presets() {
        for name in Airframe::PRESETS {
            let af = Airframe::preset(name).unwrap();
            for axis in [0, 1, 2] {
                let (ts, peak, cross) = step_response(&af, axis);
                eprintln!("{name} axis {axis}: settle {ts:.3} s, peak {peak:.3}, cross-axis {cross:.3} m/s");
                // The other axes stay near zero (altitude dips while the thrust catches up
                // with the tilt through the motor lag).
                assert!(cross < 0.15, "{name} axis {axis}: cross-axis speed {cross}");
                assert!(ts <= 1.5, "{name} axis {axis}: settling {ts} s");
                assert!(peak <= 1.2, "{name} axis {axis}: overshoot {peak}");
            }
        }
    }

    #[test]
    fn velocity_setpoints_move_in_enu() {
        let af = Airframe::preset("sih-quadx").unwrap();
        for (v, yaw) in [
            (Vector3::new(1.0, 0.0, 0.0), 1.0),
            (Vector3::new(0.0, 1.0, 0.0), -2.0),
            (Vector3::new(0.0, 0.0, 1.0), 0.5),
            (Vector3::new(0.0, 0.0, -1.0), 3.0),
        ] {
            let mut s = QuadState::hover(Vector3::new(0.0, 0.0, 20.0), yaw, &af);
            let mut c = CascadeController::new();
            let sp = Setpoint::Velocity {
                velocity_enu: v,
                yaw: YawCommand::Angle(yaw),
            };
            run(&af, &mut s, &mut c, &sp, 1000, |_, _| {});
            let d = s.position_enu - Vector3::new(0.0, 0.0, 20.0);
            assert!((d - v * 2.0).norm() < 0.5, "{v}: moved {d}");
            assert!((s.yaw_rad() - yaw).abs() < 1e-3);
        }
    }

    #[test]
    fn hover_holds_position_both_presets() {
        for name in Airframe::PRESETS {
            let af = Airframe::preset(name).unwrap();
            for perturbed in [false, true] {
                let p0 = Vector3::new(3.0, -2.0, 10.0);
                let mut s = QuadState::hover(p0, 0.3, &af);
                if perturbed {
                    s.velocity_enu = Vector3::new(0.05, -0.05, 0.03);
                    s.attitude = UnitQuaternion::from_euler_angles(0.03, -0.02, 0.3);
                    s.angular_velocity_flu = Vector3::new(0.2, -0.1, 0.1);
                }
                let mut c = CascadeController::new();
                let sp = Setpoint::Velocity {
                    velocity_enu: Vector3::zeros(),
                    yaw: YawCommand::Angle(0.3),
                };
                let mut worst = 0.0f64;
                run(&af, &mut s, &mut c, &sp, 5000, |_, s| {
                    worst = worst.max((s.position_enu - p0).amax());
                });
                eprintln!("{name} perturbed={perturbed}: worst {worst:.4} m");
                assert!(
                    worst < 0.05,
                    "{name} perturbed={perturbed}: drift {worst} m"
                );
                if !perturbed {
                    assert!(worst < 1e-9, "{name}: exact hover drifted {worst}");
                }
            }
        }
    }

    #[test]
    fn attitude_setpoint_tilts() {
        for name in Airframe::PRESETS {
            let af = Airframe::preset(name).unwrap();
            let hover = af.mass_kg() * GRAVITY_M_S2 / af.max_collective_thrust_n();
            for (roll, pitch, yaw) in [(0.2, 0.0, 0.0), (0.0, -0.3, 0.5), (0.1, 0.15, -1.0)] {
                let mut s = QuadState::hover(Vector3::new(0.0, 0.0, 50.0), yaw, &af);
                let mut c = CascadeController::new();
                let q = UnitQuaternion::from_euler_angles(roll, pitch, yaw);
                let sp = Setpoint::Attitude {
                    attitude: q,
                    thrust_normalised: hover,
                };
                run(&af, &mut s, &mut c, &sp, 400, |_, _| {});
                let err = s.attitude.angle_to(&q);
                assert!(err < 0.01, "{name}: error {err} rad");
                let (r, p) = s.roll_pitch_rad();
                assert!((r - roll).abs() < 0.01 && (p - pitch).abs() < 0.01);
            }
        }
    }

    #[test]
    fn yaw_angle_and_rate_modes() {
        for name in Airframe::PRESETS {
            let af = Airframe::preset(name).unwrap();
            let mut s = QuadState::hover(Vector3::new(0.0, 0.0, 20.0), 0.0, &af);
            let mut c = CascadeController::new();
            let sp = Setpoint::Velocity {
                velocity_enu: Vector3::zeros(),
                yaw: YawCommand::Angle(1.5),
            };
            run(&af, &mut s, &mut c, &sp, 1500, |_, _| {});
            assert!((s.yaw_rad() - 1.5).abs() < 0.01, "{name}: {}", s.yaw_rad());
            let sp = Setpoint::Velocity {
                velocity_enu: Vector3::zeros(),
                yaw: YawCommand::Rate(-1.0),
            };
            run(&af, &mut s, &mut c, &sp, 1000, |_, _| {});
            // Two seconds at −1 rad/s from 1.5 rad, minus a short lag.
            let y = s.yaw_rad();
            assert!((y - (-0.5)).abs() < 0.1, "{name}: {y}");
            assert!((s.angular_velocity_flu.z + 1.0).abs() < 0.05);
        }
    }

    /// Heading of a horizontal velocity setpoint as [`crate::env`] commands it: the
    /// direction of the setpoint, kept while the setpoint is below 0.3 m/s.
    fn heading_of(v: &Vector3<f64>, last: f64) -> f64 {
        if v.x * v.x + v.y * v.y > 0.09 {
            v.y.atan2(v.x)
        } else {
            last
        }
    }

    /// Tilt of the body z axis from the vertical [deg].
    fn tilt_deg(s: &QuadState) -> f64 {
        s.body_z_enu().z.clamp(-1.0, 1.0).acos().to_degrees()
    }

    /// Random horizontal velocity setpoints (direction uniform, norm uniform in 0..3 m/s)
    /// changed every 0.3 s for 20 s, yaw = their direction, from hover at 6 m: (minimum and
    /// maximum altitude [m], maximum tilt [deg], worst speed beyond 3 m/s [m/s]).
    fn random_setpoints(af: &Airframe, seed: u64) -> (f64, f64, f64, f64) {
        let mut rng = crate::rng::Rng::new(seed);
        let mut s = QuadState::hover(Vector3::new(0.0, 0.0, 6.0), 0.0, af);
        let mut c = CascadeController::new();
        let (mut z_min, mut tilt_max, mut excess) = (6.0f64, 0.0f64, 0.0f64);
        let mut z_max = 6.0f64;
        let mut yaw = 0.0;
        for _ in 0..(20.0 / 0.3) as usize {
            let dir = rng.range(-std::f64::consts::PI, std::f64::consts::PI);
            let speed = rng.range(0.0, 3.0);
            let v = Vector3::new(speed * dir.cos(), speed * dir.sin(), 0.0);
            yaw = heading_of(&v, yaw);
            let sp = Setpoint::Velocity {
                velocity_enu: v,
                yaw: YawCommand::Angle(yaw),
            };
            run(af, &mut s, &mut c, &sp, 150, |_, s| {
                z_min = z_min.min(s.position_enu.z);
                z_max = z_max.max(s.position_enu.z);
                tilt_max = tilt_max.max(tilt_deg(s));
                excess = excess.max(s.velocity_enu.norm() - 3.0);
            });
        }
        (z_min, z_max, tilt_max, excess)
    }

    #[test]
    fn random_direction_changes_keep_altitude_and_tilt_both_presets() {
        let mut failures = Vec::new();
        for name in Airframe::PRESETS {
            let af = Airframe::preset(name).unwrap();
            let tilt_lim = af.config.max_tilt_deg + 5.0;
            for seed in [1, 2, 3, 4] {
                let (z_min, z_max, tilt_max, excess) = random_setpoints(&af, seed);
                let what = format!(
                    "{name} seed {seed}: altitude {z_min:.3}..{z_max:.3} m, max tilt \
                     {tilt_max:.1} deg, speed beyond 3 m/s {excess:.2}"
                );
                eprintln!("{what}");
                if z_min <= 5.0 || z_max >= 7.0 || tilt_max >= tilt_lim || excess >= 0.3 {
                    failures.push(what);
                }
            }
        }
        assert!(failures.is_empty(), "{failures:#?}");
    }

    /// Flies at `speed` [m/s] with heading `psi0` (nose along the velocity; or hovers with
    /// that heading when `from_rest`), then turns the setpoint (and the yaw) by `turn`
    /// [rad]: (5 s after the turn) the time [s] after which the velocity error stays below
    /// 0.3 m/s, the largest rise of the error above its running minimum [m/s], and the
    /// largest altitude deviation from the start [m].
    fn reversal(
        af: &Airframe,
        speed: f64,
        psi0: f64,
        turn: f64,
        from_rest: bool,
    ) -> (f64, f64, f64) {
        let z0 = 6.0;
        let mut s = QuadState::hover(Vector3::new(0.0, 0.0, z0), psi0, af);
        let mut c = CascadeController::new();
        let sp_at = |psi: f64| Setpoint::Velocity {
            velocity_enu: Vector3::new(speed * psi.cos(), speed * psi.sin(), 0.0),
            yaw: YawCommand::Angle(psi),
        };
        let mut dz = 0.0f64;
        let sp0 = if from_rest {
            Setpoint::Velocity {
                velocity_enu: Vector3::zeros(),
                yaw: YawCommand::Angle(psi0),
            }
        } else {
            sp_at(psi0)
        };
        run(af, &mut s, &mut c, &sp0, 2000, |_, s| {
            dz = dz.max((s.position_enu.z - z0).abs());
        });
        let sp = sp_at(psi0 + turn);
        let Setpoint::Velocity { velocity_enu, .. } = sp else {
            unreachable!()
        };
        let (mut settle, mut e_min, mut rise) = (0.0, f64::INFINITY, 0.0f64);
        run(af, &mut s, &mut c, &sp, 2500, |k, s| {
            let e = (velocity_enu - s.velocity_enu).norm();
            e_min = e_min.min(e);
            rise = rise.max(e - e_min);
            if e >= 0.3 {
                settle = (k + 1) as f64 * DT;
            }
            dz = dz.max((s.position_enu.z - z0).abs());
        });
        (settle, rise, dz)
    }

    #[test]
    fn velocity_reversals_settle_and_hold_altitude_both_presets() {
        use std::f64::consts::PI;
        let mut failures = Vec::new();
        for name in Airframe::PRESETS {
            let af = Airframe::preset(name).unwrap();
            for speed in [1.0, 2.0, 3.0] {
                for turn in [0.75 * PI, -0.75 * PI, PI] {
                    for (psi0, from_rest) in [(0.0, false), (0.4, false), (-2.0, true)] {
                        let (settle, rise, dz) = reversal(&af, speed, psi0, turn, from_rest);
                        let what = format!(
                            "{name} {speed} m/s turn {:.0} deg from {psi0} (rest: {from_rest}): \
                             settles {settle:.3} s, error rise {rise:.3} m/s, altitude {dz:.3} m",
                            turn.to_degrees()
                        );
                        eprintln!("{what}");
                        if settle >= 2.5 || rise >= 0.25 || dz >= 0.5 {
                            failures.push(what);
                        }
                    }
                }
            }
        }
        assert!(failures.is_empty(), "{failures:#?}");
    }
}
