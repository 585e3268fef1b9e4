//! The reward (DESIGN.md §5, thesis 3.4.3), term by term.
//!
//! r = w_g r_g + w_c r_c + w_f (w_sep R_sep + w_coh R_coh + w_ali R_ali) + w_cr r_cor
//!
//! | term | definition |
//! |---|---|
//! | r_g | progress p = (d_prev − d) / (v_max·Δt) clipped to [−1, 1], as min(p, c) − k·max(0, p − c) (c = `progress_cap`, k = `overspeed_penalty`; 1 and 0 by default), plus `arrival_bonus` on arrival |
//! | r_c | −`collision_penalty` on a collision, minus (1 + k·a)·max(0, 1 − d_obs / d_min^b) near an obstacle (d_obs: distance to the nearest obstacle surface; a = closing rate (d_obs,prev − d_obs) / (v_max·Δt) clipped to [0, 1]; k = `obstacle_approach_penalty`, 0 by default) |
//! | R_sep | −Σ over observed neighbours closer than d_shape^sep of (1 − d / d_shape^sep), minus `loss_of_separation_penalty` for each closer than d_min^sep (a loss of separation) |
//! | R_coh | −min(1, max(0, ‖c‖ − d_max^coh) / d_max^coh), c = centroid of observed neighbours relative to the drone |
//! | R_ali | −max(0, (1 − cos∠(v, v̄)) − ε_ali) / 2, v̄ = mean observed neighbour velocity (0 without neighbours or when either speed < 0.1 m/s) |
//! | r_cor | −min(m, max(0, \|d_lat\| − half-width) / half-width + max(0, \|d_ver\| − half-height) / half-height), m = `corridor_cap` (1 by default; 0 when the corridor is off) |
//!
//! Training adds to r_c what the model cannot see: −k·‖v_asked − v_flown‖ / v_max each
//! tick the safety filter changes a drone's setpoint (k = `shield_intervention_penalty`,
//! 0 by default; [`intervention_penalty`]).
//!
//! [`RewardTerms`] holds each term already multiplied by its weights, so the terms
//! add up to `total` and can be logged separately.

use nalgebra::Vector3;

use crate::obs::NeighbourObs;
use crate::scenario::{CorridorConfig, RewardConfig};

/// Weighted reward terms of one drone at one tick; their sum is `total`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RewardTerms {
    /// w_g · r_g.
    pub goal: f64,
    /// w_c · r_c.
    pub collision: f64,
    /// w_f · w_sep · R_sep.
    pub separation: f64,
    /// w_f · w_coh · R_coh.
    pub cohesion: f64,
    /// w_f · w_ali · R_ali.
    pub alignment: f64,
    /// w_cr · r_cor.
    pub corridor: f64,
    /// Sum of the above.
    pub total: f64,
}

impl RewardTerms {
    /// Names of the terms, in the order of [`RewardTerms::as_array`].
    pub const NAMES: [&'static str; 7] = [
        "goal",
        "collision",
        "separation",
        "cohesion",
        "alignment",
        "corridor",
        "total",
    ];

    /// The terms as an array (see [`RewardTerms::NAMES`]).
    pub fn as_array(&self) -> [f64; 7] {
        [
            self.goal,
            self.collision,
            self.separation,
            self.cohesion,
            self.alignment,
            self.corridor,
            self.total,
        ]
    }

    /// Adds `o` term by term.
    pub fn add(&mut self, o: &RewardTerms) {
        self.goal += o.goal;
        self.collision += o.collision;
        self.separation += o.separation;
        self.cohesion += o.cohesion;
        self.alignment += o.alignment;
        self.corridor += o.corridor;
        self.total += o.total;
    }
}

/// What the reward of one drone at one tick depends on.
#[derive(Debug, Clone, Copy)]
pub struct RewardInputs<'a> {
    /// Goal distance at the previous tick (m).
    pub prev_goal_distance_m: f64,
    /// Goal distance now (m; along the corridor round its bends where it has some,
    /// [`crate::world::Corridor::progress_distance`]).
    pub goal_distance_m: f64,
    /// Arrived at this tick.
    pub arrived: bool,
    /// Collided at this tick.
    pub collided: bool,
    /// Distance to the nearest obstacle surface (m), `f64::INFINITY` if none near.
    pub obstacle_distance_m: f64,
    /// The same at the previous tick (m).
    pub prev_obstacle_distance_m: f64,
    /// Observed neighbours.
    pub neighbours: &'a [NeighbourObs],
    /// Own velocity (ENU).
    pub velocity_enu: Vector3<f64>,
    /// Corridor lateral offset (m).
    pub corridor_lateral_m: f64,
    /// Corridor vertical offset (m).
    pub corridor_vertical_m: f64,
    /// Control step (s).
    pub dt_s: f64,
    /// v_max (m/s).
    pub v_max_m_s: f64,
}

/// What the safety filter's change of one drone's setpoint at one tick costs in
/// training, weighted as r_c: −w_c·k·‖asked − flown‖ / v_max, k =
/// `shield_intervention_penalty` (0 when k is 0 or either velocity is not finite).
pub fn intervention_penalty(
    cfg: &RewardConfig,
    asked: &Vector3<f64>,
    flown: &Vector3<f64>,
    v_max_m_s: f64,
) -> f64 {
    let d = (asked - flown).norm();
    if cfg.shield_intervention_penalty == 0.0 || !d.is_finite() || v_max_m_s <= 0.0 {
        return 0.0;
    }
    -cfg.w_collision * cfg.shield_intervention_penalty * d / v_max_m_s
}

/// Computes the weighted reward terms.
pub fn compute(cfg: &RewardConfig, corridor: &CorridorConfig, x: &RewardInputs<'_>) -> RewardTerms {
    let p =
        ((x.prev_goal_distance_m - x.goal_distance_m) / (x.v_max_m_s * x.dt_s)).clamp(-1.0, 1.0);
    let progress =
        p.min(cfg.progress_cap) - cfg.overspeed_penalty * (p - cfg.progress_cap).max(0.0);
    let r_g = progress + if x.arrived { cfg.arrival_bonus } else { 0.0 };

    let near = (1.0 - x.obstacle_distance_m / cfg.d_min_obstacle_m).max(0.0);
    // Closing rate; a previous distance of ∞ (nothing was near) is no approach.
    let a = (x.prev_obstacle_distance_m - x.obstacle_distance_m) / (x.v_max_m_s * x.dt_s);
    let approach = if a.is_finite() {
        cfg.obstacle_approach_penalty * a.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let r_c = -near * (1.0 + approach)
        - if x.collided {
            cfg.collision_penalty
        } else {
            0.0
        };

    let mut r_sep = 0.0;
    let mut centroid = Vector3::zeros();
    let mut rel_vel = Vector3::zeros();
    for n in x.neighbours {
        if n.distance_m < cfg.d_separation_shaping_m {
            r_sep -= 1.0 - n.distance_m / cfg.d_separation_shaping_m;
        }
        if n.distance_m < cfg.d_min_separation_m {
            r_sep -= cfg.loss_of_separation_penalty;
        }
        centroid += n.rel_position_enu;
        rel_vel += n.rel_velocity_enu;
    }
    let (r_coh, r_ali) = if x.neighbours.is_empty() {
        (0.0, 0.0)
    } else {
        let k = x.neighbours.len() as f64;
        centroid /= k;
        let r_coh =
            -((centroid.norm() - cfg.d_max_cohesion_m).max(0.0) / cfg.d_max_cohesion_m).min(1.0);
        let v_bar = x.velocity_enu + rel_vel / k;
        let (sv, sb) = (x.velocity_enu.norm(), v_bar.norm());
        let r_ali = if sv < 0.1 || sb < 0.1 {
            0.0
        } else {
            let mis = 1.0 - x.velocity_enu.dot(&v_bar) / (sv * sb);
            -(mis - cfg.eps_alignment).max(0.0) / 2.0
        };
        (r_coh, r_ali)
    };

    let r_cor = if corridor.enabled {
        let lat =
            (x.corridor_lateral_m.abs() - corridor.half_width_m).max(0.0) / corridor.half_width_m;
        let ver = (x.corridor_vertical_m.abs() - corridor.half_height_m).max(0.0)
            / corridor.half_height_m;
        -(lat + ver).min(cfg.corridor_cap)
    } else {
        0.0
    };

    let mut t = RewardTerms {
        goal: cfg.w_goal * r_g,
        collision: cfg.w_collision * r_c,
        separation: cfg.w_flock * cfg.w_separation * r_sep,
        cohesion: cfg.w_flock * cfg.w_cohesion * r_coh,
        alignment: cfg.w_flock * cfg.w_alignment * r_ali,
        corridor: cfg.w_corridor * r_cor,
        total: 0.0,
    };
    t.total = t.goal + t.collision + t.separation + t.cohesion + t.alignment + t.corridor;
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> RewardConfig {
        RewardConfig {
            w_goal: 1.0,
            w_collision: 2.0,
            w_flock: 0.5,
            w_separation: 1.0,
            w_cohesion: 0.4,
            w_alignment: 0.2,
            w_corridor: 0.3,
            arrival_bonus: 10.0,
            collision_penalty: 20.0,
            d_min_obstacle_m: 2.0,
            d_min_separation_m: 1.0,
            d_separation_shaping_m: 1.0,
            loss_of_separation_penalty: 0.0,
            eps_alignment: 0.1,
            d_max_cohesion_m: 4.0,
            progress_cap: 1.0,
            overspeed_penalty: 0.0,
            obstacle_approach_penalty: 0.0,
            corridor_cap: 1.0,
            shield_intervention_penalty: 0.0,
        }
    }
    fn cor() -> CorridorConfig {
        CorridorConfig {
            enabled: true,
            half_width_m: 10.0,
            half_height_m: 2.0,
            waypoints_enu_m: Vec::new(),
            guard_margin_m: None,
            guard_gain_per_s: 1.0,
            detour_speed_m_s: None,
        }
    }
    fn base<'a>(n: &'a [NeighbourObs]) -> RewardInputs<'a> {
        RewardInputs {
            prev_goal_distance_m: 50.0,
            goal_distance_m: 50.0,
            arrived: false,
            collided: false,
            obstacle_distance_m: f64::INFINITY,
            prev_obstacle_distance_m: f64::INFINITY,
            neighbours: n,
            velocity_enu: Vector3::new(2.0, 0.0, 0.0),
            corridor_lateral_m: 0.0,
            corridor_vertical_m: 0.0,
            dt_s: 0.02,
            v_max_m_s: 3.0,
        }
    }
    fn nb(rel: [f64; 3], vel: [f64; 3]) -> NeighbourObs {
        let p = Vector3::from(rel);
        NeighbourObs {
            id: 1,
            rel_position_enu: p,
            rel_velocity_enu: Vector3::from(vel),
            distance_m: p.norm(),
        }
    }
    const EPS: f64 = 1e-12;

    #[test]
    fn goal_progress_and_arrival() {
        // 0.03 m closer in 0.02 s at v_max 3: progress 0.03 / 0.06 = 0.5; w_g = 1.
        let mut x = base(&[]);
        x.goal_distance_m = 49.97;
        let t = compute(&cfg(), &cor(), &x);
        assert!((t.goal - 0.5).abs() < 1e-9, "{t:?}");
        assert!((t.total - 0.5).abs() < 1e-9);
        // Moving away faster than v_max clips at −1; arrival adds the bonus.
        x.goal_distance_m = 51.0;
        x.arrived = true;
        assert!((compute(&cfg(), &cor(), &x).goal - 9.0).abs() < EPS);
    }

    #[test]
    fn progress_saturates_at_the_cap() {
        // Cap 0.6 = 1.8 m/s of v_max 3: 0.05 m in 0.02 s (2.5 m/s, progress 0.833)
        // earns 0.6; 0.03 m (1.5 m/s, 0.5) is below the cap and unchanged; moving away
        // is not capped from below (−1).
        let mut c = cfg();
        c.progress_cap = 0.6;
        let mut x = base(&[]);
        x.goal_distance_m = 49.95;
        assert!((compute(&c, &cor(), &x).goal - 0.6).abs() < 1e-9);
        x.goal_distance_m = 49.97;
        assert!((compute(&c, &cor(), &x).goal - 0.5).abs() < 1e-9);
        x.goal_distance_m = 51.0;
        assert!((compute(&c, &cor(), &x).goal + 1.0).abs() < EPS);
        // With an overspeed penalty of 1.5: 0.6 − 1.5·(0.8333 − 0.6) = 0.25 at 2.5 m/s;
        // at v_max (p = 1): 0.6 − 1.5·0.4 = 0; below the cap nothing changes.
        c.overspeed_penalty = 1.5;
        x.goal_distance_m = 49.95;
        assert!((compute(&c, &cor(), &x).goal - 0.25).abs() < 1e-9);
        x.goal_distance_m = 49.94;
        assert!(compute(&c, &cor(), &x).goal.abs() < 1e-9);
        x.goal_distance_m = 49.97;
        assert!((compute(&c, &cor(), &x).goal - 0.5).abs() < 1e-9);
    }

    #[test]
    fn collision_and_obstacle_proximity() {
        let mut x = base(&[]);
        x.obstacle_distance_m = 0.5; // 1 − 0.5/2 = 0.75, weight 2 → −1.5
        assert!((compute(&cfg(), &cor(), &x).collision + 1.5).abs() < EPS);
        x.collided = true; // −(0.75 + 20)·2 = −41.5
        assert!((compute(&cfg(), &cor(), &x).collision + 41.5).abs() < EPS);
        x.obstacle_distance_m = 3.0;
        x.collided = false;
        assert_eq!(compute(&cfg(), &cor(), &x).collision, 0.0);
    }

    #[test]
    fn closing_on_an_obstacle_costs_more_than_passing_it() {
        let mut c = cfg();
        c.obstacle_approach_penalty = 3.0;
        let mut x = base(&[]);
        let r_c = |c: &RewardConfig, x: &RewardInputs<'_>| compute(c, &cor(), x).collision;
        // Passing at a constant 0.5 m: only the proximity, 0.75 · 2 = 1.5.
        x.obstacle_distance_m = 0.5;
        x.prev_obstacle_distance_m = 0.5;
        assert!((r_c(&c, &x) + 1.5).abs() < EPS);
        // Closing 0.03 m in a 0.02 s tick at v_max 3 m/s: a = 0.03 / 0.06 = 0.5, so
        // −0.75 · (1 + 3 · 0.5) · 2 = −3.75.
        x.prev_obstacle_distance_m = 0.53;
        assert!((r_c(&c, &x) + 3.75).abs() < EPS);
        // A closing rate above v_max (another obstacle became the nearest) counts as 1:
        // −0.75 · 4 · 2 = −6.
        x.prev_obstacle_distance_m = 1.5;
        assert!((r_c(&c, &x) + 6.0).abs() < EPS);
        // Moving away, or nothing near before: proximity only.
        x.prev_obstacle_distance_m = 0.4;
        assert!((r_c(&c, &x) + 1.5).abs() < EPS);
        x.prev_obstacle_distance_m = f64::INFINITY;
        assert!((r_c(&c, &x) + 1.5).abs() < EPS);
        // Beyond d_min^b nothing, however fast the approach.
        x.obstacle_distance_m = 2.5;
        x.prev_obstacle_distance_m = 2.56;
        assert_eq!(r_c(&c, &x), 0.0);
        // Off by default: the closing case above costs what it did before.
        x.obstacle_distance_m = 0.5;
        x.prev_obstacle_distance_m = 0.53;
        assert!((r_c(&cfg(), &x) + 1.5).abs() < EPS);
    }

    #[test]
    fn separation_sums_close_neighbours_only() {
        // distances 0.5 (→ 0.5) and 0.8 (→ 0.2) count; 1.5 does not: R_sep = −0.7,
        // weighted by w_f·w_sep = 0.5 → −0.35.
        let n = [
            nb([0.5, 0.0, 0.0], [0.0; 3]),
            nb([0.0, 0.8, 0.0], [0.0; 3]),
            nb([1.5, 0.0, 0.0], [0.0; 3]),
        ];
        let t = compute(&cfg(), &cor(), &base(&n));
        assert!((t.separation + 0.35).abs() < 1e-12, "{t:?}");
        // Shaped from 2 m, 3 per neighbour within 1 m: 0.5 → 0.75 + 3, 0.8 → 0.6 + 3,
        // 1.5 → 0.25: R_sep = −7.6, weighted 0.5 → −3.8.
        let mut c = cfg();
        c.d_separation_shaping_m = 2.0;
        c.loss_of_separation_penalty = 3.0;
        let t = compute(&c, &cor(), &base(&n));
        assert!((t.separation + 3.8).abs() < 1e-12, "{t:?}");
    }

    #[test]
    fn cohesion_penalises_distance_to_local_centroid() {
        // centroid (6, 0, 0): (6 − 4)/4 = 0.5 → R_coh = −0.5, weight 0.5·0.4 → −0.1.
        let n = [
            nb([5.0, 2.0, 0.0], [0.0; 3]),
            nb([7.0, -2.0, 0.0], [0.0; 3]),
        ];
        let t = compute(&cfg(), &cor(), &base(&n));
        assert!((t.cohesion + 0.1).abs() < 1e-12, "{t:?}");
        // within d_max^coh: zero.
        let n = [nb([2.0, 0.0, 0.0], [0.0; 3])];
        assert_eq!(compute(&cfg(), &cor(), &base(&n)).cohesion, 0.0);
    }

    #[test]
    fn alignment_tolerates_eps_then_penalises() {
        // own v = (2,0,0); neighbour rel vel (−2, 2, 0) → its velocity (0, 2, 0);
        // v̄ = (0, 2, 0): 90° → mis = 1, R_ali = −(1 − 0.1)/2 = −0.45, weight 0.1 → −0.045.
        let n = [nb([3.0, 0.0, 0.0], [-2.0, 2.0, 0.0])];
        let t = compute(&cfg(), &cor(), &base(&n));
        assert!((t.alignment + 0.045).abs() < 1e-12, "{t:?}");
        // Same heading: no penalty.
        let n = [nb([3.0, 0.0, 0.0], [1.0, 0.0, 0.0])];
        assert_eq!(compute(&cfg(), &cor(), &base(&n)).alignment, 0.0);
    }

    #[test]
    fn corridor_penalty_outside_only_and_clipped() {
        let mut x = base(&[]);
        x.corridor_lateral_m = -9.0;
        assert_eq!(compute(&cfg(), &cor(), &x).corridor, 0.0);
        x.corridor_lateral_m = -12.0; // (12 − 10)/10 = 0.2
        x.corridor_vertical_m = 2.5; // (2.5 − 2)/2 = 0.25 → −0.45 · 0.3
        assert!((compute(&cfg(), &cor(), &x).corridor + 0.135).abs() < 1e-12);
        x.corridor_vertical_m = 20.0; // clipped at −1
        assert!((compute(&cfg(), &cor(), &x).corridor + 0.3).abs() < 1e-12);
        // A cap of 2: 0.2 + (20 − 2)/2 = 9.2 → −2 · 0.3; and at 5 m up, 0.2 + 1.5 = 1.7
        // is under it → −1.7 · 0.3 (the default cap would give −1 · 0.3).
        let mut c = cfg();
        c.corridor_cap = 2.0;
        assert!((compute(&c, &cor(), &x).corridor + 0.6).abs() < 1e-12);
        x.corridor_vertical_m = 5.0;
        assert!((compute(&c, &cor(), &x).corridor + 0.51).abs() < 1e-12);
        assert!((compute(&cfg(), &cor(), &x).corridor + 0.3).abs() < 1e-12);
        let off = CorridorConfig {
            enabled: false,
            ..cor()
        };
        assert_eq!(compute(&cfg(), &off, &x).corridor, 0.0);
    }

    #[test]
    fn intervention_penalty_is_the_weighted_change_over_v_max() {
        let mut c = cfg();
        let (asked, flown) = (Vector3::new(3.0, 0.0, 0.0), Vector3::new(1.0, 0.0, 0.0));
        assert_eq!(intervention_penalty(&c, &asked, &flown, 4.0), 0.0);
        c.shield_intervention_penalty = 2.0;
        c.w_collision = 0.5;
        // −0.5 · 2 · ‖(2, 0, 0)‖ / 4 = −0.5; a change of (0, 3, 4) (norm 5): −1.25.
        assert!((intervention_penalty(&c, &asked, &flown, 4.0) + 0.5).abs() < 1e-12);
        let f2 = Vector3::new(3.0, -3.0, -4.0);
        assert!((intervention_penalty(&c, &asked, &f2, 4.0) + 1.25).abs() < 1e-12);
        assert_eq!(intervention_penalty(&c, &asked, &asked, 4.0), 0.0);
        let nan = Vector3::new(f64::NAN, 0.0, 0.0);
        assert_eq!(intervention_penalty(&c, &nan, &flown, 4.0), 0.0);
    }
}
