//! `olfati-saber`: flocking with α-agents (neighbours), β-agents (obstacles) and a
//! γ-agent (the goal), Olfati-Saber 2006, "Flocking for multi-agent dynamic
//! systems: algorithms and theory", Algorithm 3.
//!
//! u_i = Σ_α φ_α(‖q_j − q_i‖_σ) n_ij + Σ_α a_ij (p_j − p_i)
//!     + c_β [Σ_β φ_β(‖q̂ − q_i‖_σ) n̂ + Σ_β b (p̂ − p_i)]
//!     + c_γ [−σ_1(q_i − q_r) − (p_i − p_r)],
//! with the σ-norm ‖z‖_σ = (√(1 + ε‖z‖²) − 1)/ε (ε = 0.1), bump ρ_h (h = 0.2 for α,
//! 0.9 for β), φ(z) = ½[(a + b) σ_1(z + c) + (a − b)], a = b = 5, c = |a − b|/√(4ab),
//! desired distance d and range r = 1.2 d; β-agents are the perceived obstacle
//! points (local minima of the scan) with zero velocity; the γ-agent moves towards
//! the goal at the cruise speed. u is an acceleration; the velocity setpoint is
//! v + u·τ (τ = 0.5 s), clipped to v_max.

use nalgebra::Vector3;

use super::{clip_norm, corridor_push, obstacle_points, Action, Controller, Mission};
use crate::obs::Observation;

const EPS: f64 = 0.1;
const A: f64 = 5.0;
const B: f64 = 5.0;

fn sigma_norm(z: f64) -> f64 {
    ((1.0 + EPS * z * z).sqrt() - 1.0) / EPS
}
fn sigma_1(z: f64) -> f64 {
    z / (1.0 + z * z).sqrt()
}
fn bump(z: f64, h: f64) -> f64 {
    if z < h {
        1.0
    } else if z <= 1.0 {
        0.5 * (1.0 + (std::f64::consts::PI * (z - h) / (1.0 - h)).cos())
    } else {
        0.0
    }
}
fn phi(z: f64) -> f64 {
    let c = (A - B).abs() / (4.0 * A * B).sqrt();
    0.5 * ((A + B) * sigma_1(z + c) + (A - B))
}

/// Olfati-Saber α/β/γ flocking.
#[derive(Debug, Clone)]
pub struct OlfatiSaber {
    m: Mission,
    /// Desired inter-agent distance d (m).
    pub d_m: f64,
    /// Desired obstacle distance d' (m).
    pub d_obs_m: f64,
    /// Gain on the β terms.
    pub c_beta: f64,
    /// Gain on the γ term.
    pub c_gamma: f64,
    /// Cruise speed of the γ-agent (m/s).
    pub cruise_m_s: f64,
    /// Look-ahead turning acceleration into a velocity setpoint (s).
    pub tau_s: f64,
    points: Vec<(f64, Vector3<f64>)>,
}

impl OlfatiSaber {
    /// Defaults scaled to the mission.
    pub fn new(m: Mission) -> Self {
        Self {
            d_m: (2.5 * m.d_min_separation_m).min(m.d_com_m / 1.2),
            d_obs_m: (1.5 * m.d_min_obstacle_m).min(m.d_scan_m / 1.2),
            c_beta: 2.0,
            c_gamma: 1.0,
            cruise_m_s: 0.8 * m.v_max_m_s,
            tau_s: 0.5,
            points: Vec::new(),
            m,
        }
    }

    fn one(&mut self, o: &Observation) -> Vector3<f64> {
        let r_a = sigma_norm(1.2 * self.d_m);
        let d_a = sigma_norm(self.d_m);
        let mut u = Vector3::zeros();
        for n in &o.neighbours {
            let z = n.rel_position_enu;
            let zs = sigma_norm(n.distance_m);
            let nij = z / (1.0 + EPS * n.distance_m * n.distance_m).sqrt();
            u += nij * (bump(zs / r_a, 0.2) * phi(zs - d_a));
            u += n.rel_velocity_enu * bump(zs / r_a, 0.2);
        }
        obstacle_points(&self.m, o, &mut self.points);
        let d_b = sigma_norm(self.d_obs_m);
        let mut ub = Vector3::zeros();
        for &(rho, dir) in &self.points {
            let z = dir * rho;
            let zs = sigma_norm(rho);
            let nik = z / (1.0 + EPS * rho * rho).sqrt();
            let phib = bump(zs / d_b, 0.9) * (sigma_1(zs - d_b) - 1.0);
            ub += nik * phib;
            // β-agent velocity: the drone's velocity projected on the obstacle's tangent.
            let p_hat = o.velocity_enu - dir * dir.dot(&o.velocity_enu);
            ub += (p_hat - o.velocity_enu) * bump(zs / d_b, 0.9);
        }
        u += ub * self.c_beta;
        let to_goal = o.goal_direction_enu * o.goal_distance_m;
        let pos_term = to_goal.map(sigma_1);
        let p_r = o.goal_direction_enu * self.cruise_m_s;
        u += (pos_term + (p_r - o.velocity_enu)) * self.c_gamma;
        let v = o.velocity_enu + u * self.tau_s + corridor_push(&self.m, o, 1.0, 1.0);
        clip_norm(v, self.m.v_max_m_s)
    }
}

impl Controller for OlfatiSaber {
    fn name(&self) -> &str {
        "olfati-saber"
    }
    fn act(&mut self, obs: &[Observation], actions: &mut [Action]) {
        for (o, a) in obs.iter().zip(actions.iter_mut()) {
            if o.active {
                a.velocity_enu = self.one(o);
            }
        }
    }
}
