//! `vasarhelyi`: the flocking model of Vásárhelyi et al. 2018, "Optimized flocking
//! of autonomous drones in confined environments" (Science Robotics 3:eaat3536),
//! with its published parameters (reference code `csviragh/robotsim`,
//! `parameters/flockingparams.dat`, `Dim = 2`) scaled to the scenario.
//!
//! # Model (horizontal plane, as the published `Dim = 2`)
//! v_d = v_spp + Σ_j v_rep,ij + Σ_j v_frict,ij + Σ_walls v_shill + Σ_obstacles v_shill,
//! cut off at V_max (the paper's `|v_d| > v_max ⇒ v_d = v_max v̂_d`), where
//! - self-propulsion v_spp = V_flock · ê, ê the horizontal goal direction (the paper's
//!   free flock has ê = v̂_i; a mission needs a destination);
//! - repulsion v_rep,ij = min(p_rep (r_0 − r_ij), V_rep) r̂_ji for r_ij < r_0 (linear,
//!   saturated per pair as `SigmoidLin` in robotsim);
//! - velocity alignment v_frict,ij = C_frict (v_ij − v_ij^max) (v_j − v_i)/v_ij when
//!   v_ij > v_ij^max = max(V_frict, D(r_ij − r_0,frict, a_frict, p_frict)),
//!   r_0,frict = r_0 + R_0_Offset_Frict (robotsim);
//! - shill agents at the two lateral corridor walls and at every perceived obstacle
//!   point (local minima of the range scan: the nearest point of each obstacle), moving
//!   away from the surface at V_shill: v_shill = (v_is − v_is^max) (v_s − v_i)/v_is when
//!   v_is > v_is^max = D(r_is − r_0,shill, a_shill, p_shill);
//! - D(r, a, p) is the linsqrt braking curve: 0 for r ≤ 0, r·p while r·p < a/p,
//!   √(2ar − a²/p²) beyond.
//!
//! # Scaling of the published parameters
//! Published (`flockingparams.dat`): V_Flock 4 m/s, V_Rep 6.19664, V_Frict 0.5,
//! V_Max 8, R_0 25.6668 m, R_0_Offset_Frict 10 m, R_0_Shill 0, Slope_Rep = Slope_Frict
//! = Slope_Shill 0.4 1/s, Acc_Frict = Acc_Shill 2.5 m/s², V_Shill 6.52174, C_Frict
//! 0.023802. Distances scale by k_d = r_0 / 25.6668 m with r_0 = 3 d_min^sep (the pair
//! equilibrium distance three times the loss-of-separation distance: 3 m here, so
//! k_d ≈ 0.117), speeds by k_v = 0.8 v_max / V_Flock (the flock cruises at 0.8 v_max
//! like the other baselines, k_v = 0.6 here: V_Flock 2.4 m/s, V_Rep 3.72, V_Frict 0.3,
//! V_Shill 3.91; V_Max maps to 4.8 m/s, above the environment's cap, so only v_max
//! binds. Mapping V_Max itself to v_max would give V_Flock = 1.5 m/s and a 55 s
//! open-space flight), slopes (1/s) by k_v/k_d (0.4 → 2.05 1/s) and accelerations by
//! k_v²/k_d, capped at the airframe's acceleration bound (2.5 m/s² → 7.7, capped to
//! 6 m/s² here: a braking curve the airframe cannot fly is no braking curve).
//! r_0,frict = r_0 + 10 k_d = 4.17 m. C_Frict is dimensionless. The shill offset 0 is
//! measured from the airframe's surface (r_0,shill = collision radius): the paper's
//! agents are points.
//!
//! # Adaptations (documented, not in the paper)
//! - altitude: the model is planar (`Dim = 2`); each drone holds the altitude at which
//!   it was first seen (clamped inside the corridor) with a proportional vertical
//!   velocity, as the paper's drones did with their own altitude controller;
//! - the self-propulsion direction ê slides around perceived obstacles
//!   (`controllers::detour`): its component into an obstacle point ahead is turned onto
//!   the obstacle's tangent, so the flock flows around obstacles instead of stalling
//!   head-on against a shill agent (the paper's free flock slides along walls because
//!   its propulsion follows its own velocity);
//! - the velocity setpoint is shaped like every baseline's (`Memory::shape` in `controllers`): slew
//!   limit ½ a_max (braking a_max), turn-rate limit 1.5 rad/s, speed capped while the
//!   setpoint points away from the nose (the paper's robot model bounds acceleration
//!   too; the others protect the airframe, see the module docs of `controllers`).

use nalgebra::Vector3;

use super::{
    clip_norm, clip_vertical_first, corridor_left, detour, guidance, obstacle_points, Action,
    Controller, Memory, Mission, TURN_MAX_RAD_S,
};
use crate::obs::Observation;

/// Published R_0 (m).
const R0_PUBLISHED: f64 = 25.6668;
/// Published V_Flock (m/s).
const V_FLOCK_PUBLISHED: f64 = 4.0;

/// Braking curve D(r, a, p): the largest velocity (difference) that can be braked to
/// zero over the distance r with the linear-then-constant-deceleration profile.
pub fn braking_curve(r: f64, a: f64, p: f64) -> f64 {
    if r <= 0.0 || a <= 0.0 || p <= 0.0 {
        0.0
    } else if r * p < a / p {
        r * p
    } else {
        (2.0 * a * r - a * a / (p * p)).sqrt()
    }
}

/// The Vásárhelyi model with scaled parameters.
#[derive(Debug, Clone)]
pub struct Vasarhelyi {
    m: Mission,
    /// Preferred self-propulsion speed V_flock (m/s).
    pub v_flock: f64,
    /// Cut-off speed V_max of the model (m/s).
    pub v_model_max: f64,
    /// Repulsion range r_0,rep (m).
    pub r0_rep: f64,
    /// Repulsion slope p_rep (1/s).
    pub p_rep: f64,
    /// Maximum repulsion speed per pair V_rep (m/s).
    pub v_rep: f64,
    /// Friction slack V_frict (m/s).
    pub v_frict: f64,
    /// Friction range r_0,frict (m).
    pub r0_frict: f64,
    /// Friction slope p_frict (1/s).
    pub p_frict: f64,
    /// Friction acceleration a_frict (m/s²).
    pub a_frict: f64,
    /// Friction coefficient C_frict.
    pub c_frict: f64,
    /// Shill speed V_shill (m/s).
    pub v_shill: f64,
    /// Shill distance offset r_0,shill (m, from the drone's centre).
    pub r0_shill: f64,
    /// Shill slope p_shill (1/s).
    pub p_shill: f64,
    /// Shill acceleration a_shill (m/s²).
    pub a_shill: f64,
    /// Detour: obstacle surfaces nearer than this bend the propulsion (m).
    pub detour_range_m: f64,
    /// Detour: full bend at this surface distance (m).
    pub detour_near_m: f64,
    /// Altitude-hold gain (1/s).
    pub k_alt: f64,
    /// Vertical speed bound (m/s).
    pub vz_max_m_s: f64,
    /// Setpoint slew limit (m/s²).
    pub a_set_m_s2: f64,
    /// Setpoint turn-rate limit (rad/s).
    pub turn_max_rad_s: f64,
    mem: Memory,
    points: Vec<(f64, Vector3<f64>)>,
}

impl Vasarhelyi {
    /// Published parameters scaled to the mission (see the module docs).
    pub fn new(m: Mission) -> Self {
        let r0 = 3.0 * m.d_min_separation_m;
        let kd = r0 / R0_PUBLISHED;
        let kv = 0.8 * m.v_max_m_s / V_FLOCK_PUBLISHED;
        let slope = 0.4 * kv / kd;
        let acc = (2.5 * kv * kv / kd).min(m.accel_max_m_s2);
        Self {
            v_flock: V_FLOCK_PUBLISHED * kv,
            v_model_max: 8.0 * kv,
            r0_rep: r0,
            p_rep: slope,
            v_rep: 6.19664 * kv,
            v_frict: 0.5 * kv,
            r0_frict: r0 + 10.0 * kd,
            p_frict: slope,
            a_frict: acc,
            c_frict: 0.023802,
            v_shill: 6.52174 * kv,
            r0_shill: m.body_radius_m + 0.0 * kd,
            p_shill: slope,
            a_shill: acc,
            detour_range_m: m.d_scan_m,
            detour_near_m: m.d_min_obstacle_m,
            k_alt: 1.0,
            vz_max_m_s: 0.5 * m.v_max_m_s,
            a_set_m_s2: 0.5 * m.accel_max_m_s2,
            turn_max_rad_s: TURN_MAX_RAD_S,
            mem: Memory::default(),
            points: Vec::new(),
            m,
        }
    }

    /// One shill agent at surface distance `dist` moving along the unit `away`.
    fn shill(&self, v_i: &Vector3<f64>, dist: f64, away: Vector3<f64>) -> Vector3<f64> {
        let dv = away * self.v_shill - v_i;
        let v_is = dv.norm();
        let vmax = braking_curve(dist - self.r0_shill, self.a_shill, self.p_shill);
        if v_is > vmax && v_is > 1e-9 {
            dv * ((v_is - vmax) / v_is)
        } else {
            Vector3::zeros()
        }
    }

    /// The model's desired horizontal velocity (before the cut-off).
    fn desired(&mut self, o: &Observation) -> Vector3<f64> {
        let flat = |v: Vector3<f64>| Vector3::new(v.x, v.y, 0.0);
        let v_i = flat(o.velocity_enu);
        obstacle_points(&self.m, o, &mut self.points);
        let goal = guidance(&self.m, o);
        let e = detour(
            &self.m,
            o,
            &self.points,
            goal,
            self.detour_range_m,
            self.detour_near_m,
        );
        let mut v = e * self.v_flock;
        for n in &o.neighbours {
            let r = n.distance_m;
            if r < self.r0_rep && r > 1e-9 {
                let mag = (self.p_rep * (self.r0_rep - r)).min(self.v_rep);
                v -= flat(n.rel_position_enu) / r * mag;
            }
            let dv = flat(n.rel_velocity_enu);
            let v_ij = dv.norm();
            let vmax =
                self.v_frict
                    .max(braking_curve(r - self.r0_frict, self.a_frict, self.p_frict));
            if v_ij > vmax {
                v += dv * (self.c_frict * (v_ij - vmax) / v_ij);
            }
        }
        if self.m.corridor {
            let left = corridor_left(&self.m, o);
            let lat = o.corridor_lateral_m;
            v += self.shill(&v_i, self.m.half_width_m - lat, -left);
            v += self.shill(&v_i, self.m.half_width_m + lat, left);
        }
        for &(rho, dir) in &self.points {
            v += self.shill(&v_i, rho, -dir);
        }
        v
    }

    fn one(&mut self, o: &Observation) -> Vector3<f64> {
        let mut v = clip_norm(self.desired(o), self.v_model_max);
        let z_ref = self.mem.z_ref(&self.m, o, 1.0);
        v.z = self.k_alt * (z_ref - o.corridor_vertical_m);
        let v = clip_vertical_first(v, self.m.v_max_m_s, self.vz_max_m_s);
        self.mem.shape(
            o,
            v,
            self.a_set_m_s2,
            self.turn_max_rad_s,
            self.m.v_max_m_s,
            self.m.control_dt_s,
        )
    }
}

impl Controller for Vasarhelyi {
    fn name(&self) -> &str {
        "vasarhelyi"
    }
    fn act(&mut self, obs: &[Observation], actions: &mut [Action]) {
        for (o, a) in obs.iter().zip(actions.iter_mut()) {
            if o.active {
                a.velocity_enu = self.one(o);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controllers::testutil::*;

    #[test]
    fn common_behaviour_holds() {
        common_behaviour(|m| Box::new(Vasarhelyi::new(m)));
    }

    #[test]
    fn published_parameters_scale_as_documented() {
        let m = mission();
        let c = Vasarhelyi::new(m);
        let (kd, kv) = (3.0 / 25.6668, 0.6);
        assert!((c.v_flock - 2.4).abs() < 1e-12);
        assert!((c.v_rep - 6.19664 * kv).abs() < 1e-12);
        assert!((c.v_shill - 6.52174 * kv).abs() < 1e-12);
        assert!((c.p_rep - 0.4 * kv / kd).abs() < 1e-12);
        assert!((c.r0_frict - (3.0 + 10.0 * kd)).abs() < 1e-12);
        // 2.5 k_v²/k_d = 7.7 m/s² is capped at the airframe's 6 m/s².
        assert!((c.a_shill - 6.0).abs() < 1e-12 && (c.a_frict - 6.0).abs() < 1e-12);
    }

    #[test]
    fn shill_brakes_only_beyond_the_braking_curve() {
        let c = Vasarhelyi::new(mission());
        let away = Vector3::new(-1.0, 0.0, 0.0);
        // Far from the wall, flying along it: no shill.
        let v = Vector3::new(0.0, 1.0, 0.0);
        assert_eq!(c.shill(&v, 20.0, away), Vector3::zeros());
        // Close, flying at it: the shill pulls the velocity back by v_is − D.
        let v = Vector3::new(2.0, 0.0, 0.0);
        let d = 1.0;
        let want = c.v_shill + 2.0 - braking_curve(d - c.r0_shill, c.a_shill, c.p_shill);
        let s = c.shill(&v, d, away);
        assert!((s.x + want).abs() < 1e-9 && s.y.abs() < 1e-12, "{s:?}");
    }

    #[test]
    fn braking_curve_matches_piecewise_definition() {
        // Zero for non-positive distance or parameters.
        assert_eq!(braking_curve(1.0, 0.0, 1.0), 0.0);
        assert_eq!(braking_curve(1.0, 1.0, 0.0), 0.0);
        // Published a = 2.5, p = 0.4: linear up to r = a/p² = 15.625 m (v = 6.25 m/s);
        // at r = 20 m: √(2·2.5·20 − 2.5²/0.16) = √(100 − 39.0625).
        assert!((braking_curve(10.0, 2.5, 0.4) - 4.0).abs() < 1e-12);
        assert!((braking_curve(20.0, 2.5, 0.4) - 60.9375f64.sqrt()).abs() < 1e-12);
        // a = 2, p = 1: linear below r = a/p² = 2, then √(2ar − a²/p²).
        assert_eq!(braking_curve(-1.0, 2.0, 1.0), 0.0);
        assert!((braking_curve(1.0, 2.0, 1.0) - 1.0).abs() < 1e-12);
        assert!((braking_curve(4.0, 2.0, 1.0) - (16.0f64 - 4.0).sqrt()).abs() < 1e-12);
        // continuous at the junction r = 2: linear gives 2, sqrt gives √(8 − 4) = 2.
        assert!(
            (braking_curve(2.0 - 1e-9, 2.0, 1.0) - braking_curve(2.0 + 1e-9, 2.0, 1.0)).abs()
                < 1e-6
        );
    }
}
