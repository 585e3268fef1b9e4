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
//! **Memory** (`memory_s`). The scan covers the field of view only (270° by default):
//! an obstacle the drone turned away from is out of sight, and a drone that backs or
//! slides towards it while its nose swings (on a real autopilot the nose lags the
//! commanded direction) meets it unseen. With `memory_s` > 0 each drone keeps the hit
//! points of its scan that left the field of view, for that long, as offsets from
//! itself moved each tick by its own observed velocity × dt (dead reckoning over a
//! second or two), and bounds its setpoint against each of them like a ray hit:
//! direction u and range d from the offset. Points back between the outermost rays are
//! forgotten (the live scan covers them; the field of view's last half ray spacing on
//! each side is seen by no ray and counts as out of view), as are points beyond d_scan, and a hit within 0.25 m of a point
//! already kept adds nothing (a wall the scan swept is a point every 0.25 m or so); at
//! most [`MEMORY_POINTS`] are kept, the youngest. The memory
//! lives with the filter's user, one [`ShieldMemory`] per drone and episode
//! ([`SafetyFilter::apply_remembering`]).
//!
//! **Drift** (`drift_time_constant_s` = T). The lag above assumes the velocity settles
//! on the setpoint. A wind the velocity loop rejects only slowly (an integrator that
//! takes seconds to build up) leaves the vehicle moving at the setpoint plus a drift d:
//! `τv̇ = u − v + d` with u the setpoint it flies. A drone commanded away from an
//! obstacle at the bound still moves towards it. With T > 0 each drone estimates d from
//! what its own velocity v (observed) and the setpoint it was sent last tick do not
//! explain, d = τv̇ + v − u, low-passed over T without differentiating v (α = dt/T,
//! `v_lp += α(v − v_lp)`, `e_lp += α(v − u − e_lp)`, and since the low-passed v̇ is
//! (v − v_lp)/T, `d̂ = e_lp + (τ/T)(v − v_lp)`), and each obstacle's bound is tightened by
//! the drift towards it: `v·u_k ≤ γ·(room − τ·max(a, 0)) − max(d̂·u_k, 0)`. A drone is
//! then commanded away by as much as it is blown on; in still air d̂ stays near zero
//! and the bound is the one above. It only tightens (a drift away from a hit loosens
//! nothing), and the neighbours' bounds are untouched (a gust blows neighbours alike).
//! It cannot give a vehicle thrust it does not have: where the autopilot's tilt or
//! acceleration limit is reached, the drone drifts however hard it is commanded.
//!
//! # The corner detour (`[corridor] detour_speed_m_s`)
//! Where an obstacle stands in the band between the guard's bound and the wall, a drone
//! that comes along the bound meets a corner: the shield stops it in front of the
//! obstacle and the guard stops it going round on the outside, which is where a
//! controller that keeps clear of the obstacle steers (away from the obstacle's centre,
//! so outwards). No projection leaves that corner: every bound holds, and the drone waits
//! there until the episode times out. With a detour speed w, a drone starts a detour
//! when all of these hold:
//! - it is within [`DETOUR_BAND_M`] of the guard's lateral bound (|s| ≥ W − m − 0.3 m);
//! - its filtered setpoint along the corridor (the segment's direction a, the guard's l
//!   turned right) is below [`DETOUR_STOPPED_M_S`];
//! - the nearest hit of its scan in the forward half-plane (offset h, h·a > 0, within
//!   [`DETOUR_AHEAD_M`]) lies on the inner side of the drone: h·l has the opposite sign
//!   of s.
//!
//! While the detour lasts, the setpoint is w along `−σ·l·cos 30° − a·sin 30°` (σ the sign
//! of s when it started): away from the wall and a little back, filtered again by the
//! shield and the guard (so it slides along the obstacle and stops for neighbours). It
//! ends as soon as the nearest hit ahead no longer lies on the inner side (the drone has
//! come level with the obstacle's centre, or past it) or nothing is ahead within 3 m;
//! then the controller's own setpoint, filtered, flies again. The state is one sign per
//! drone in its [`ShieldMemory`], from what the drone observes, so the agents run it
//! exactly as the in-process environment does.
//!
//! # Combining the bounds
//! Every bound is a half-space and the guard's a box, all convex and all holding the
//! zero setpoint while the drone is outside every margin and its neighbours stand
//! still. [`SafetyFilter::apply`] projects onto them in turn (each violated half-space:
//! remove the excess along its direction; then the guard's clamp), [`PASSES`] times
//! over: alternating projections onto convex sets move towards their intersection. A
//! fixed number of passes keeps the result deterministic and the cost bounded
//! ((R + K) · [`PASSES`] dot products, twice).
//!
//! **When the bounds conflict** (their intersection is empty), the projection applied
//! last wins, so the order is a priority, most urgent last:
//! - **neighbours farthest first, the nearest last.** In a crowd a drone is pushed from
//!   several sides: a slower drone 0.6 m ahead asks it to back off while a faster one
//!   1.3 m behind asks it to speed up; the nearer one is the collision to avoid.
//! - **obstacles after neighbours.** A neighbour inside its margin pushes the drone
//!   away, possibly into an obstacle; the neighbour also brakes (each drone of a pair
//!   applies the bound), an obstacle does not. So, when the shield has both kinds of
//!   bound, [`PASSES`] more passes over the guard's and the obstacles' bounds alone
//!   follow, ending on the obstacles': within sight of an obstacle the drone never
//!   speeds towards it, whatever its neighbours do, and a drone pressed against the
//!   guard's bound by an obstacle may overstep that bound (it lies 1 m inside the wall
//!   in the corridor-true files) rather than hit the obstacle.
//!
//! Before this order (the neighbours' bounds last, nearest first), a drone pressed by
//! its neighbours in the 200-drone case of `configs/suites/ood` was pushed into an
//! obstacle at about 0.7 m/s with its filtered setpoint 1 m/s over the obstacle's bound
//! (README, "The shield's priorities").

use nalgebra::Vector3;

use super::{Action, Controller, CorridorGuard};
use crate::env::{Env, Status};
use crate::obs::{ray_angle, Observation};
use crate::reward::intervention_penalty;
use crate::scenario::Scenario;

/// Projection passes over the bounds (see the module docs).
pub const PASSES: usize = 3;

/// The most points a [`ShieldMemory`] keeps.
pub const MEMORY_POINTS: usize = 64;

/// Remembered points closer than this (m) to a kept one merge with it.
const MEMORY_MERGE_M: f64 = 0.25;

/// The corner detour starts within this distance (m) of the guard's bound ...
const DETOUR_BAND_M: f64 = 0.3;
/// ... when the filtered speed along the corridor is below this (m/s) ...
const DETOUR_STOPPED_M_S: f64 = 0.3;
/// ... and the nearest hit ahead (in the forward half-plane, within this range, m) is on
/// the inner side of the drone.
const DETOUR_AHEAD_M: f64 = 3.0;
/// The detour's direction leans back from the inward normal by this angle (rad): 30°.
const DETOUR_BACK_RAD: f64 = std::f64::consts::FRAC_PI_6;

/// One drone's memory of obstacle hits that left its field of view (see the module
/// docs). Start each episode with an empty one.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ShieldMemory {
    /// The last tick's hits, as horizontal offsets from the drone (m, ENU).
    last: Vec<[f64; 2]>,
    /// Remembered points out of view: offset from the drone (m, ENU) and age (ticks).
    points: Vec<([f64; 2], u32)>,
    /// The corner detour under way: the side of its wall (+1: the left of the
    /// corridor's axis, −1: its right).
    detour: Option<f64>,
    /// The drift estimate (module docs); `None` before the first tick.
    drift: Option<DriftState>,
}

/// The drift estimate's state (see [`ShieldMemory`]), m/s, ENU.
#[derive(Debug, Clone, Copy, PartialEq)]
struct DriftState {
    /// The filtered setpoint sent last tick (`None`: none, or not a finite one).
    sent: Option<Vector3<f64>>,
    /// The observed velocity, low-passed.
    velocity_lp: Vector3<f64>,
    /// The observed velocity minus the setpoint sent the tick before, low-passed.
    error_lp: Vector3<f64>,
    /// This tick's estimate.
    estimate: Vector3<f64>,
}

impl ShieldMemory {
    /// The remembered points (offsets from the drone, m, ENU).
    pub fn points(&self) -> impl Iterator<Item = [f64; 2]> + '_ {
        self.points.iter().map(|(p, _)| *p)
    }

    /// The drift estimate (m/s, ENU; zero without one, see the module docs).
    pub fn drift(&self) -> Vector3<f64> {
        self.drift.map_or_else(Vector3::zeros, |d| d.estimate)
    }
}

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
    /// How long hits that left the field of view are remembered (ticks; 0: no memory).
    pub memory_ticks: u32,
    /// The control step (s), to move remembered points by the drone's velocity.
    pub dt_s: f64,
    /// The drift estimate's time constant T (s; 0: no estimate).
    pub drift_time_constant_s: f64,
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
            memory_ticks: (sh.memory_s / s.control_dt_s()).round() as u32,
            dt_s: s.control_dt_s(),
            drift_time_constant_s: sh.drift_time_constant_s,
        })
    }

    /// Whether the horizontal direction `bearing` (rad, ENU) is covered by the scan of
    /// a drone with yaw `yaw` and `rays` rays: between its outermost rays (which look
    /// half a ray spacing inside the field of view's edges; beyond them no ray sees).
    fn in_view(&self, yaw: f64, bearing: f64, rays: usize) -> bool {
        let off = (bearing - yaw + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        let half_spacing = self.fov_rad / (2.0 * rays.max(1) as f64);
        off.abs() <= self.fov_rad / 2.0 - half_spacing
    }

    /// Updates `mem`'s drift estimate for a drone that observes `o` this tick (module
    /// docs): with α = dt/T, the observed velocity v low-passed, v_lp += α(v − v_lp), the
    /// error against last tick's setpoint u low-passed, e_lp += α(v − u − e_lp), and the
    /// estimate e_lp + (τ/T)(v − v_lp).
    fn estimate_drift(&self, o: &Observation, mem: &mut ShieldMemory) {
        let t = self.drift_time_constant_s;
        let v = o.velocity_enu;
        if t <= 0.0 || self.obstacle_margin_m.is_none() {
            return;
        }
        if !v.iter().all(|x| x.is_finite()) {
            mem.drift = None;
            return;
        }
        let a = (self.dt_s / t).min(1.0);
        let d = mem.drift.get_or_insert(DriftState {
            sent: None,
            velocity_lp: v,
            error_lp: Vector3::zeros(),
            estimate: Vector3::zeros(),
        });
        d.velocity_lp += (v - d.velocity_lp) * a;
        if let Some(u) = d.sent {
            d.error_lp += (v - u - d.error_lp) * a;
        }
        d.estimate = d.error_lp + (v - d.velocity_lp) * (self.response_time_s / t);
    }

    /// Records the setpoint sent this tick for the drift estimate (`None`: not finite).
    fn sent(&self, mem: &mut ShieldMemory, v: &Vector3<f64>) {
        if let Some(d) = &mut mem.drift {
            d.sent = v.iter().all(|x| x.is_finite()).then_some(*v);
        }
    }

    /// The scan's hits of a drone that observes `o`: each ray that hits within d_scan
    /// (not a NaN from a broken sensor), in ray order, as its distance and its
    /// horizontal unit direction (ENU). Computed once per tick; the memory, the obstacle
    /// bounds and the corner detour all read it.
    fn hits(&self, o: &Observation) -> Vec<(f64, Vector3<f64>)> {
        let rays = o.rays_m.len();
        o.rays_m
            .iter()
            .enumerate()
            .filter(|(_, &d)| d < self.d_scan_m)
            .map(|(k, &d)| {
                let (s, c) = ray_angle(o.yaw_rad, self.fov_rad, rays, k).sin_cos();
                (d, Vector3::new(c, s, 0.0))
            })
            .collect()
    }

    /// Updates `mem` for a drone that observes `o` this tick, with its `hits` (once per
    /// tick).
    fn remember(&self, o: &Observation, hits: &[(f64, Vector3<f64>)], mem: &mut ShieldMemory) {
        self.estimate_drift(o, mem);
        if self.memory_ticks == 0 || self.obstacle_margin_m.is_none() {
            return;
        }
        let (sx, sy) = (o.velocity_enu.x * self.dt_s, o.velocity_enu.y * self.dt_s);
        if !(sx.is_finite() && sy.is_finite()) {
            mem.points.clear();
            mem.last.clear();
            return;
        }
        let old = std::mem::take(&mut mem.points);
        let fresh = mem.last.drain(..).map(|p| (p, 0u32));
        let mut kept: Vec<([f64; 2], u32)> = Vec::with_capacity(MEMORY_POINTS);
        // The points already kept first, then last tick's hits that left the view,
        // each unless it falls within MEMORY_MERGE_M of one kept (so a wall swept by
        // the scan is a point every MEMORY_MERGE_M or so).
        for (p, age) in old.into_iter().chain(fresh) {
            let (p, age) = ([p[0] - sx, p[1] - sy], age + 1);
            let d = p[0].hypot(p[1]);
            if age > self.memory_ticks
                || d >= self.d_scan_m
                || self.in_view(o.yaw_rad, p[1].atan2(p[0]), o.rays_m.len())
                || kept
                    .iter()
                    .any(|(q, _)| (q[0] - p[0]).hypot(q[1] - p[1]) < MEMORY_MERGE_M)
            {
                continue;
            }
            kept.push((p, age));
        }
        if kept.len() > MEMORY_POINTS {
            // The youngest (the sort is stable: ties keep their order).
            kept.sort_by_key(|(_, age)| *age);
            kept.truncate(MEMORY_POINTS);
        }
        mem.points = kept;
        let finite = hits.iter().filter(|(d, _)| d.is_finite());
        mem.last.extend(finite.map(|(d, u)| [d * u.x, d * u.y]));
    }

    /// The distance still covered at approach speed `a` while the velocity follows.
    #[inline]
    fn lead(&self, a: f64) -> f64 {
        if a > 0.0 {
            self.response_time_s * a
        } else {
            0.0
        }
    }

    /// One pass over the bounds of a drone that observes `o`: the obstacles' (`bounds`,
    /// from [`Shield::obstacle_bounds`]), then the neighbours'.
    fn project(&self, o: &Observation, bounds: &[ObstacleBound], v: &mut Vector3<f64>) {
        project_obstacles(bounds, v);
        self.project_neighbours(o, v);
    }

    /// The obstacle bounds (the scan's `hits`, then the remembered points) of a drone
    /// that observes `o` and remembers `mem`, updated for this tick. They do not depend on
    /// the setpoint, so they are computed once per tick and every projection pass
    /// reuses them (the hits' directions come from [`Shield::hits`], a remembered
    /// point's is a `hypot`).
    fn obstacle_bounds(
        &self,
        o: &Observation,
        hits: &[(f64, Vector3<f64>)],
        mem: &ShieldMemory,
    ) -> Vec<ObstacleBound> {
        let Some(m) = self.obstacle_margin_m else {
            return Vec::new();
        };
        let g = self.gain_per_s;
        let remembered = mem.points.iter().filter_map(|(p, _)| {
            let d = p[0].hypot(p[1]);
            (d > 1e-6).then(|| (d, Vector3::new(p[0] / d, p[1] / d, 0.0)))
        });
        let drift = mem.drift();
        hits.iter()
            .copied()
            .chain(remembered)
            .map(|(d, u)| {
                let room = d - self.radius_m - m - self.lead(o.velocity_enu.dot(&u));
                // Commanded away by as much as the drone drifts towards the hit.
                ObstacleBound {
                    u,
                    max: g * room - drift.dot(&u).max(0.0),
                }
            })
            .collect()
    }

    /// One pass over the neighbour bounds.
    fn project_neighbours(&self, o: &Observation, v: &mut Vector3<f64>) {
        let g = self.gain_per_s;
        if let Some(m) = self.neighbour_margin_m {
            // Farthest first: where the bounds conflict the nearest wins (module docs).
            for n in o.neighbours.iter().rev() {
                if n.distance_m.is_nan() || n.distance_m <= 1e-6 {
                    continue; // no direction to brake along
                }
                let u = n.rel_position_enu / n.distance_m;
                let theirs = (o.velocity_enu + n.rel_velocity_enu).dot(&u);
                // Closing speed now: ours towards them minus theirs.
                let closing = o.velocity_enu.dot(&u) - theirs;
                let room = n.distance_m - self.separation_m - m - self.lead(closing);
                bound_along(v, &u, theirs + g * room);
            }
        }
    }
}

/// One obstacle's bound on the setpoint: at most `max` along the unit direction `u`
/// towards it.
#[derive(Debug, Clone, Copy)]
struct ObstacleBound {
    u: Vector3<f64>,
    max: f64,
}

/// One pass over the obstacle bounds, in their order.
fn project_obstacles(bounds: &[ObstacleBound], v: &mut Vector3<f64>) {
    for b in bounds {
        bound_along(v, &b.u, b.max);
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

    /// The filtered velocity setpoint of a drone that observes `o` and is commanded `v`,
    /// without memory (a single tick's view).
    pub fn apply(&self, o: &Observation, v: Vector3<f64>) -> Vector3<f64> {
        self.apply_remembering(o, &mut ShieldMemory::default(), v)
    }

    /// [`SafetyFilter::apply`] for a drone that remembers `mem`, updated first with this
    /// tick's observation (call once per tick, in order).
    pub fn apply_remembering(
        &self,
        o: &Observation,
        mem: &mut ShieldMemory,
        v: Vector3<f64>,
    ) -> Vector3<f64> {
        // A non-finite setpoint passes as is: the environment turns it into a hover.
        let finite = v.iter().all(|x| x.is_finite());
        let Some(shield) = &self.shield else {
            return match &self.corridor {
                Some(g) if finite => g.apply(o, v),
                _ => v,
            };
        };
        let hits = shield.hits(o);
        shield.remember(o, &hits, mem);
        let mut v = v;
        if finite {
            let bounds = shield.obstacle_bounds(o, &hits, mem);
            self.project(shield, o, &bounds, &mut v);
            if let Some(g) = &self.corridor {
                if let Some(speed) = g.detour_speed_m_s {
                    if let Some(d) = self.detour(g, o, &hits, mem, &v) {
                        v = d * speed;
                        self.project(shield, o, &bounds, &mut v);
                    }
                }
            }
        }
        shield.sent(mem, &v);
        v
    }

    /// [`PASSES`] alternating projections onto the shield's bounds and the guard's,
    /// then, when the shield has both kinds of bound, [`PASSES`] onto the guard's and
    /// the obstacles' only, ending on the obstacles' (see the module docs: where a
    /// neighbour's push conflicts with an obstacle, the obstacle wins).
    fn project(
        &self,
        shield: &Shield,
        o: &Observation,
        bounds: &[ObstacleBound],
        v: &mut Vector3<f64>,
    ) {
        for _ in 0..PASSES {
            shield.project(o, bounds, v);
            if let Some(g) = &self.corridor {
                *v = g.apply(o, *v);
            }
        }
        if shield.obstacle_margin_m.is_some() && shield.neighbour_margin_m.is_some() {
            for _ in 0..PASSES {
                if let Some(g) = &self.corridor {
                    *v = g.apply(o, *v);
                }
                project_obstacles(bounds, v);
            }
        }
    }

    /// The corner detour (see the module docs): updates `mem`'s detour state for a drone
    /// that observes `o`, with the scan's `hits` ([`Shield::hits`]), and would fly `v`
    /// (filtered), and gives the unit direction to fly instead while a detour is under
    /// way.
    fn detour(
        &self,
        g: &CorridorGuard,
        o: &Observation,
        hits: &[(f64, Vector3<f64>)],
        mem: &mut ShieldMemory,
        v: &Vector3<f64>,
    ) -> Option<Vector3<f64>> {
        let l = super::guard::lateral_gradient(o)?;
        // Along the corridor (l is its left).
        let a = Vector3::new(l.y, -l.x, 0.0);
        // The nearest hit ahead: its offset from the drone.
        let mut nearest: Option<(f64, Vector3<f64>)> = None;
        for &(d, u) in hits {
            if d >= DETOUR_AHEAD_M || nearest.is_some_and(|(n, _)| n <= d) {
                continue;
            }
            let h = u * d;
            if h.dot(&a) > 0.0 {
                nearest = Some((d, h));
            }
        }
        let s = o.corridor_lateral_m;
        // Whether the nearest hit ahead stands on the inner side of a drone whose wall is
        // on `side`: the way round it on the outside is the wall's.
        let inside = |side: f64| nearest.is_some_and(|(_, h)| h.dot(&l) * side < 0.0);
        mem.detour = match mem.detour {
            Some(side) => inside(side).then_some(side),
            None => (s.abs() >= g.half_width_m - g.margin_m - DETOUR_BAND_M
                && v.dot(&a) < DETOUR_STOPPED_M_S
                && inside(s.signum()))
            .then_some(s.signum()),
        };
        let side = mem.detour?;
        let (sb, cb) = DETOUR_BACK_RAD.sin_cos();
        Some(-l * (side * cb) - a * sb)
    }

    /// Filters every active drone's action in place, drone i remembering `mems[i]`
    /// (grown to the number of drones on first use).
    pub fn apply_all(
        &self,
        obs: &[Observation],
        mems: &mut Vec<ShieldMemory>,
        actions: &mut [Action],
    ) {
        if mems.len() < obs.len() {
            mems.resize(obs.len(), ShieldMemory::default());
        }
        for ((o, a), mem) in obs.iter().zip(actions.iter_mut()).zip(mems.iter_mut()) {
            if o.active {
                a.velocity_enu = self.apply_remembering(o, mem, a.velocity_enu);
            }
        }
    }
}

/// A controller whose actions pass through a [`SafetyFilter`] (one per episode: it
/// holds each drone's [`ShieldMemory`]).
pub struct Guarded {
    inner: Box<dyn Controller>,
    filter: SafetyFilter,
    memory: Vec<ShieldMemory>,
}

impl Guarded {
    /// `inner` filtered by `filter`.
    pub fn new(inner: Box<dyn Controller>, filter: SafetyFilter) -> Self {
        Self {
            inner,
            filter,
            memory: Vec::new(),
        }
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
        self.filter.apply_all(obs, &mut self.memory, actions);
    }
}

/// A scenario's safety filter with its state through an episode, for a loop that
/// filters every action before the model flies it (training rollouts, the Python
/// environment): the drones' memory, the setpoints flown at the last tick, and what
/// each drone's intervention costs in training ([`crate::reward::intervention_penalty`]).
#[derive(Debug, Clone)]
pub struct FilterState {
    filter: SafetyFilter,
    memory: Vec<ShieldMemory>,
    flown: Vec<Action>,
    price: Vec<f64>,
}

impl FilterState {
    /// The scenario's filter, fresh; None when it has none.
    pub fn of(scenario: &Scenario) -> Option<Self> {
        let n = scenario.config.agents;
        SafetyFilter::of(scenario).map(|filter| Self {
            filter,
            memory: Vec::new(),
            flown: vec![Action::default(); n],
            price: vec![0.0; n],
        })
    }

    /// Forgets the episode (a new one starts).
    pub fn reset(&mut self) {
        self.memory.clear();
        self.price.fill(0.0);
    }

    /// Filters `asked` (one setpoint per drone) for `env`'s current tick and prices
    /// each flying drone's change; returns the setpoints to fly.
    pub fn apply(&mut self, env: &Env, asked: &[Action]) -> &[Action] {
        self.flown.copy_from_slice(asked);
        self.filter
            .apply_all(env.observations(), &mut self.memory, &mut self.flown);
        let c = &env.scenario().config;
        for (i, p) in self.price.iter_mut().enumerate() {
            *p = if env.status()[i] == Status::Flying {
                intervention_penalty(
                    &c.reward,
                    &asked[i].velocity_enu,
                    &self.flown[i].velocity_enu,
                    c.v_max_m_s,
                )
            } else {
                0.0
            };
        }
        &self.flown
    }

    /// The setpoints flown at the last [`FilterState::apply`].
    pub fn flown(&self) -> &[Action] {
        &self.flown
    }

    /// Each drone's intervention price at the last [`FilterState::apply`] (0 unless
    /// `reward.shield_intervention_penalty` is set).
    pub fn price(&self) -> &[f64] {
        &self.price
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
            memory_ticks: 0,
            dt_s: 0.02,
            drift_time_constant_s: 0.0,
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

    /// We fly east at 1 m/s; a neighbour (id 7) 3 m east flies west at 0.5 m/s.
    fn closing_neighbour() -> Observation {
        let mut o = seeing([6.0; 4], 0.0);
        o.velocity_enu = Vector3::new(1.0, 0.0, 0.0);
        o.neighbours.push(crate::obs::NeighbourObs {
            id: 7,
            rel_position_enu: Vector3::new(3.0, 0.0, 0.0),
            rel_velocity_enu: Vector3::new(-1.5, 0.0, 0.0),
            distance_m: 3.0,
        });
        o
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

    /// A neighbour `d` m from us along `dir` (unit, horizontal) with relative velocity
    /// `vel` (m/s, ENU; we are at rest, so it is the neighbour's own).
    fn neighbour_at(
        id: usize,
        d: f64,
        dir: Vector3<f64>,
        vel: Vector3<f64>,
    ) -> crate::obs::NeighbourObs {
        crate::obs::NeighbourObs {
            id,
            rel_position_enu: dir * d,
            rel_velocity_enu: vel,
            distance_m: d,
        }
    }

    /// A drone at rest 3 m west of a wall (ray 1 looks east at yaw 45°) on a vehicle
    /// `τv̇ = u − v + d` (τ = 0.3 s, Euler at 0.02 s) with a drift d of 0.6 m/s east that
    /// its velocity loop never rejects, commanded to hover (0) through the shield with
    /// lag τ and drift time constant `t` (0: no estimate), for 30 s: the final distance
    /// to the wall and the final estimate (east).
    fn blown_at_a_wall(t: f64) -> (f64, f64) {
        let (tau, dt, d) = (0.3, 0.02, 0.6);
        let f = SafetyFilter {
            corridor: None,
            shield: Some(Shield {
                response_time_s: tau,
                drift_time_constant_s: t,
                ..shield()
            }),
        };
        let mut mem = ShieldMemory::default();
        let (mut x, mut v) = (0.0, 0.0);
        for _ in 0..1500 {
            let mut o = seeing([6.0, 3.0 - x, 6.0, 6.0], std::f64::consts::FRAC_PI_4);
            o.velocity_enu = Vector3::new(v, 0.0, 0.0);
            let u = f.apply_remembering(&o, &mut mem, Vector3::zeros());
            v += (u.x + d - v) * dt / tau;
            x += v * dt;
        }
        (3.0 - x, mem.drift().x)
    }

    #[test]
    fn a_drift_the_vehicle_does_not_reject_is_estimated_and_the_margin_holds_against_it() {
        // Without the estimate the drone settles where the bound's push back, γ·room,
        // equals the drift: room = −0.6 m, so 0.8 − 0.6 = 0.2 m from the wall, inside
        // its 0.3 m radius (a collision). With it, the bound is γ·room − d̂ and d̂ → d:
        // the push back is γ·room − 0.6 = −0.6 at rest, so room → 0, at the margin, 0.8 m.
        let (gap, est) = blown_at_a_wall(0.0);
        assert!(
            (gap - 0.2).abs() < 1e-6,
            "no estimate: {gap} m from the wall"
        );
        assert_eq!(est, 0.0);
        let (gap, est) = blown_at_a_wall(0.5);
        assert!((gap - 0.8).abs() < 1e-6, "estimate: {gap} m from the wall");
        assert!((est - 0.6).abs() < 1e-6, "estimate {est}");
    }

    #[test]
    fn the_lag_alone_is_no_drift() {
        // A setpoint step to 2 m/s east on a vehicle that follows it with lag τ = 0.3 s
        // and nothing else: the velocity error v − u starts at −2 m/s and low-passed over
        // T = 0.5 s it reaches −0.53 m/s, but the estimate, which takes τv̇ off it, stays
        // within 0.016 m/s of zero (the Euler step's residue).
        let (tau, dt) = (0.3, 0.02);
        let sh = Shield {
            response_time_s: tau,
            drift_time_constant_s: 0.5,
            ..shield()
        };
        let f = SafetyFilter {
            corridor: None,
            shield: Some(sh),
        };
        let mut mem = ShieldMemory::default();
        let (mut v, mut worst, mut naive, mut naive_worst) = (0.0, 0.0f64, 0.0, 0.0f64);
        for k in 0..250 {
            let mut o = seeing([6.0; 4], 0.0);
            o.velocity_enu = Vector3::new(v, 0.0, 0.0);
            let u = f.apply_remembering(&o, &mut mem, Vector3::new(2.0, 0.0, 0.0));
            assert_eq!(u, Vector3::new(2.0, 0.0, 0.0), "nothing in range");
            worst = worst.max(mem.drift().norm());
            if k > 0 {
                naive += (v - 2.0 - naive) * dt / 0.5;
                naive_worst = naive_worst.max(naive.abs());
            }
            v += (u.x - v) * dt / tau;
        }
        assert!(worst < 0.016, "estimate up to {worst} m/s");
        assert!(
            naive_worst > 0.5,
            "the naive error low-passed: {naive_worst}"
        );
    }

    #[test]
    fn only_a_drift_towards_a_hit_tightens_its_bound() {
        // Ray 1 (east) hits at 2.8 m: room 2.0 m, γ = 1/s, so east at most 2 m/s; with a
        // drift of 0.5 m/s east at most 1.5 m/s. A drift west loosens nothing.
        let sh = Shield {
            drift_time_constant_s: 0.5,
            ..shield()
        };
        let f = SafetyFilter {
            corridor: None,
            shield: Some(sh),
        };
        let o = seeing([6.0, 2.8, 6.0, 6.0], std::f64::consts::FRAC_PI_4);
        for (drift, east) in [(0.5, 1.5), (-0.5, 2.0), (0.0, 2.0)] {
            let mut mem = ShieldMemory {
                drift: Some(DriftState {
                    sent: None,
                    velocity_lp: Vector3::zeros(),
                    error_lp: Vector3::new(drift, 0.0, 0.0),
                    estimate: Vector3::zeros(),
                }),
                ..ShieldMemory::default()
            };
            // The estimate this tick: e_lp (no new error: nothing was sent), v = v_lp = 0.
            let v = f.apply_remembering(&o, &mut mem, Vector3::new(3.0, 0.0, 0.0));
            close(v, Vector3::new(east, 0.0, 0.0));
            close(mem.drift(), Vector3::new(drift, 0.0, 0.0));
        }
    }

    #[test]
    fn an_obstacle_bound_wins_over_a_neighbour_pushing_towards_it() {
        // Yaw 45°: ray 1 looks east. A hit 1.0 m east leaves 1.0 − 0.3 − 0.5 = 0.2 m:
        // east at most 0.2 m/s. A neighbour 1.2 m west, at rest, is 0.3 m inside its
        // margin (1.0 + 0.5): it asks for 0.3 m/s east, which the obstacle refuses. The
        // obstacle's bound holds exactly; the neighbour brakes from its side.
        let f = only_shield();
        let mut o = seeing([6.0, 1.0, 6.0, 6.0], std::f64::consts::FRAC_PI_4);
        let west = Vector3::new(-1.0, 0.0, 0.0);
        o.neighbours
            .push(neighbour_at(3, 1.2, west, Vector3::zeros()));
        close(f.apply(&o, Vector3::zeros()), Vector3::new(0.2, 0.0, 0.0));
        // Without the obstacle the neighbour's push stands.
        o.rays_m[1] = 6.0;
        close(f.apply(&o, Vector3::zeros()), Vector3::new(0.3, 0.0, 0.0));
    }

    #[test]
    fn between_two_neighbours_the_nearer_ones_bound_wins() {
        // Ahead (east) 0.9 m, at rest: 0.6 m inside the margin, back off at 0.6 m/s.
        // Behind (west) 1.6 m, closing at 1 m/s: room 0.1 m, so keep ahead of it at
        // 1 − 0.1 = 0.9 m/s east. Both cannot hold; the nearer one (listed first, as
        // observations list them) is the collision to avoid.
        let f = only_shield();
        let mut o = seeing([6.0; 4], 0.0);
        o.neighbours.push(neighbour_at(
            1,
            0.9,
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::zeros(),
        ));
        o.neighbours.push(neighbour_at(
            2,
            1.6,
            Vector3::new(-1.0, 0.0, 0.0),
            Vector3::new(1.0, 0.0, 0.0),
        ));
        close(
            f.apply(&o, Vector3::new(1.0, 0.5, 0.0)),
            Vector3::new(-0.6, 0.5, 0.0),
        );
        // Alone, the one behind pushes us ahead at 0.9 m/s.
        o.neighbours.remove(0);
        close(f.apply(&o, Vector3::zeros()), Vector3::new(0.9, 0.0, 0.0));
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
                detour_speed_m_s: None,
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
        // We fly east at 1 m/s; a neighbour 3 m east flies west at 0.5 m/s: room
        // 3 − 1 − 0.5 = 1.5 m, so (v − v_j)·u ≤ 1.5 with v_j·u = −0.5: v·u ≤ 1.0.
        let mut o = closing_neighbour();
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
        let o = closing_neighbour();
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

    /// Three rays over 270° (yaw − 90°, yaw, yaw + 90°), memory of 3 ticks of 0.02 s.
    fn remembering() -> SafetyFilter {
        SafetyFilter {
            corridor: None,
            shield: Some(Shield {
                fov_rad: 1.5 * std::f64::consts::PI,
                memory_ticks: 3,
                ..shield()
            }),
        }
    }

    fn seeing3(ahead: f64, yaw_rad: f64, v: Vector3<f64>) -> Observation {
        Observation {
            active: true,
            yaw_rad,
            velocity_enu: v,
            rays_m: vec![6.0, ahead, 6.0],
            ..Observation::default()
        }
    }

    #[test]
    fn an_obstacle_that_left_the_view_still_bounds_the_setpoint_for_the_memory_s_time() {
        use std::f64::consts::PI;
        let f = remembering();
        let mut mem = ShieldMemory::default();
        let east = Vector3::new(3.0, 0.0, 0.0);
        // Tick 1: nose east, a hit 1.6 m ahead: 1.6 − 0.3 − 0.5 = 0.8 m of room.
        close(
            f.apply_remembering(&seeing3(1.6, 0.0, Vector3::zeros()), &mut mem, east),
            Vector3::new(0.8, 0.0, 0.0),
        );
        assert_eq!(mem.points().count(), 0, "in view: nothing to remember yet");
        // Tick 2: turned round (nose west), nothing in view; backing east at 1 m/s for
        // one tick moved the hit to 1.58 m: still 0.78 m/s allowed towards it. Without
        // memory the setpoint would pass.
        let back = seeing3(6.0, PI, Vector3::new(1.0, 0.0, 0.0));
        close(f.apply(&back, east), east);
        close(
            f.apply_remembering(&back, &mut mem, east),
            Vector3::new(0.78, 0.0, 0.0),
        );
        points_are(&mem, &[[1.58, 0.0]]);
        // Moving away from it, sideways, up: untouched.
        let north = Vector3::new(0.0, 2.0, 1.0);
        close(
            f.apply_remembering(&seeing3(6.0, PI, Vector3::zeros()), &mut mem, north),
            north,
        );
        // Tick 4: the third tick out of view, still remembered; tick 5: forgotten.
        let still = seeing3(6.0, PI, Vector3::zeros());
        close(
            f.apply_remembering(&still, &mut mem, east),
            Vector3::new(0.78, 0.0, 0.0),
        );
        close(f.apply_remembering(&still, &mut mem, east), east);
        assert_eq!(mem.points().count(), 0);
    }

    #[test]
    fn points_back_in_view_are_forgotten_out_of_view_kept() {
        use std::f64::consts::PI;
        let f = remembering();
        let mut mem = ShieldMemory::default();
        let v = Vector3::new(3.0, 0.0, 0.0);
        f.apply_remembering(&seeing3(1.6, 0.0, Vector3::zeros()), &mut mem, v);
        // Turned round: remembered.
        f.apply_remembering(&seeing3(6.0, PI, Vector3::zeros()), &mut mem, v);
        assert_eq!(mem.points().count(), 1);
        // Nose east again with nothing seen there (the obstacle is gone): forgotten,
        // the setpoint passes.
        close(
            f.apply_remembering(&seeing3(6.0, 0.0, Vector3::zeros()), &mut mem, v),
            v,
        );
        assert_eq!(mem.points().count(), 0);
        // Of two hits, the one that left the view is kept, the one still in view is not.
        // Nose north: rays look east, north, west; hits 1.0 m east and 1.0 m north; then
        // nose −60°: east is 60° off (between the outermost rays, ±90°: in view), north
        // 150° off (out).
        let mut o = seeing3(1.0, PI / 2.0, Vector3::zeros());
        o.rays_m[0] = 1.0;
        f.apply_remembering(&o, &mut mem, v);
        let turned = seeing3(6.0, -PI / 3.0, Vector3::zeros());
        f.apply_remembering(&turned, &mut mem, v);
        points_are(&mem, &[[0.0, 1.0]]);
        // Nose south (−90°): east is 90° off, on the outermost ray, which sees nothing
        // there: north stays remembered and is the only point.
        f.apply_remembering(&seeing3(6.0, -PI / 2.0, Vector3::zeros()), &mut mem, v);
        points_are(&mem, &[[0.0, 1.0]]);
    }

    #[test]
    fn beyond_the_outermost_ray_counts_as_out_of_view() {
        // Three rays over 270°: the outermost look ±90° off the nose, the field of view
        // reaches ±135°. A hit that turns to 110° off the nose is inside the field of
        // view but no ray sees it: it is remembered and still bounds the setpoint.
        let f = remembering();
        let mut mem = ShieldMemory::default();
        let east = Vector3::new(3.0, 0.0, 0.0);
        f.apply_remembering(&seeing3(1.6, 0.0, Vector3::zeros()), &mut mem, east);
        let turned = seeing3(6.0, -110f64.to_radians(), Vector3::zeros());
        close(
            f.apply_remembering(&turned, &mut mem, east),
            Vector3::new(0.8, 0.0, 0.0),
        );
        points_are(&mem, &[[1.6, 0.0]]);
    }

    #[test]
    fn the_same_spot_seen_on_successive_ticks_is_one_point() {
        // 54 rays over 270° (5° apart; the last looks 132.5° left of the nose). The nose
        // turns right 5° a tick while the last ray keeps hitting a wall 1 m away: each
        // hit leaves the view a tick later, 0.09 m from the one before, and merges.
        let f = SafetyFilter {
            corridor: None,
            shield: Some(Shield {
                fov_rad: 1.5 * std::f64::consts::PI,
                memory_ticks: 50,
                ..shield()
            }),
        };
        let mut mem = ShieldMemory::default();
        for tick in 0..6 {
            let mut rays = vec![6.0; 54];
            rays[53] = 1.0;
            let o = Observation {
                active: true,
                yaw_rad: -(5.0 * tick as f64).to_radians(),
                rays_m: rays,
                ..Observation::default()
            };
            f.apply_remembering(&o, &mut mem, Vector3::zeros());
        }
        let pts: Vec<[f64; 2]> = mem.points().collect();
        assert_eq!(pts.len(), 2, "25° of hits 0.09 m apart: {pts:?}");
    }

    fn points_are(mem: &ShieldMemory, want: &[[f64; 2]]) {
        let got: Vec<[f64; 2]> = mem.points().collect();
        assert_eq!(got.len(), want.len(), "{got:?}");
        for (g, w) in got.iter().zip(want) {
            assert!(
                (g[0] - w[0]).abs() < 1e-9 && (g[1] - w[1]).abs() < 1e-9,
                "{got:?}"
            );
        }
    }

    #[test]
    fn non_finite_setpoints_are_left_to_the_environment() {
        let v = only_shield().apply(&seeing([1.0; 4], 0.0), Vector3::new(f64::NAN, 0.0, 0.0));
        assert!(v.x.is_nan());
    }

    /// The guard of `shield_and_guard_hold_together` (axis east, half-width 8 m, margin
    /// 1 m, gain 1/s) with the shield of these tests, and a detour speed.
    fn cornered(detour: Option<f64>) -> SafetyFilter {
        SafetyFilter {
            corridor: Some(CorridorGuard {
                half_width_m: 8.0,
                half_height_m: 3.0,
                margin_m: 1.0,
                gain_per_s: 1.0,
                detour_speed_m_s: detour,
            }),
            shield: Some(shield()),
        }
    }

    /// A drone `lateral` m left of the axis (east), nose east, seeing `rays`.
    fn beside_the_wall(lateral: f64, rays: [f64; 4]) -> Observation {
        let mut o = seeing(rays, 0.0);
        o.corridor_lateral_m = lateral;
        o.corridor_axis_xy = [1.0, 0.0];
        o.corridor_left_xy = [0.0, 1.0];
        o
    }

    /// Ray 1 (−45°: ahead, on the inner side of a drone at the left wall) hits at 2 m.
    const AHEAD_INSIDE: [f64; 4] = [6.0, 2.0, 6.0, 6.0];
    /// Ray 2 (+45°: ahead, on the wall's side) hits at 2 m.
    const AHEAD_OUTSIDE: [f64; 4] = [6.0, 6.0, 2.0, 6.0];

    #[test]
    fn a_drone_pinned_at_the_bound_by_an_obstacle_ahead_inside_backs_away_from_the_wall() {
        // At the bound (lateral 7 m = 8 − 1), commanded 0.4 m/s outwards (round the
        // obstacle's outside): the guard allows 0 outwards, so the drone stands still.
        let want = Vector3::new(0.0, 0.4, 0.0);
        let pinned = beside_the_wall(7.0, AHEAD_INSIDE);
        close(cornered(None).apply(&pinned, want), Vector3::zeros());
        // With a detour at 1 m/s: w (−σ l cos 30° − a sin 30°) with σ = +1, l north,
        // a east: (−0.5, −0.866). The shield passes it: towards ray 1's hit,
        // u = (1, −1)/√2, it is (−0.5 + 0.866)/√2 = 0.259 m/s, under 1/s × (2 − 0.3 −
        // 0.5) = 1.2 m/s; the guard passes any inward speed.
        let f = cornered(Some(1.0));
        let mut mem = ShieldMemory::default();
        let back = Vector3::new(-0.5, -(3f64.sqrt()) / 2.0, 0.0);
        close(f.apply_remembering(&pinned, &mut mem, want), back);
        // 1 m further in, the obstacle still ahead on the inside: the detour goes on,
        // though the drone has left the bound's band.
        let inside = beside_the_wall(6.0, AHEAD_INSIDE);
        close(f.apply_remembering(&inside, &mut mem, want), back);
        // Level with the obstacle (its nearest point now on the wall's side), it ends:
        // the command passes (0.4 m/s outwards is under 1/s × (7 − 6) m; towards ray
        // 2's hit it is 0.283 m/s, under 1.2 m/s).
        let level = beside_the_wall(6.0, AHEAD_OUTSIDE);
        close(f.apply_remembering(&level, &mut mem, want), want);
        // And it does not start again there (not at the bound, the obstacle outside).
        close(f.apply_remembering(&level, &mut mem, want), want);
    }

    #[test]
    fn the_detour_ends_when_nothing_is_ahead() {
        let f = cornered(Some(1.0));
        let mut mem = ShieldMemory::default();
        let want = Vector3::new(0.0, 0.4, 0.0);
        let pinned = beside_the_wall(7.0, AHEAD_INSIDE);
        assert!(f.apply_remembering(&pinned, &mut mem, want).y < 0.0);
        // Nothing within 3 m ahead (ray 1 now at 3.5 m): the command, guarded.
        let clear = beside_the_wall(6.5, [6.0, 3.5, 6.0, 6.0]);
        let v = f.apply_remembering(&clear, &mut mem, want);
        close(v, want);
    }

    #[test]
    fn no_detour_off_the_bound_while_moving_or_with_the_obstacle_outside() {
        let (with, without) = (cornered(Some(1.0)), cornered(None));
        for (o, want) in [
            // 2 m inside the bound, commanded outwards.
            (
                beside_the_wall(5.0, AHEAD_INSIDE),
                Vector3::new(0.0, 0.4, 0.0),
            ),
            // At the bound but still flying on along the corridor (about 1.7 m/s).
            (
                beside_the_wall(7.0, AHEAD_INSIDE),
                Vector3::new(2.0, 0.0, 0.0),
            ),
            // At the bound, stopped, with the obstacle ahead on the wall's side.
            (
                beside_the_wall(7.0, AHEAD_OUTSIDE),
                Vector3::new(0.0, 0.4, 0.0),
            ),
            // At the bound, stopped, nothing in range.
            (beside_the_wall(7.0, [6.0; 4]), Vector3::new(0.0, 0.4, 0.0)),
            // On the right wall with the obstacle ahead on its wall's side (ray 1).
            (
                beside_the_wall(-7.0, AHEAD_INSIDE),
                Vector3::new(0.0, -0.4, 0.0),
            ),
        ] {
            let mut mem = ShieldMemory::default();
            let got = with.apply_remembering(&o, &mut mem, want);
            close(got, without.apply(&o, want));
            assert_eq!(mem.detour, None, "{o:?}");
        }
        // The mirror image of the pinned case, on the right wall: ray 2 (+45°) is ahead
        // on the inner side; the detour goes north and a little back.
        let mut mem = ShieldMemory::default();
        let got = with.apply_remembering(
            &beside_the_wall(-7.0, AHEAD_OUTSIDE),
            &mut mem,
            Vector3::new(0.0, -0.4, 0.0),
        );
        close(got, Vector3::new(-0.5, 3f64.sqrt() / 2.0, 0.0));
        assert_eq!(mem.detour, Some(-1.0));
    }
}
