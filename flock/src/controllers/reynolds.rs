//! `reynolds`: boids (Reynolds 1987) — separation, alignment, cohesion — plus goal
//! seeking, obstacle repulsion from the range rays and corridor keeping: the
//! thesis' rule-based baseline.
//!
//! v = v_goal + k_sep Σ_{d<r_sep} (r_sep − d)/d · (−r̂) + k_ali (v̄ − v) + k_coh c
//!     + k_obs Σ_rays (1 − ρ/d_obs)² · (−ray) + corridor push, clipped to v_max,
//! where v_goal = v_cruise · goal direction, r̂ the unit vector to a neighbour,
//! v̄ the mean neighbour velocity, c the neighbour centroid (relative), ρ a ray's range.

use nalgebra::Vector3;

use super::{clip_norm, corridor_push, Action, Controller, Mission};
use crate::obs::Observation;

/// Reynolds boids with goal, obstacle and corridor terms.
#[derive(Debug, Clone)]
pub struct Reynolds {
    m: Mission,
    /// Cruise speed towards the goal (m/s).
    pub cruise_m_s: f64,
    /// Separation radius (m) and gain (m/s per unit).
    pub r_sep_m: f64,
    /// Separation gain.
    pub k_sep: f64,
    /// Alignment gain.
    pub k_ali: f64,
    /// Cohesion gain (1/s).
    pub k_coh: f64,
    /// Obstacle influence distance (m) and gain (m/s).
    pub d_obs_m: f64,
    /// Obstacle gain.
    pub k_obs: f64,
}

impl Reynolds {
    /// Default gains scaled to the mission.
    pub fn new(m: Mission) -> Self {
        Self {
            cruise_m_s: 0.8 * m.v_max_m_s,
            r_sep_m: 2.0 * m.d_min_separation_m,
            k_sep: 1.5 * m.v_max_m_s,
            k_ali: 0.3,
            k_coh: 0.05,
            d_obs_m: m.d_scan_m.min(4.0 * m.d_min_obstacle_m),
            k_obs: 1.0 * m.v_max_m_s,
            m,
        }
    }

    fn one(&self, o: &Observation) -> Vector3<f64> {
        let mut v = o.goal_direction_enu * self.cruise_m_s;
        if !o.neighbours.is_empty() {
            let k = o.neighbours.len() as f64;
            let mut sep = Vector3::zeros();
            let mut c = Vector3::zeros();
            let mut rv = Vector3::zeros();
            for n in &o.neighbours {
                if n.distance_m < self.r_sep_m && n.distance_m > 1e-6 {
                    sep -= n.rel_position_enu / n.distance_m
                        * ((self.r_sep_m - n.distance_m) / self.r_sep_m);
                }
                c += n.rel_position_enu;
                rv += n.rel_velocity_enu;
            }
            v += sep * self.k_sep + (rv / k) * self.k_ali + (c / k) * self.k_coh;
        }
        let mut obs = Vector3::zeros();
        for (k, &rho) in o.rays_m.iter().enumerate() {
            if rho < self.d_obs_m {
                let w = 1.0 - rho / self.d_obs_m;
                obs -= self.m.ray_direction(o.yaw_rad, k) * (w * w);
            }
        }
        v += obs * self.k_obs;
        v += corridor_push(&self.m, o, 1.0, 1.0);
        clip_norm(v, self.m.v_max_m_s)
    }
}

impl Controller for Reynolds {
    fn name(&self) -> &str {
        "reynolds"
    }
    fn act(&mut self, obs: &[Observation], actions: &mut [Action]) {
        for (o, a) in obs.iter().zip(actions.iter_mut()) {
            if o.active {
                a.velocity_enu = self.one(o);
            }
        }
    }
}
