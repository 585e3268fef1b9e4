//! `vasarhelyi`: the flocking model of Vásárhelyi et al. 2018, "Optimized flocking
//! of autonomous drones in confined environments" (Science Robotics 3:eaat3536),
//! with its published parameters (reference code `csviragh/robotsim`,
//! `parameters/flockingparams.dat`) scaled to the scenario.
//!
//! v_d = v_spp + v_rep + v_frict + v_shill, clipped to V_max, where
//! - self-propulsion v_spp = V_flock · (goal direction) (the goal replaces the
//!   free-flight heading of the original);
//! - repulsion v_rep = Σ_j p_rep (r_0,rep − r_ij) r̂_ji for r_ij < r_0,rep;
//! - velocity alignment v_frict = Σ_j C_frict (v_ij − v_ij^max) (v_j − v_i)/v_ij when
//!   v_ij > v_ij^max = max(v_frict, D(r_ij − r_0,frict, a_frict, p_frict));
//! - shill agents at the corridor walls and at each perceived obstacle point,
//!   moving away from the wall at V_shill: v_shill = Σ_s (v_is − v_is^max) (v_s − v_i)/v_is
//!   when v_is > D(r_is − r_0,shill, a_shill, p_shill);
//! - D(r, a, p) is the linsqrt braking curve: 0 for r ≤ 0, r·p for 0 < r·p < a/p,
//!   √(2ar − a²/p²) otherwise.
//!
//! Scaling: distances by k_d = R_0,ours / 25.67 m, speeds by k_v = v_max / 8 m/s;
//! slopes (1/s) by k_v/k_d, accelerations by k_v²/k_d. With R_0,ours set from the
//! scenario's separation distance, the published optimum keeps its shape.

use nalgebra::Vector3;

use super::{clip_norm, obstacle_points, Action, Controller, Mission};
use crate::obs::Observation;

/// Braking curve D(r, a, p).
pub fn braking_curve(r: f64, a: f64, p: f64) -> f64 {
    if r <= 0.0 {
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
    /// Preferred self-propulsion speed (m/s).
    pub v_flock: f64,
    /// Repulsion range r_0,rep (m).
    pub r0_rep: f64,
    /// Repulsion slope (1/s).
    pub p_rep: f64,
    /// Maximum repulsion speed (m/s).
    pub v_rep: f64,
    /// Friction slack (m/s).
    pub v_frict: f64,
    /// Friction range offset (m).
    pub r0_frict: f64,
    /// Friction slope (1/s).
    pub p_frict: f64,
    /// Friction acceleration limit (m/s²).
    pub a_frict: f64,
    /// Friction coefficient.
    pub c_frict: f64,
    /// Shill speed (m/s).
    pub v_shill: f64,
    /// Shill distance offset (m).
    pub r0_shill: f64,
    /// Shill slope (1/s).
    pub p_shill: f64,
    /// Shill acceleration limit (m/s²).
    pub a_shill: f64,
    points: Vec<(f64, Vector3<f64>)>,
}

impl Vasarhelyi {
    /// Published parameters scaled to the mission (see the module docs).
    pub fn new(m: Mission) -> Self {
        let r0 = 3.0 * m.d_min_separation_m;
        let kd = r0 / 25.6668;
        let kv = m.v_max_m_s / 8.0;
        Self {
            v_flock: 4.0 * kv,
            r0_rep: r0,
            p_rep: 0.4 * kv / kd,
            v_rep: 6.19664 * kv,
            v_frict: 0.5 * kv,
            r0_frict: r0 - 10.0 * kd,
            p_frict: 0.4 * kv / kd,
            a_frict: 2.5 * kv * kv / kd,
            c_frict: 0.023802,
            v_shill: 6.52174 * kv,
            r0_shill: m.body_radius_m + 0.5,
            p_shill: 0.4 * kv / kd,
            a_shill: 2.5 * kv * kv / kd,
            points: Vec::new(),
            m,
        }
    }

    fn shill(&self, v_i: &Vector3<f64>, dist: f64, away: Vector3<f64>) -> Vector3<f64> {
        let v_s = away * self.v_shill;
        let dv = v_s - v_i;
        let v_is = dv.norm();
        let vmax = braking_curve(dist - self.r0_shill, self.a_shill, self.p_shill);
        if v_is > vmax && v_is > 1e-9 {
            dv * ((v_is - vmax) / v_is)
        } else {
            Vector3::zeros()
        }
    }

    fn one(&mut self, o: &Observation) -> Vector3<f64> {
        let v_i = o.velocity_enu;
        let mut v = o.goal_direction_enu * self.v_flock;
        let mut rep = Vector3::zeros();
        let mut fr = Vector3::zeros();
        for n in &o.neighbours {
            let r = n.distance_m;
            if r < self.r0_rep && r > 1e-9 {
                rep -= n.rel_position_enu / r * (self.p_rep * (self.r0_rep - r));
            }
            let v_ij = n.rel_velocity_enu.norm();
            let vmax =
                self.v_frict
                    .max(braking_curve(r - self.r0_frict, self.a_frict, self.p_frict));
            if v_ij > vmax {
                fr += n.rel_velocity_enu * (self.c_frict * (v_ij - vmax) / v_ij);
            }
        }
        v += clip_norm(rep, self.v_rep) + fr;
        // Shill agents: corridor walls (lateral and vertical) ...
        if self.m.corridor {
            let left = self.m.left();
            let lat = o.corridor_lateral_m;
            v += self.shill(&v_i, self.m.half_width_m - lat, -left);
            v += self.shill(&v_i, self.m.half_width_m + lat, left);
            let ver = o.corridor_vertical_m;
            let up = Vector3::new(0.0, 0.0, 1.0);
            v += self.shill(&v_i, self.m.half_height_m - ver, -up);
            v += self.shill(&v_i, self.m.half_height_m + ver, up);
        }
        // ... and obstacles.
        obstacle_points(&self.m, o, &mut self.points);
        let pts = std::mem::take(&mut self.points);
        for &(rho, dir) in &pts {
            v += self.shill(&v_i, rho - self.m.body_radius_m, -dir);
        }
        self.points = pts;
        clip_norm(v, self.m.v_max_m_s)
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

    #[test]
    fn braking_curve_matches_piecewise_definition() {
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
