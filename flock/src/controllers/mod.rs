//! Controllers: whatever turns a drone's local [`Observation`] into a velocity
//! setpoint. Rule-based flocking baselines live here; the learned policy
//! implements the same [`Controller`] trait in the policy crate.
//!
//! Every controller sees only what the drone itself observes (its own state,
//! the neighbours the communication model let through, its rays, the goal
//! direction and its corridor offsets) plus the mission parameters in
//! [`Mission`]; none reads the world directly.
//!
//! # What the three baselines share (adaptations to this airframe and sensor)
//! - **Planar flocking, held altitude.** Obstacles are full-height prisms and the rays
//!   are horizontal, so every model steers in the horizontal plane (neighbour terms
//!   use true 3-D offsets, their horizontal part steers); each drone holds the
//!   vertical corridor offset at which it was first seen (clamped 1 m inside the
//!   corridor) with v_z = 1 1/s · error, |v_z| ≤ ½ v_max, and the vertical channel is
//!   served first when the norm is clipped to v_max.
//! - **Detour** (`detour`): the goal-seeking direction slides around obstacle
//!   points ahead (weight 0 at d_scan to 1 at d_min^b), passing on the side it
//!   already leans to (head-on: towards the corridor axis).
//! - **Setpoint shaping** (`Memory::shape`): slew limit ½ a_max of the airframe
//!   (braking up to a_max), turn-rate limit [`TURN_MAX_RAD_S`] while the heading
//!   follows the setpoint, and a speed cap 0.4 + (v_max − 0.4)·cos²Δψ while the
//!   setpoint points Δψ away from the nose. The environment points the nose along
//!   the horizontal setpoint; with jumpy setpoints (rule-based terms switching as
//!   the rays turn with the nose) the airframe's velocity loop lost track by up to
//!   3 m/s, tilted past its 35° limit and fell several metres, which was the main
//!   cause of crashes (ground and obstacle) before this shaping.

use nalgebra::Vector3;

use crate::obs::Observation;
use crate::scenario::Scenario;

mod guard;
mod olfati_saber;
mod reynolds;
mod shield;
mod vasarhelyi;

pub use guard::CorridorGuard;
pub use olfati_saber::OlfatiSaber;
pub use reynolds::Reynolds;
pub use shield::{FilterState, Guarded, SafetyFilter, Shield, ShieldMemory, MEMORY_POINTS};
pub use vasarhelyi::Vasarhelyi;

/// One drone's decision: a velocity setpoint (ENU, m/s); the environment clips its
/// norm to v_max.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Action {
    /// Commanded velocity (ENU, m/s).
    pub velocity_enu: Vector3<f64>,
}

/// Decides for a batch of drones (one environment's swarm, or one drone).
pub trait Controller: Send {
    /// Name used in reports.
    fn name(&self) -> &str;
    /// Writes one action per observation; entries for inactive drones may be left as
    /// they are.
    fn act(&mut self, obs: &[Observation], actions: &mut [Action]);
}

/// Mission parameters a drone knows before take-off (from the scenario), shared by
/// all rule-based controllers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mission {
    /// Speed bound (m/s).
    pub v_max_m_s: f64,
    /// Communication range (m).
    pub d_com_m: f64,
    /// Perception range (m).
    pub d_scan_m: f64,
    /// Field of view (rad).
    pub fov_rad: f64,
    /// Number of rays.
    pub rays: usize,
    /// Minimum separation (m).
    pub d_min_separation_m: f64,
    /// Minimum obstacle distance (m).
    pub d_min_obstacle_m: f64,
    /// Corridor on.
    pub corridor: bool,
    /// Corridor half-width (m).
    pub half_width_m: f64,
    /// Corridor half-height (m).
    pub half_height_m: f64,
    /// Horizontal unit vector of the corridor axis (start → goal).
    pub axis_xy: [f64; 2],
    /// Arrival radius (m).
    pub goal_radius_m: f64,
    /// Collision radius of the airframe (m).
    pub body_radius_m: f64,
    /// Control period (s): the time between two decisions.
    pub control_dt_s: f64,
    /// Acceleration bound of the airframe's velocity loop (m/s²).
    pub accel_max_m_s2: f64,
    /// Horizontal proportional gain of the airframe's velocity loop (1/s): it turns a
    /// velocity error into an acceleration, a ≈ k_v (v_sp − v).
    pub velocity_gain_1_s: f64,
}

impl Mission {
    /// The mission of a scenario.
    pub fn of(s: &Scenario) -> Self {
        let c = &s.config;
        let (sx, sy) = (c.start.center_enu_m[0], c.start.center_enu_m[1]);
        let (gx, gy) = (c.goal.position_enu_m[0], c.goal.position_enu_m[1]);
        let l = ((gx - sx).powi(2) + (gy - sy).powi(2)).sqrt();
        Self {
            v_max_m_s: c.v_max_m_s,
            d_com_m: c.sensing.d_com_m,
            d_scan_m: c.sensing.d_scan_m,
            fov_rad: c.sensing.theta_scan_deg.to_radians(),
            rays: c.sensing.rays,
            d_min_separation_m: c.reward.d_min_separation_m,
            d_min_obstacle_m: c.reward.d_min_obstacle_m,
            corridor: c.corridor.enabled,
            half_width_m: c.corridor.half_width_m,
            half_height_m: c.corridor.half_height_m,
            axis_xy: [(gx - sx) / l, (gy - sy) / l],
            goal_radius_m: c.goal.radius_m,
            body_radius_m: s.airframe.collision_radius_m(),
            control_dt_s: s.control_dt_s(),
            accel_max_m_s2: s.airframe.config.gains.max_accel_m_s2,
            velocity_gain_1_s: s.airframe.config.gains.velocity_p[0],
        }
    }

    /// Unit vector to the left of the corridor axis (ENU).
    pub fn left(&self) -> Vector3<f64> {
        Vector3::new(-self.axis_xy[1], self.axis_xy[0], 0.0)
    }

    /// World-frame unit direction of ray `k` for a drone with heading `yaw_rad`.
    pub fn ray_direction(&self, yaw_rad: f64, k: usize) -> Vector3<f64> {
        let a = crate::obs::ray_angle(yaw_rad, self.fov_rad, self.rays, k);
        Vector3::new(a.cos(), a.sin(), 0.0)
    }
}

/// Names accepted by [`by_name`].
pub const NAMES: [&str; 3] = ["reynolds", "olfati-saber", "vasarhelyi"];

/// An unknown controller name.
#[derive(Debug, thiserror::Error)]
#[error("unknown controller `{0}`: expected one of reynolds, olfati-saber, vasarhelyi")]
pub struct UnknownController(pub String);

/// Builds a rule-based controller by name for a scenario (behind the scenario's
/// [`SafetyFilter`]: its corridor guard and obstacle shield, when it has them).
pub fn by_name(name: &str, scenario: &Scenario) -> Result<Box<dyn Controller>, UnknownController> {
    Ok(Guarded::wrap(unfiltered_by_name(name, scenario)?, scenario))
}

/// The rule-based controller [`by_name`] builds, without the scenario's
/// [`SafetyFilter`] (for an environment that filters every action itself, as the
/// Python one does).
pub fn unfiltered_by_name(
    name: &str,
    scenario: &Scenario,
) -> Result<Box<dyn Controller>, UnknownController> {
    let m = Mission::of(scenario);
    Ok(match name {
        "reynolds" => Box::new(Reynolds::new(m)),
        "olfati-saber" => Box::new(OlfatiSaber::new(m)),
        "vasarhelyi" => Box::new(Vasarhelyi::new(m)),
        other => return Err(UnknownController(other.to_string())),
    })
}

/// Clips the norm of `v` to `max`.
#[inline]
pub(crate) fn clip_norm(v: Vector3<f64>, max: f64) -> Vector3<f64> {
    let n = v.norm();
    if n > max && n > 0.0 {
        v * (max / n)
    } else {
        v
    }
}

/// Corridor-keeping velocity shared by the baselines: zero inside `margin` of the
/// walls, growing linearly (gain `k`, 1/s) with the depth beyond it, pointing back in.
pub(crate) fn corridor_push(m: &Mission, o: &Observation, margin: f64, k: f64) -> Vector3<f64> {
    if !m.corridor {
        return Vector3::zeros();
    }
    let mut v = Vector3::zeros();
    let lat_lim = (m.half_width_m - margin).max(0.0);
    let over = o.corridor_lateral_m.abs() - lat_lim;
    if over > 0.0 {
        v -= corridor_left(m, o) * (o.corridor_lateral_m.signum() * k * over);
    }
    let ver_lim = (m.half_height_m - margin.min(m.half_height_m * 0.5)).max(0.0);
    let over = o.corridor_vertical_m.abs() - ver_lim;
    if over > 0.0 {
        v.z -= o.corridor_vertical_m.signum() * k * over;
    }
    v
}

/// Unit vector to the left of the corridor segment nearest to the drone (ENU): from
/// the observation's segment direction, the mission's start → goal axis when the
/// observation carries none. (Around the outside of a bend this is the segment's
/// left, not the radial [`Observation::corridor_left_xy`] the guard bounds: the
/// baselines steer round the bend with it; pulled radially they stalled at the
/// outer corner of bent-5.)
pub(crate) fn corridor_left(m: &Mission, o: &Observation) -> Vector3<f64> {
    let [ax, ay] = o.corridor_axis_xy;
    if ax == 0.0 && ay == 0.0 {
        m.left()
    } else {
        Vector3::new(-ay, ax, 0.0)
    }
}

/// The horizontal unit direction a baseline seeks: towards the goal, except before
/// the last segment of a corridor with bends, where it is the nearest segment's
/// direction pulled back towards the axis (by half the lateral offset in units of the
/// half-width: about 27° at the wall), so the swarm follows the bends instead of
/// cutting them. Within one half-width W of a bend it turns towards the next
/// segment's direction, linearly in the distance left (the next direction alone at
/// the bend and past it: [`Observation::route_axis_xy`], which observation layout 5
/// gives a policy), so drones take the bend round instead of overshooting to the
/// outer wall, where the guard would hold them against any obstacle there.
pub(crate) fn guidance(m: &Mission, o: &Observation) -> Vector3<f64> {
    let dir = match o.route_axis_xy(m.half_width_m) {
        Some(d) if m.corridor => d,
        _ => return horizontal_unit(&o.goal_direction_enu),
    };
    let back = corridor_left(m, o) * (-0.5 * o.corridor_lateral_m / m.half_width_m);
    horizontal_unit(&(dir + back))
}

/// The obstacle points a drone perceives: the rays whose range is a local minimum
/// of the scan (each ≈ the closest point of one obstacle), as (range, unit
/// direction ENU). Pushes into `out` (cleared first).
pub(crate) fn obstacle_points(m: &Mission, o: &Observation, out: &mut Vec<(f64, Vector3<f64>)>) {
    out.clear();
    let r = &o.rays_m;
    let n = r.len();
    for k in 0..n {
        let rho = r[k];
        if rho >= m.d_scan_m {
            continue;
        }
        let wrap = m.fov_rad >= std::f64::consts::TAU - 1e-9;
        let prev = if k > 0 {
            r[k - 1]
        } else if wrap {
            r[n - 1]
        } else {
            f64::INFINITY
        };
        let next = if k + 1 < n {
            r[k + 1]
        } else if wrap {
            r[0]
        } else {
            f64::INFINITY
        };
        if rho <= prev && rho < next {
            out.push((rho, m.ray_direction(o.yaw_rad, k)));
        }
    }
}

/// Per-drone memory shared by the baselines (indexed by drone id, so one controller
/// can fly a whole swarm or a single drone): the last velocity setpoint (for the
/// setpoint slew limit) and the altitude reference (the drone's vertical corridor
/// offset when first seen, kept inside the corridor).
#[derive(Debug, Clone, Default)]
pub(crate) struct Memory {
    last: Vec<Option<Vector3<f64>>>,
    z_ref: Vec<Option<f64>>,
}

impl Memory {
    fn grow(&mut self, id: usize) {
        if self.last.len() <= id {
            self.last.resize(id + 1, None);
            self.z_ref.resize(id + 1, None);
        }
    }

    /// Altitude reference of drone `o.id`: its vertical corridor offset at first
    /// sight, clamped to `±(half_height − margin)` (the corridor axis without corridor).
    pub(crate) fn z_ref(&mut self, m: &Mission, o: &Observation, margin: f64) -> f64 {
        self.grow(o.id);
        let lim = if m.corridor {
            (m.half_height_m - margin).max(0.0)
        } else {
            f64::INFINITY
        };
        *self.z_ref[o.id].get_or_insert_with(|| o.corridor_vertical_m.clamp(-lim, lim))
    }

    /// Setpoint shaping: moves drone `o.id`'s setpoint from the last one towards
    /// `target` by at most `a_max · dt` (the first setpoint starts from the drone's
    /// velocity) and, while both the last and the new setpoint are fast enough to steer
    /// the heading (horizontal speed above [`YAW_HOLD_M_S`]), turns its horizontal
    /// direction by at most `turn_max · dt` (keeping the smaller of the two speeds);
    /// its horizontal speed is capped at [`TURN_SPEED_M_S`] + (v_max − that)·cos²Δψ
    /// (0 beyond 90°), Δψ the angle between the setpoint and the nose, so a drone
    /// turns before it speeds up where its rays do not look. Stores and returns it. The environment points the nose along the horizontal
    /// setpoint, and fast heading changes while tilted make the airframe's velocity
    /// loop lose track (see the report on the environment); braking is never delayed.
    pub(crate) fn shape(
        &mut self,
        o: &Observation,
        target: Vector3<f64>,
        a_max: f64,
        turn_max: f64,
        v_max: f64,
        dt: f64,
    ) -> Vector3<f64> {
        self.grow(o.id);
        let prev = self.last[o.id].unwrap_or(o.velocity_enu);
        // Braking (the part of the change against the last setpoint) may use twice the
        // slew limit; every other change is bounded by `a_max`.
        let dv = target - prev;
        let pn = prev.norm();
        let mut v = if pn > 1e-9 {
            let u = prev / pn;
            let along = dv.dot(&u);
            let brake = along.min(0.0).max(-2.0 * a_max * dt);
            prev + u * brake + clip_norm(dv - u * along.min(0.0), a_max * dt)
        } else {
            prev + clip_norm(dv, a_max * dt)
        };
        let (pn, vn) = (prev.xy().norm(), v.xy().norm());
        if pn > YAW_HOLD_M_S && vn > YAW_HOLD_M_S {
            let (pa, va) = (prev.y.atan2(prev.x), v.y.atan2(v.x));
            let da = wrap_angle(va - pa);
            let lim = turn_max * dt;
            if da.abs() > lim {
                let a = pa + lim * da.signum();
                let s = vn.min(pn);
                v = Vector3::new(a.cos() * s, a.sin() * s, v.z);
            }
        }
        // Look before going fast: the horizontal speed is capped by how far the
        // setpoint points from the nose (the rays look along it).
        let vn = v.xy().norm();
        if vn > YAW_HOLD_M_S {
            let c = (v.x * o.yaw_rad.cos() + v.y * o.yaw_rad.sin()) / vn;
            let cap = TURN_SPEED_M_S + (v_max - TURN_SPEED_M_S) * c.max(0.0).powi(2);
            if vn > cap {
                v.x *= cap / vn;
                v.y *= cap / vn;
            }
        }
        self.last[o.id] = Some(v);
        v
    }
}

/// Horizontal speed a setpoint keeps while it points across or behind the nose (m/s):
/// just above [`YAW_HOLD_M_S`], so the heading still turns towards it.
pub(crate) const TURN_SPEED_M_S: f64 = 0.4;

/// Setpoint turn-rate limit of the baselines (rad/s): half the airframes' yaw-rate
/// bound.
pub const TURN_MAX_RAD_S: f64 = 1.5;

/// Horizontal setpoint speed below which the environment holds the heading (m/s).
pub(crate) const YAW_HOLD_M_S: f64 = 0.3;

/// Wraps an angle to (−π, π].
pub(crate) fn wrap_angle(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let mut a = a % t;
    if a > std::f64::consts::PI {
        a -= t;
    } else if a <= -std::f64::consts::PI {
        a += t;
    }
    a
}

/// Clips a velocity with the vertical channel first: `|v_z| ≤ vz_max`, then the
/// horizontal part to what is left of `v_max`.
pub(crate) fn clip_vertical_first(v: Vector3<f64>, v_max: f64, vz_max: f64) -> Vector3<f64> {
    let vz = v.z.clamp(-vz_max.min(v_max), vz_max.min(v_max));
    let h_max = (v_max * v_max - vz * vz).max(0.0).sqrt();
    let h = clip_norm(Vector3::new(v.x, v.y, 0.0), h_max);
    Vector3::new(h.x, h.y, vz)
}

/// Horizontal unit vector of `v` (zero when `v` has no horizontal part).
pub(crate) fn horizontal_unit(v: &Vector3<f64>) -> Vector3<f64> {
    let h = Vector3::new(v.x, v.y, 0.0);
    let n = h.norm();
    if n > 1e-9 {
        h / n
    } else {
        Vector3::zeros()
    }
}

/// Detour around perceived obstacles (an adaptation shared by the baselines; none of
/// the three papers plans around obstacles it cannot see whole): the part of the
/// desired horizontal unit direction `d` that points into an obstacle point is turned
/// onto the obstacle's tangent, on the side `d` already leans to, with a weight
/// rising linearly from 0 at range `range` to 1 at `near` (m, surface distances).
/// Head-on (no lean) the drone passes on the side of the corridor axis. Returns a unit
/// vector (or `d` when nothing is ahead).
pub(crate) fn detour(
    m: &Mission,
    o: &Observation,
    points: &[(f64, Vector3<f64>)],
    d: Vector3<f64>,
    range: f64,
    near: f64,
) -> Vector3<f64> {
    let mut out = d;
    for &(rho, n) in points {
        let into = d.dot(&n);
        if rho >= range || into <= 0.0 {
            continue;
        }
        let w = ((range - rho) / (range - near).max(1e-9)).clamp(0.0, 1.0);
        // Left tangent of the obstacle direction; flip when d leans right of n.
        let left = Vector3::new(-n.y, n.x, 0.0);
        let lean = n.x * d.y - n.y * d.x;
        let side = if lean.abs() > 1e-3 {
            lean.signum()
        } else if m.corridor && o.corridor_lateral_m.abs() > 1e-6 {
            // Left of the axis: turn right (towards the axis), and vice versa.
            -o.corridor_lateral_m.signum()
        } else {
            1.0
        };
        out += (left * side - n) * (w * into);
    }
    let h = horizontal_unit(&out);
    if h.norm() > 0.0 {
        h
    } else {
        d
    }
}

/// Test fixtures shared by the controller tests.
#[cfg(test)]
pub(crate) mod testutil {
    use super::*;
    use crate::obs::NeighbourObs;

    /// The mission of the shipped scenarios (sih-quadx, corridor along +x).
    pub(crate) fn mission() -> Mission {
        Mission {
            v_max_m_s: 3.0,
            d_com_m: 8.0,
            d_scan_m: 6.0,
            fov_rad: 270f64.to_radians(),
            rays: 18,
            d_min_separation_m: 1.0,
            d_min_obstacle_m: 1.5,
            corridor: true,
            half_width_m: 10.0,
            half_height_m: 3.0,
            axis_xy: [1.0, 0.0],
            goal_radius_m: 4.0,
            body_radius_m: 0.3,
            control_dt_s: 0.02,
            accel_max_m_s2: 6.0,
            velocity_gain_1_s: 3.0,
        }
    }

    /// A drone hovering on the corridor axis, nose east, goal 60 m east, nothing seen.
    pub(crate) fn alone(m: &Mission) -> Observation {
        Observation {
            id: 0,
            active: true,
            rays_m: vec![m.d_scan_m; m.rays],
            goal_direction_enu: Vector3::new(1.0, 0.0, 0.0),
            goal_distance_m: 60.0,
            ..Observation::default()
        }
    }

    /// Adds a hovering neighbour at `rel` (ENU, m).
    pub(crate) fn with_neighbour(mut o: Observation, rel: Vector3<f64>) -> Observation {
        o.neighbours.push(NeighbourObs {
            id: o.neighbours.len() + 1,
            rel_position_enu: rel,
            rel_velocity_enu: -o.velocity_enu,
            distance_m: rel.norm(),
        });
        o
    }

    /// Index of the ray closest to straight ahead (world angle = yaw).
    pub(crate) fn ahead_ray(m: &Mission) -> usize {
        (0..m.rays)
            .min_by(|&a, &b| {
                let fa = crate::obs::ray_angle(0.0, m.fov_rad, m.rays, a).abs();
                let fb = crate::obs::ray_angle(0.0, m.fov_rad, m.rays, b).abs();
                fa.total_cmp(&fb)
            })
            .unwrap_or(0)
    }

    /// Flies `o` for `n` decisions assuming perfect velocity tracking (the drone's
    /// velocity is the last setpoint); the nose, the neighbours' positions and the rays
    /// stay as given (the rays are fixed to the nose). Returns the last setpoint.
    pub(crate) fn settle(c: &mut dyn Controller, mut o: Observation, n: usize) -> Vector3<f64> {
        let mut a = [Action::default()];
        for _ in 0..n {
            c.act(std::slice::from_ref(&o), &mut a);
            let v = a[0].velocity_enu;
            for nb in &mut o.neighbours {
                nb.rel_velocity_enu += o.velocity_enu - v;
            }
            o.velocity_enu = v;
        }
        a[0].velocity_enu
    }

    /// The behaviours every baseline must show, for a constructor `make`.
    pub(crate) fn common_behaviour(make: fn(Mission) -> Box<dyn Controller>) {
        let m = mission();
        // Alone: flies to the goal, at a useful speed, within v_max.
        let v = settle(make(m).as_mut(), alone(&m), 200);
        assert!(v.norm() <= m.v_max_m_s + 1e-9, "{v:?}");
        assert!(v.x > 0.6 * m.v_max_m_s, "alone: {v:?}");
        assert!(v.y.abs() < 0.05 * v.x && v.z.abs() < 0.05, "alone: {v:?}");
        // A hovering neighbour 0.8 m to the left (closer than the separation
        // distance): the first setpoint moves away from it.
        let o = with_neighbour(alone(&m), Vector3::new(0.0, 0.8, 0.0));
        let v = settle(make(m).as_mut(), o, 10);
        assert!(v.y < -0.05, "neighbour on the left: {v:?}");
        // ... and to the right.
        let o = with_neighbour(alone(&m), Vector3::new(0.0, -0.8, 0.0));
        let v = settle(make(m).as_mut(), o, 10);
        assert!(v.y > 0.05, "neighbour on the right: {v:?}");
        // An obstacle straight ahead at 1.2 m, cruising towards it: the drone brakes and
        // turns away (forward speed well below cruising, or a lateral escape).
        let mut o = alone(&m);
        o.velocity_enu = Vector3::new(0.8 * m.v_max_m_s, 0.0, 0.0);
        o.corridor_lateral_m = 2.0;
        let k = ahead_ray(&m);
        for (j, r) in o.rays_m.iter_mut().enumerate() {
            let off = j.abs_diff(k) as f64;
            if off <= 1.0 {
                *r = 1.2 + 0.05 * off;
            }
        }
        let mut c = make(m);
        let mut a = [Action::default()];
        for _ in 0..25 {
            c.act(std::slice::from_ref(&o), &mut a);
        }
        let v = a[0].velocity_enu;
        assert!(v.x < 0.8 * m.v_max_m_s - 0.5, "obstacle ahead: {v:?}");
        // Hovering 0.6 m from a surface straight ahead (goal behind it): backs off.
        let mut o = alone(&m);
        for (j, r) in o.rays_m.iter_mut().enumerate() {
            let off = j.abs_diff(k) as f64;
            if off <= 1.0 {
                *r = 0.6 + 0.03 * off;
            }
        }
        let v = settle(make(m).as_mut(), o, 15);
        assert!(v.x < -0.02, "surface 0.6 m ahead: {v:?}");
        // Many neighbours pressing from all sides: still within v_max.
        let mut o = alone(&m);
        for k in 0..6 {
            let a = k as f64;
            o = with_neighbour(o, Vector3::new(0.5 * a.cos(), 0.5 * a.sin(), 0.1 * a));
        }
        o.rays_m = vec![0.5; m.rays];
        let mut c = make(m);
        for _ in 0..50 {
            c.act(std::slice::from_ref(&o), &mut a);
            assert!(a[0].velocity_enu.norm() <= m.v_max_m_s + 1e-9);
            assert!(a[0].velocity_enu.iter().all(|x| x.is_finite()));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::testutil::*;
    use super::*;

    #[test]
    fn clip_vertical_first_keeps_climb_and_trims_horizontal() {
        let v = clip_vertical_first(Vector3::new(3.0, 0.0, 1.0), 2.0, 1.5);
        assert!((v.z - 1.0).abs() < 1e-12);
        assert!((v.norm() - 2.0).abs() < 1e-12);
        let v = clip_vertical_first(Vector3::new(0.0, 0.0, -5.0), 3.0, 1.5);
        assert_eq!(v, Vector3::new(0.0, 0.0, -1.5));
    }

    #[test]
    fn detour_turns_onto_the_tangent_of_an_obstacle_ahead_only() {
        let m = mission();
        let o = alone(&m);
        let d = Vector3::new(1.0, 0.0, 0.0);
        // Slightly right of the path, at full weight: pass on the left, no part into it.
        let n = Vector3::new(0.995, -0.0998, 0.0).normalize();
        let e = detour(&m, &o, &[(1.0, n)], d, 6.0, 1.5);
        assert!((e.norm() - 1.0).abs() < 1e-9);
        assert!(e.y > 0.5, "{e:?}");
        assert!(e.dot(&n) < 1e-9, "{e:?}");
        // Behind or out of range: unchanged.
        assert_eq!(detour(&m, &o, &[(1.0, -d)], d, 6.0, 1.5), d);
        assert_eq!(detour(&m, &o, &[(7.0, d)], d, 6.0, 1.5), d);
        // Head-on, left of the axis: pass on the right (towards the axis).
        let mut o2 = o.clone();
        o2.corridor_lateral_m = 3.0;
        assert!(detour(&m, &o2, &[(1.0, d)], d, 6.0, 1.5).y < -0.5);
    }

    #[test]
    fn shaping_limits_slew_and_turn_rate_but_brakes_fast() {
        let m = mission();
        let mut mem = Memory::default();
        let mut o = alone(&m);
        o.velocity_enu = Vector3::new(2.0, 0.0, 0.0);
        // First call starts from the velocity; a jump to the side is slew-limited.
        let v = mem.shape(&o, Vector3::new(2.0, 2.0, 0.0), 3.0, 1.5, 3.0, 0.02);
        assert!(
            (v - Vector3::new(2.0, 0.0, 0.0)).norm() <= 0.06 + 1e-9,
            "{v:?}"
        );
        assert!(v.y.atan2(v.x) <= 1.5 * 0.02 + 1e-9);
        // Braking straight back may use twice the slew.
        let b = mem.shape(&o, Vector3::zeros(), 3.0, 1.5, 3.0, 0.02);
        assert!((v.norm() - b.norm() - 0.12).abs() < 1e-6, "{v:?} → {b:?}");
        // Pointing behind the nose caps the speed.
        let mut mem = Memory::default();
        o.velocity_enu = Vector3::new(-0.5, 0.0, 0.0);
        let v = mem.shape(&o, Vector3::new(-3.0, 0.0, 0.0), 100.0, 100.0, 3.0, 0.02);
        assert!((v.norm() - TURN_SPEED_M_S).abs() < 1e-9, "{v:?}");
    }

    #[test]
    fn obstacle_points_are_local_minima_of_the_scan() {
        let m = mission();
        let mut o = alone(&m);
        o.rays_m[3] = 2.0;
        o.rays_m[4] = 1.5;
        o.rays_m[5] = 2.5;
        o.rays_m[12] = 4.0;
        let mut pts = Vec::new();
        obstacle_points(&m, &o, &mut pts);
        assert_eq!(pts.len(), 2);
        assert_eq!(pts[0].0, 1.5);
        assert!((pts[0].1 - m.ray_direction(0.0, 4)).norm() < 1e-12);
        assert_eq!(pts[1].0, 4.0);
    }

    #[test]
    fn by_name_knows_the_three_baselines() {
        for n in NAMES {
            let s = crate::scenario::Scenario::load(std::path::Path::new(
                "../configs/scenarios/open-5.toml",
            ))
            .expect("scenario");
            assert_eq!(by_name(n, &s).expect("known").name(), n);
        }
    }
}
