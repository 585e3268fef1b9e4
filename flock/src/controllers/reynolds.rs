//! `reynolds`: boids (Reynolds 1987, "Flocks, herds and schools") — separation,
//! alignment, cohesion — plus goal seeking, obstacle avoidance from the range rays
//! and corridor keeping (Reynolds 1999, "Steering behaviors for autonomous
//! characters": seek, obstacle avoidance, containment): the thesis' rule-based
//! baseline.
//!
//! # Model (a desired velocity, horizontal)
//! ```text
//! v = v_cruise ê                                        seek (ê: goal direction, detoured)
//!   + k_sep Σ_{d_j < r_sep} (r_sep − d_j)/r_sep (−r̂_j)   separation
//!   + k_ali (v̄ − v)                                     alignment (v̄: mean neighbour velocity)
//!   + k_coh c                                           cohesion (c: neighbour centroid, relative)
//!   + k_obs Σ_{rays, s < d_obs} (1 − s/d_obs)² (−ray)   obstacle repulsion (s: surface
//!                                                       distance beyond the body)
//!   + corridor push                                     containment (super::corridor_push)
//! ```
//!
//! then the speed towards each perceived obstacle point is capped at √(2 a_brake s')
//! (s' the free distance beyond a d_min^b − body margin: Reynolds' "brake as well as
//! steer"), and ‖v‖ ≤ v_max.
//!
//! # Parameters (from the mission)
//! v_cruise = 0.8 v_max; r_sep = 3 d_min^sep, k_sep = 1.5 v_max; k_ali = 0.6;
//! k_coh = 0.05 1/s; d_obs = min(d_scan, d_min^b), k_obs = v_max; a_brake = ½ a_max
//! of the airframe; corridor margin 1 m, gain 1 1/s.
//!
//! # Adaptations (documented)
//! - the neighbour terms use true 3-D offsets but only their horizontal part steers;
//!   each drone holds the altitude at which it was first seen (obstacles are full
//!   height, the rays horizontal);
//! - seeking steers around perceived obstacles (`controllers::detour`): Reynolds'
//!   obstacle avoidance turns laterally away from an obstacle in the path;
//! - the setpoint is slew- and turn-rate limited like the other baselines.

use nalgebra::Vector3;

use super::{
    clip_vertical_first, corridor_push, detour, guidance, obstacle_points, Action, Controller,
    Memory, Mission, TURN_MAX_RAD_S,
};
use crate::obs::Observation;

/// Reynolds boids with goal, obstacle and corridor terms.
#[derive(Debug, Clone)]
pub struct Reynolds {
    m: Mission,
    /// Cruise speed towards the goal (m/s).
    pub cruise_m_s: f64,
    /// Separation radius (m).
    pub r_sep_m: f64,
    /// Separation gain (m/s).
    pub k_sep: f64,
    /// Alignment gain.
    pub k_ali: f64,
    /// Cohesion gain (1/s).
    pub k_coh: f64,
    /// Obstacle influence distance beyond the body (m).
    pub d_obs_m: f64,
    /// Obstacle gain (m/s).
    pub k_obs: f64,
    /// Braking deceleration towards obstacles (m/s²).
    pub a_brake_m_s2: f64,
    /// Detour: obstacle surfaces nearer than this bend the seek direction (m).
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

impl Reynolds {
    /// Default gains scaled to the mission (see the module docs).
    pub fn new(m: Mission) -> Self {
        Self {
            cruise_m_s: 0.8 * m.v_max_m_s,
            r_sep_m: 3.0 * m.d_min_separation_m,
            k_sep: 1.5 * m.v_max_m_s,
            k_ali: 0.6,
            k_coh: 0.05,
            d_obs_m: m.d_scan_m.min(1.0 * m.d_min_obstacle_m),
            k_obs: 1.0 * m.v_max_m_s,
            a_brake_m_s2: 0.5 * m.accel_max_m_s2,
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

    /// The desired horizontal velocity.
    fn desired(&mut self, o: &Observation) -> Vector3<f64> {
        let flat = |v: Vector3<f64>| Vector3::new(v.x, v.y, 0.0);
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
        let mut v = e * self.cruise_m_s;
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
            v += flat(sep * self.k_sep + (rv / k) * self.k_ali + (c / k) * self.k_coh);
        }
        let mut obs = Vector3::zeros();
        for (k, &rho) in o.rays_m.iter().enumerate() {
            let s = rho - self.m.body_radius_m;
            if s < self.d_obs_m {
                let w = 1.0 - s.max(0.0) / self.d_obs_m;
                obs -= self.m.ray_direction(o.yaw_rad, k) * (w * w);
            }
        }
        v += obs * self.k_obs;
        v += flat(corridor_push(&self.m, o, 1.0, 1.0));
        // Brake: cap the speed towards each obstacle point.
        let margin = self.m.d_min_obstacle_m - self.m.body_radius_m;
        for &(rho, dir) in &self.points {
            let free = (rho - self.m.body_radius_m - margin).max(0.0);
            let cap = (2.0 * self.a_brake_m_s2 * free).sqrt();
            let toward = v.dot(&dir);
            if toward > cap {
                v -= dir * (toward - cap);
            }
        }
        v
    }

    fn one(&mut self, o: &Observation) -> Vector3<f64> {
        let mut v = self.desired(o);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controllers::testutil::*;

    #[test]
    fn common_behaviour_holds() {
        common_behaviour(|m| Box::new(Reynolds::new(m)));
    }
}
