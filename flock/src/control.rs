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
//! T    = f · R e3                                        collective thrust
//! b3_d = f/|f|,  b1_d = b2_c × b3_d / |b2_c × b3_d|,  b2_d = b3_d × b1_d,
//!        b2_c = (−sin ψ_d, cos ψ_d, 0),  R_d = [b1_d b2_d b3_d]
//! ```
//!
//! (This is Lee's construction with the heading reference taken through b2_c, as PX4
//! does: the nose b1_d then lies in the vertical plane of heading ψ_d, so the Z-Y-X Euler
//! yaw of R_d is exactly ψ_d at any tilt.)
//!
//! An attitude setpoint replaces this with `R_d = R(q_sp)` and
//! `T = thrust_normalised · 4 k_t ω_max²`.
//!
//! # Attitude loop (Lee, Leok & McClamroch 2010, body FLU)
//!
//! ```text
//! e_R = ½ vee(R_dᵀ R − Rᵀ R_d),   e_Ω = Ω − Rᵀ R_d Ω_d   (R_d Ω_d = ψ̇_d e3)
//! τ   = J (−k̂_R ∘ e_R − k̂_Ω ∘ e_Ω) + Ω × JΩ
//!     = J k̂_Ω ∘ (Ω_c − e_Ω) + Ω × JΩ,   Ω_c = −(k̂_R / k̂_Ω) ∘ e_R
//! ```
//!
//! (k_R = J k̂_R, k_Ω = J k̂_Ω of the paper, per axis.) The second form is the same law
//! written as a rate command Ω_c; Ω_c is clamped per axis to `tilt_rate_max_rad_s`
//! (roll, pitch) and `yaw_rate_max_rad_s` (yaw). For errors inside the clamp this is
//! exactly Lee's controller; for large errors it turns at a bounded rate instead of
//! demanding torques the rotors (behind their lag) cannot give, which would otherwise
//! drain collective thrust. Then
//! [`Airframe::mix`] solves `[T, τ] = M ω²` with saturation (roll/pitch > thrust > yaw).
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
        let (thrust, rd, yaw_rate) = match *sp {
            Setpoint::Velocity { velocity_enu, yaw } => {
                let a = self.velocity_loop(af, s, &velocity_enu, dt_s);
                let f = (a + Vector3::new(0.0, 0.0, GRAVITY_M_S2)) * af.mass_kg();
                let thrust = fmax(f.dot(&r.column(2).into_owned()), 0.0);
                let (c, sn, rate) = self.heading(af, &r, yaw, dt_s);
                // f.z >= 0.25 m g > 0 after the clamps, so |f| > 0.
                let b3 = f * (1.0 / f.norm());
                // b1 = b2_c × b3 / |b2_c × b3| with b2_c = (−sin ψ, cos ψ, 0), computed from
                // f (same direction as b3) so the two square roots run in parallel;
                // |b2_c × f|² = f_z² + (f_x c + f_y s)² >= f_z² > 0.
                let b1 = Vector3::new(c * f.z, sn * f.z, -sn * f.y - c * f.x);
                let b1 = b1 * (1.0 / b1.norm());
                let b2 = b3.cross(&b1);
                (thrust, Matrix3::from_columns(&[b1, b2, b3]), rate)
            }
            Setpoint::Attitude {
                attitude,
                thrust_normalised,
            } => {
                self.integral_m_s2 = Vector3::zeros();
                self.rate_heading = None;
                let t = fclamp(thrust_normalised, 0.0, 1.0) * af.max_collective_thrust_n();
                (t, *attitude.to_rotation_matrix().matrix(), 0.0)
            }
        };
        let tau = attitude_torque(af, &r, &rd, yaw_rate, &s.angular_velocity_flu);
        af.mix(thrust, &tau)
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

/// The geometric attitude control torque [N·m, body FLU] (module docs).
#[inline]
fn attitude_torque(
    af: &Airframe,
    r: &Matrix3<f64>,
    rd: &Matrix3<f64>,
    yaw_rate: f64,
    om: &Vector3<f64>,
) -> Vector3<f64> {
    let g = &af.config.gains;
    // E = R_dᵀ R, E_ij = (R_d column i)·(R column j); vee(E − Eᵀ) = (E21−E12, E02−E20, E10−E01).
    let e = |i: usize, j: usize| rd.column(i).dot(&r.column(j));
    let e_r = Vector3::new(e(2, 1) - e(1, 2), e(0, 2) - e(2, 0), e(1, 0) - e(0, 1)) * 0.5;
    // Rᵀ (ψ̇ e3) = ψ̇ × (third row of R).
    let e_om = om - Vector3::new(r[(2, 0)], r[(2, 1)], r[(2, 2)]) * yaw_rate;
    let j_om = af.inertia.component_mul(om);
    let (k, m) = (&af.att_rate_gain, &af.att_rate_max);
    let om_c = Vector3::new(
        fclamp(-k.x * e_r.x, -m.x, m.x),
        fclamp(-k.y * e_r.y, -m.y, m.y),
        fclamp(-k.z * e_r.z, -m.z, m.z),
    );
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
}
