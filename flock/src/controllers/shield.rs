//! The shield (`[shield]`) and the safety filter that combines it with the corridor
//! guard: what stands between any controller and its drone.
//!
//! # Shield
//! From what the drone observes, two kinds of bound on the velocity setpoint v, with
//! the gain γ:
//! - **obstacles** (`obstacle_margin_m` = m_o): each ray k of the scan that hits
//!   something (range d_k < d_scan, horizontal unit direction u_k) bounds the speed
//!   towards the hit, `v·u_k ≤ γ·(d_k − r − m_o)` with the airframe's collision radius r;
//! - **neighbours** (`neighbour_margin_m` = m_n): each heard neighbour j (distance d_j,
//!   unit direction u_j, its velocity v_j as heard) bounds the closing speed,
//!   `(v − v_j)·u_j ≤ γ·(d_j − d_sep − m_n)` with `reward.d_min_separation_m` = d_sep.
//!   Each drone of a pair applies it, so the pair brakes from both sides.
//!
//! A drone may approach at γ times the room left, so it slows to a stop at the margin,
//! and from inside it is sent back out.
//!
//! **The vehicle's lag** (`response_time_s` = τ). A vehicle whose velocity follows its
//! setpoint as a first-order lag with time constant τ (an autopilot's velocity loop,
//! plus the link's delay) overruns that bound: with room x, `τẍ + ẋ + γx = 0`
//! oscillates when γτ > 1/4 and crosses the margin. So the room is first reduced by
//! the distance covered at the current approach speed during τ: with `a = v_obs·u`
//! the drone's own observed velocity towards the hit (or its closing speed on the
//! neighbour), the bound is `γ·(room − τ·max(a, 0))`. The closed loop is then
//! `τẍ + (1 + γτ)ẋ + γx = (τs + 1)(s + γ)·x = 0`: two real poles, −1/τ and −γ, for
//! every γ and τ, so an approach no faster than γ times the room decays to the margin
//! without crossing it. τ = 0 is the bound above. Motion across each direction (sliding round an
//! obstacle or a neighbour) is untouched, and a setpoint within every bound passes
//! unchanged. Like the guard it works from what the drone observes (its own scan and the
//! neighbour messages it heard, with the noise, dropout, loss and delay of `[realism]`
//! and `[sensing]`), so a real drone flying the virtual world runs exactly this filter.
//!
//! # Combining the bounds
//! Every bound is a half-space and the guard's a box, all convex and all holding the
//! zero setpoint while the drone is outside every margin and its neighbours stand
//! still. [`SafetyFilter::apply`] projects onto them in turn (each violated half-space:
//! remove the excess along its direction; then the guard's clamp), [`PASSES`] times
//! over: alternating projections onto convex sets move towards their intersection, and
//! ending on the guard keeps the corridor bound exact. A fixed number of passes keeps
//! the result deterministic and the cost bounded ((R + K) · [`PASSES`] dot products).

use nalgebra::Vector3;

use super::{Action, Controller, CorridorGuard};
use crate::obs::{ray_angle, Observation};
use crate::scenario::Scenario;

/// Projection passes over the bounds (see the module docs).
pub const PASSES: usize = 3;

/// The shield of a scenario (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shield {
    /// Field of view θ_scan (rad), to know where each ray looks.
    pub fov_rad: f64,
    /// Perception range d_scan (m): a ray at this range saw nothing.
    pub d_scan_m: f64,
    /// The airframe's collision radius r (m).
    pub radius_m: f64,
    /// Obstacle margin m_o (m); `None`: no obstacle bound.
    pub obstacle_margin_m: Option<f64>,
    /// Loss-of-separation distance d_sep (m).
    pub separation_m: f64,
    /// Neighbour margin m_n (m); `None`: no neighbour bound.
    pub neighbour_margin_m: Option<f64>,
    /// Gain γ (1/s).
    pub gain_per_s: f64,
    /// The vehicle's velocity response time τ (s).
    pub response_time_s: f64,
}

/// Removes from `v` its excess over `bound` along the unit vector `u`.
#[inline]
fn bound_along(v: &mut Vector3<f64>, u: &Vector3<f64>, bound: f64) {
    let toward = v.dot(u);
    if toward > bound {
        *v -= u * (toward - bound);
    }
}

impl Shield {
    /// The scenario's shield: `None` unless it has a `[shield]` with a margin set.
    pub fn of(s: &Scenario) -> Option<Self> {
        let c = &s.config;
        let sh = c.shield.as_ref()?;
        if sh.obstacle_margin_m.is_none() && sh.neighbour_margin_m.is_none() {
            return None;
        }
        Some(Self {
            fov_rad: c.sensing.theta_scan_deg.to_radians(),
            d_scan_m: c.sensing.d_scan_m,
            radius_m: s.airframe.collision_radius_m(),
            obstacle_margin_m: sh.obstacle_margin_m,
            separation_m: c.reward.d_min_separation_m,
            neighbour_margin_m: sh.neighbour_margin_m,
            gain_per_s: sh.gain_per_s,
            response_time_s: sh.response_time_s,
        })
    }

    /// One pass over the bounds of a drone that observes `o`.
    fn project(&self, o: &Observation, v: &mut Vector3<f64>) {
        let g = self.gain_per_s;
        let tau = self.response_time_s;
        // The distance still covered at approach speed `a` while the velocity follows.
        let lead = |a: f64| if a > 0.0 { tau * a } else { 0.0 };
        if let Some(m) = self.obstacle_margin_m {
            let rays = o.rays_m.len();
            for (k, &d) in o.rays_m.iter().enumerate() {
                if d.is_nan() || d >= self.d_scan_m {
                    continue; // nothing within range (or a NaN from a broken sensor)
                }
                let (s, c) = ray_angle(o.yaw_rad, self.fov_rad, rays, k).sin_cos();
                let u = Vector3::new(c, s, 0.0);
                let room = d - self.radius_m - m - lead(o.velocity_enu.dot(&u));
                bound_along(v, &u, g * room);
            }
        }
        if let Some(m) = self.neighbour_margin_m {
            for n in &o.neighbours {
                if n.distance_m.is_nan() || n.distance_m <= 1e-6 {
                    continue; // no direction to brake along
                }
                let u = n.rel_position_enu / n.distance_m;
                let theirs = (o.velocity_enu + n.rel_velocity_enu).dot(&u);
                // Closing speed now: ours towards them minus theirs.
                let closing = o.velocity_enu.dot(&u) - theirs;
                let room = n.distance_m - self.separation_m - m - lead(closing);
                bound_along(v, &u, theirs + g * room);
            }
        }
    }
}

/// Every bound a scenario puts on setpoints: its corridor guard and its obstacle shield.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyFilter {
    /// `[corridor] guard_margin_m`.
    pub corridor: Option<CorridorGuard>,
    /// `[shield]`.
    pub shield: Option<Shield>,
}

impl SafetyFilter {
    /// The scenario's filter: `None` when it has neither a guard nor a shield.
    pub fn of(s: &Scenario) -> Option<Self> {
        let f = Self {
            corridor: CorridorGuard::of(s),
            shield: Shield::of(s),
        };
        (f.corridor.is_some() || f.shield.is_some()).then_some(f)
    }

    /// The filtered velocity setpoint of a drone that observes `o` and is commanded `v`.
    pub fn apply(&self, o: &Observation, v: Vector3<f64>) -> Vector3<f64> {
        if !v.iter().all(|x| x.is_finite()) {
            return v; // the environment turns it into a hover
        }
        let Some(shield) = &self.shield else {
            return match &self.corridor {
                Some(g) => g.apply(o, v),
                None => v,
            };
        };
        let mut v = v;
        for _ in 0..PASSES {
            shield.project(o, &mut v);
            if let Some(g) = &self.corridor {
                v = g.apply(o, v);
            }
        }
        v
    }

    /// Filters every active drone's action in place.
    pub fn apply_all(&self, obs: &[Observation], actions: &mut [Action]) {
        for (o, a) in obs.iter().zip(actions.iter_mut()) {
            if o.active {
                a.velocity_enu = self.apply(o, a.velocity_enu);
            }
        }
    }
}

/// A controller whose actions pass through a [`SafetyFilter`].
pub struct Guarded {
    inner: Box<dyn Controller>,
    filter: SafetyFilter,
}

impl Guarded {
    /// `inner` filtered by `filter`.
    pub fn new(inner: Box<dyn Controller>, filter: SafetyFilter) -> Self {
        Self { inner, filter }
    }

    /// `inner` filtered when the scenario has a guard or a shield, else `inner` itself.
    pub fn wrap(inner: Box<dyn Controller>, s: &Scenario) -> Box<dyn Controller> {
        match SafetyFilter::of(s) {
            Some(f) => Box::new(Self::new(inner, f)),
            None => inner,
        }
    }
}

impl Controller for Guarded {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn act(&mut self, obs: &[Observation], actions: &mut [Action]) {
        self.inner.act(obs, actions);
        self.filter.apply_all(obs, actions);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Four rays over 360° (looking at yaw −135°, −45°, 45°, 135°), 6 m range, r 0.3 m,
    /// margin 0.5 m, gain 1/s.
    fn shield() -> Shield {
        Shield {
            fov_rad: std::f64::consts::TAU,
            d_scan_m: 6.0,
            radius_m: 0.3,
            obstacle_margin_m: Some(0.5),
            separation_m: 1.0,
            neighbour_margin_m: Some(0.5),
            gain_per_s: 1.0,
            response_time_s: 0.0,
        }
    }

    fn seeing(rays: [f64; 4], yaw_rad: f64) -> Observation {
        Observation {
            active: true,
            yaw_rad,
            rays_m: rays.to_vec(),
            ..Observation::default()
        }
    }

    fn only_shield() -> SafetyFilter {
        SafetyFilter {
            corridor: None,
            shield: Some(shield()),
        }
    }

    fn close(a: Vector3<f64>, b: Vector3<f64>) {
        assert!((a - b).norm() < 1e-12, "{a:?} vs {b:?}");
    }

    #[test]
    fn nothing_in_range_passes_every_setpoint() {
        let f = only_shield();
        let v = Vector3::new(2.5, -1.0, 0.7);
        close(f.apply(&seeing([6.0; 4], 0.3), v), v);
    }

    #[test]
    fn the_speed_towards_a_hit_is_limited_to_gain_times_room_left() {
        // Yaw 45°: ray 2 looks at yaw + 45° = 90° (north). A hit at 2.8 m leaves
        // 2.8 − 0.3 − 0.5 = 2.0 m: north 3 m/s → 2 m/s, east and up untouched.
        let f = only_shield();
        let o = seeing([6.0, 6.0, 2.8, 6.0], std::f64::consts::FRAC_PI_4);
        close(
            f.apply(&o, Vector3::new(1.0, 3.0, 0.5)),
            Vector3::new(1.0, 2.0, 0.5),
        );
        // Flying away from it (south) is not limited.
        let v = Vector3::new(1.0, -3.0, 0.0);
        close(f.apply(&o, v), v);
        // Inside the margin (0.6 m: 0.2 m too close) any northward speed becomes 0.2 m/s
        // southward; the east component stays (sliding round).
        let o = seeing([6.0, 6.0, 0.6, 6.0], std::f64::consts::FRAC_PI_4);
        close(
            f.apply(&o, Vector3::new(1.5, 1.0, 0.0)),
            Vector3::new(1.5, -0.2, 0.0),
        );
    }

    #[test]
    fn a_diagonal_ray_limits_only_its_own_component() {
        // Yaw 0: ray 2 looks north-east, u = (1, 1)/√2. Hit at 1.8 m: room 1.0 m.
        // (2, 2) has 2√2 towards it → 1.0: v = (2, 2) − (2√2 − 1)·u.
        let f = only_shield();
        let r = std::f64::consts::FRAC_1_SQRT_2;
        let excess = 2.0 * 2f64.sqrt() - 1.0;
        close(
            f.apply(
                &seeing([6.0, 6.0, 1.8, 6.0], 0.0),
                Vector3::new(2.0, 2.0, 0.0),
            ),
            Vector3::new(2.0 - excess * r, 2.0 - excess * r, 0.0),
        );
    }

    #[test]
    fn shield_and_guard_hold_together() {
        // Axis east, half-width 8 m, guard margin 1 m; the drone 6.5 m left of the axis
        // (0.5 m of room: at most 0.5 m/s north), an obstacle north-east (ray 2 at
        // yaw 0) at 1.8 m (at most 1 m/s towards u = (1, 1)/√2). Setpoint (3, 3):
        // the result keeps both bounds.
        let f = SafetyFilter {
            corridor: Some(CorridorGuard {
                half_width_m: 8.0,
                half_height_m: 3.0,
                margin_m: 1.0,
                gain_per_s: 1.0,
            }),
            shield: Some(shield()),
        };
        let mut o = seeing([6.0, 6.0, 1.8, 6.0], 0.0);
        o.corridor_lateral_m = 6.5;
        o.corridor_axis_xy = [1.0, 0.0];
        let v = f.apply(&o, Vector3::new(3.0, 3.0, 0.0));
        let r = std::f64::consts::FRAC_1_SQRT_2;
        assert!(v.y <= 0.5 + 1e-12, "{v:?}");
        assert!((v.x + v.y) * r <= 1.0 + 0.05, "{v:?}");
        // The exact point of the alternating projections, by hand: pass 1 shield →
        // (3 − a, 3 − a) with a = (3√2 − 1)/√2 = 3 − r, i.e. (r, r); guard: y ≤ 0.5 →
        // (r, 0.5); pass 2: (r + 0.5)·r = 0.5 + 0.354 ≤ 1 holds, guard holds: fixed.
        close(v, Vector3::new(r, 0.5, 0.0));
    }

    #[test]
    fn the_closing_speed_on_a_neighbour_is_limited_to_gain_times_room_left() {
        use crate::obs::NeighbourObs;
        // We fly east at 1 m/s; a neighbour 3 m east flies west at 0.5 m/s: room
        // 3 − 1 − 0.5 = 1.5 m, so (v − v_j)·u ≤ 1.5 with v_j·u = −0.5: v·u ≤ 1.0.
        let mut o = seeing([6.0; 4], 0.0);
        o.velocity_enu = Vector3::new(1.0, 0.0, 0.0);
        o.neighbours.push(NeighbourObs {
            id: 7,
            rel_position_enu: Vector3::new(3.0, 0.0, 0.0),
            rel_velocity_enu: Vector3::new(-1.5, 0.0, 0.0),
            distance_m: 3.0,
        });
        let f = only_shield();
        close(
            f.apply(&o, Vector3::new(3.0, 1.0, 0.2)),
            Vector3::new(1.0, 1.0, 0.2),
        );
        // The same neighbour above us (3 m up): only the vertical part is bounded, and
        // a setpoint away from it passes.
        o.neighbours[0].rel_position_enu = Vector3::new(0.0, 0.0, 3.0);
        o.neighbours[0].rel_velocity_enu = Vector3::new(-1.0, 0.0, -0.5);
        close(
            f.apply(&o, Vector3::new(3.0, 0.0, 2.0)),
            Vector3::new(3.0, 0.0, 1.0),
        );
        let down = Vector3::new(0.0, 2.0, -1.0);
        close(f.apply(&o, down), down);
        // Without a neighbour margin the neighbour bounds nothing.
        let mut no = shield();
        no.neighbour_margin_m = None;
        let f = SafetyFilter {
            corridor: None,
            shield: Some(no),
        };
        let v = Vector3::new(3.0, 0.0, 2.0);
        close(f.apply(&o, v), v);
    }

    #[test]
    fn the_response_time_takes_the_distance_covered_while_braking_off_the_room() {
        use crate::obs::NeighbourObs;
        let mut sh = shield();
        sh.response_time_s = 0.5;
        let f = SafetyFilter {
            corridor: None,
            shield: Some(sh),
        };
        // Yaw 45°: ray 2 looks north; a hit at 2.8 m leaves 2.0 m. Flying north at
        // 1 m/s, τ 0.5 s: 0.5 m of it is spent braking, so 1.5 m/s allowed.
        let mut o = seeing([6.0, 6.0, 2.8, 6.0], std::f64::consts::FRAC_PI_4);
        o.velocity_enu = Vector3::new(0.0, 1.0, 0.0);
        close(
            f.apply(&o, Vector3::new(1.0, 3.0, 0.0)),
            Vector3::new(1.0, 1.5, 0.0),
        );
        // Flying away from it (south) spends nothing: 2.0 m/s, as with τ = 0.
        o.velocity_enu = Vector3::new(0.0, -1.0, 0.0);
        close(
            f.apply(&o, Vector3::new(1.0, 3.0, 0.0)),
            Vector3::new(1.0, 2.0, 0.0),
        );
        // A neighbour 3 m east flies west at 0.5 m/s while we fly east at 1 m/s:
        // closing at 1.5 m/s, room 3 − 1 − 0.5 − 0.5·1.5 = 0.75 m, so
        // (v − v_j)·u ≤ 0.75 with v_j·u = −0.5: v·u ≤ 0.25.
        let mut o = seeing([6.0; 4], 0.0);
        o.velocity_enu = Vector3::new(1.0, 0.0, 0.0);
        o.neighbours.push(NeighbourObs {
            id: 7,
            rel_position_enu: Vector3::new(3.0, 0.0, 0.0),
            rel_velocity_enu: Vector3::new(-1.5, 0.0, 0.0),
            distance_m: 3.0,
        });
        close(
            f.apply(&o, Vector3::new(3.0, 1.0, 0.0)),
            Vector3::new(0.25, 1.0, 0.0),
        );
    }

    /// A vehicle whose velocity follows the shielded setpoint as a first-order lag with
    /// time constant `lag_s` flies east at a wall (ray 2 looks east at yaw −45°), from
    /// `room0` metres of room at `v0`, commanded 3 m/s throughout. Returns the room
    /// (distance to the margin) every `dt` for `seconds` (explicit Euler).
    fn approach(response_time_s: f64, lag_s: f64, room0: f64, v0: f64) -> Vec<f64> {
        let mut sh = shield();
        sh.gain_per_s = 2.0;
        sh.response_time_s = response_time_s;
        let f = SafetyFilter {
            corridor: None,
            shield: Some(sh),
        };
        let (dt, margin) = (1e-4, 0.3 + 0.5);
        let (mut room, mut v) = (room0, v0);
        let mut o = seeing([6.0; 4], -std::f64::consts::FRAC_PI_4);
        let mut out = Vec::new();
        for _ in 0..40_000 {
            o.rays_m[2] = room + margin;
            o.velocity_enu = Vector3::new(v, 0.0, 0.0);
            let cmd = f.apply(&o, Vector3::new(3.0, 0.0, 0.0)).x;
            v += (cmd - v) * dt / lag_s;
            room -= v * dt;
            out.push(room);
        }
        out
    }

    #[test]
    fn with_the_lag_taken_off_a_lagging_vehicle_stops_at_the_margin_without_it_overshoots() {
        // γ 2/s, lag 0.5 s: γτ = 1 > 1/4. From 1 m of room at 1 m/s (the bound active
        // from the start: 2·(1 − 0.5·1) = 1 ≤ 3) the closed loop is linear.
        let dt = 1e-4;
        let t = |k: usize| (k + 1) as f64 * dt;
        // τ = 0: 0.5ẍ + ẋ + 2x = 0, x(0) = 1, ẋ(0) = −1: x = e^(−t)·cos(√3·t), which
        // crosses the margin at t = π/(2√3) = 0.907 s and dips to −0.19 m at t = 5π/(6√3).
        let plain = approach(0.0, 0.5, 1.0, 1.0);
        for (k, &x) in plain.iter().enumerate().step_by(1000) {
            let want = (-t(k)).exp() * (3f64.sqrt() * t(k)).cos();
            assert!((x - want).abs() < 2e-3, "t {}: {x} vs {want}", t(k));
        }
        let lowest = plain.iter().copied().fold(f64::MAX, f64::min);
        assert!(lowest < -0.1, "a lagging vehicle overshoots: {lowest}");
        // τ = lag: (0.5s + 1)(s + 2)·x = 0, a double pole at −2:
        // x = (1 + (2·1 − 1)·t)·e^(−2t) = (1 + t)·e^(−2t), never below the margin.
        let lagged = approach(0.5, 0.5, 1.0, 1.0);
        for (k, &x) in lagged.iter().enumerate().step_by(1000) {
            let want = (1.0 + t(k)) * (-2.0 * t(k)).exp();
            assert!((x - want).abs() < 2e-3, "t {}: {x} vs {want}", t(k));
        }
        assert!(lagged.iter().all(|&x| x > 0.0));
        // From full speed as the wall enters the scan (5 m of room, 3 m/s), the same.
        let lowest = |v: &[f64]| v.iter().copied().fold(f64::MAX, f64::min);
        assert!(lowest(&approach(0.0, 0.5, 5.0, 3.0)) < 0.0);
        assert!(lowest(&approach(0.5, 0.5, 5.0, 3.0)) > 0.0);
        // An over-estimated lag costs speed, not safety; an under-estimated one (half)
        // still keeps the vehicle out of the collision radius (0.5 m of margin).
        assert!(lowest(&approach(1.0, 0.5, 5.0, 3.0)) > 0.0);
        assert!(lowest(&approach(0.25, 0.5, 5.0, 3.0)) > -0.5);
    }

    #[test]
    fn non_finite_setpoints_are_left_to_the_environment() {
        let v = only_shield().apply(&seeing([1.0; 4], 0.0), Vector3::new(f64::NAN, 0.0, 0.0));
        assert!(v.x.is_nan());
    }
}
