//! `olfati-saber`: flocking with α-agents (neighbours), β-agents (obstacles) and a
//! γ-agent (the goal), Olfati-Saber 2006, "Flocking for multi-agent dynamic
//! systems: algorithms and theory" (IEEE TAC 51(3)), Algorithm 3.
//!
//! # Model
//! u_i = c₁^α Σ_j φ_α(‖q_j − q_i‖_σ) n_ij + c₂^α Σ_j a_ij (p_j − p_i)
//!     + c₁^β Σ_k φ_β(‖q̂_k − q_i‖_σ) n̂_ik + c₂^β Σ_k b_ik (p̂_k − p_i)
//!     − c₁^γ σ₁(q_i − q_r) − c₂^γ (p_i − p_r),
//! with the σ-norm ‖z‖_σ = (√(1 + ε‖z‖²) − 1)/ε (ε = 0.1), σ₁(z) = z/√(1 + ‖z‖²),
//! n_ij = (q_j − q_i)/√(1 + ε‖q_j − q_i‖²), the bump ρ_h(z) = 1 on [0, h),
//! ½[1 + cos(π (z − h)/(1 − h))] on [h, 1], 0 beyond (h = 0.2 for α, 0.9 for β),
//! φ(z) = ½[(a + b) σ₁(z + c) + (a − b)], a = b = 5, c = |a − b|/√(4ab),
//! φ_α(z) = ρ_h(z/r_α) φ(z − d_α), φ_β(z) = ρ_h(z/d_β)(σ₁(z − d_β) − 1),
//! a_ij = ρ_h(‖q_j − q_i‖_σ/r_α), b_ik = ρ_h(‖q̂_k − q_i‖_σ/d_β), r_α = ‖r‖_σ,
//! d_α = ‖d‖_σ, d_β = ‖d'‖_σ.
//!
//! - α-agents: the neighbours heard, desired distance d = 2.5 d_min^sep (capped at
//!   d_com/1.2), range r = 1.2 d;
//! - β-agents: the projection of the drone onto each perceived obstacle surface
//!   (the local minima of the range scan: q̂ = q + ρ·ray, the obstacle inflated by the
//!   airframe's collision radius, as the paper's agents are points) and onto the two lateral
//!   corridor walls (the paper's hyperplane obstacles), with the velocity projected
//!   on the surface's tangent plane, p̂ = (I − a aᵀ) p (the paper's wall formula; its
//!   sphere factor μ = R/(R + ρ) needs the obstacle radius, which rays do not give).
//!   d' = 0.6 d as in the paper's examples; the β range is d' (ρ_h(·/d_β) vanishes
//!   beyond it);
//! - γ-agent: the goal, moving towards the drone's goal at cruise speed
//!   (q_r = goal, p_r = v_cruise · goal direction);
//! - gains: c₂ = 2√c₁ for each kind (the paper's choice) and the paper's ordering
//!   c₁^γ < c₁^β: c₁^α = 3, c₁^β = 5, c₁^γ = 2 (tuned on seeds 1–3; c₁^α above c₁^γ
//!   because the bounded φ must hold a drone off its neighbours against the γ pull);
//!   v_cruise = 0.8 v_max.
//!
//! # Acceleration → velocity setpoint
//! u is the double integrator's acceleration. The airframe's velocity loop produces
//! a ≈ k_p (v_sp − v) (k_p its horizontal proportional gain), so the setpoint that
//! asks for u is v_sp = v + u/k_p, with ‖u‖ first clipped to the airframe's
//! acceleration bound; then ‖v_sp‖ ≤ v_max.
//!
//! # Adaptations (documented, not in the paper)
//! - altitude: the neighbour terms use true 3-D distances, but their vertical part is
//!   replaced by holding the altitude at which the drone was first seen (obstacles are
//!   full height; the rays are horizontal);
//! - the γ-agent's direction slides around perceived obstacles (`controllers::detour`),
//!   so that the drone does not stop head-on in the local minimum between γ
//!   attraction and β repulsion;
//! - the setpoint is slew- and turn-rate limited like the other baselines.

use nalgebra::Vector3;

use super::{
    clip_norm, clip_vertical_first, corridor_left, detour, guidance, obstacle_points, Action,
    Controller, Memory, Mission, TURN_MAX_RAD_S,
};
use crate::obs::Observation;

/// ε of the σ-norm.
pub const EPS: f64 = 0.1;
/// a of φ.
pub const A: f64 = 5.0;
/// b of φ.
pub const B: f64 = 5.0;
/// Bump parameter of the α terms.
pub const H_ALPHA: f64 = 0.2;
/// Bump parameter of the β terms.
pub const H_BETA: f64 = 0.9;

/// σ-norm of a vector of length `z`.
pub fn sigma_norm(z: f64) -> f64 {
    ((1.0 + EPS * z * z).sqrt() - 1.0) / EPS
}

/// σ₁ of a scalar: z/√(1 + z²).
pub fn sigma_1(z: f64) -> f64 {
    z / (1.0 + z * z).sqrt()
}

/// σ₁ of a vector: z/√(1 + ‖z‖²).
pub fn sigma_1_vec(z: &Vector3<f64>) -> Vector3<f64> {
    z / (1.0 + z.norm_squared()).sqrt()
}

/// Bump function ρ_h.
pub fn bump(z: f64, h: f64) -> f64 {
    if z < 0.0 {
        0.0
    } else if z < h {
        1.0
    } else if z <= 1.0 {
        0.5 * (1.0 + (std::f64::consts::PI * (z - h) / (1.0 - h)).cos())
    } else {
        0.0
    }
}

/// The uneven sigmoid φ.
pub fn phi(z: f64) -> f64 {
    let c = (A - B).abs() / (4.0 * A * B).sqrt();
    0.5 * ((A + B) * sigma_1(z + c) + (A - B))
}

/// The α action function φ_α(z) = ρ_h(z/r_α) φ(z − d_α) (σ-norm arguments).
pub fn phi_alpha(z: f64, r_alpha: f64, d_alpha: f64) -> f64 {
    bump(z / r_alpha, H_ALPHA) * phi(z - d_alpha)
}

/// The β action function φ_β(z) = ρ_h(z/d_β)(σ₁(z − d_β) − 1) (σ-norm arguments).
pub fn phi_beta(z: f64, d_beta: f64) -> f64 {
    bump(z / d_beta, H_BETA) * (sigma_1(z - d_beta) - 1.0)
}

/// c₁^α.
const C1_ALPHA: f64 = 3.0;
/// c₁^β.
const C1_BETA: f64 = 5.0;
/// c₁^γ.
const C1_GAMMA: f64 = 2.0;

/// Olfati-Saber α/β/γ flocking.
#[derive(Debug, Clone)]
pub struct OlfatiSaber {
    m: Mission,
    /// Desired inter-agent distance d (m).
    pub d_m: f64,
    /// Desired obstacle distance d' (m, from the drone's centre to the surface).
    pub d_obs_m: f64,
    /// c₁^α (position gain of the α terms).
    pub c1_alpha: f64,
    /// c₂^α (velocity-consensus gain, 1/s).
    pub c2_alpha: f64,
    /// c₁^β.
    pub c1_beta: f64,
    /// c₂^β (1/s).
    pub c2_beta: f64,
    /// c₁^γ.
    pub c1_gamma: f64,
    /// c₂^γ (1/s).
    pub c2_gamma: f64,
    /// Cruise speed of the γ-agent (m/s).
    pub cruise_m_s: f64,
    /// Acceleration → setpoint time constant τ = 1/k_p (s).
    pub tau_s: f64,
    /// Acceleration bound (m/s²).
    pub u_max_m_s2: f64,
    /// Detour: obstacle surfaces nearer than this bend the γ direction (m).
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

impl OlfatiSaber {
    /// Defaults scaled to the mission (see the module docs).
    pub fn new(m: Mission) -> Self {
        let d = (2.5 * m.d_min_separation_m).min(m.d_com_m / 1.2);
        Self {
            d_m: d,
            d_obs_m: (0.6 * d).max(m.d_min_obstacle_m),
            c1_alpha: C1_ALPHA,
            c2_alpha: 2.0 * C1_ALPHA.sqrt(),
            c1_beta: C1_BETA,
            c2_beta: 2.0 * C1_BETA.sqrt(),
            c1_gamma: C1_GAMMA,
            c2_gamma: 2.0 * C1_GAMMA.sqrt(),
            cruise_m_s: 0.8 * m.v_max_m_s,
            tau_s: 1.0 / m.velocity_gain_1_s,
            u_max_m_s2: m.accel_max_m_s2,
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

    /// The control input u_i (m/s², horizontal).
    fn input(&mut self, o: &Observation) -> Vector3<f64> {
        let flat = |v: Vector3<f64>| Vector3::new(v.x, v.y, 0.0);
        let p_i = flat(o.velocity_enu);
        let r_a = sigma_norm(1.2 * self.d_m);
        let d_a = sigma_norm(self.d_m);
        let (c1a, c2a) = (self.c1_alpha, self.c2_alpha);
        let mut u = Vector3::zeros();
        for n in &o.neighbours {
            let zs = sigma_norm(n.distance_m);
            let nij = n.rel_position_enu / (1.0 + EPS * n.distance_m * n.distance_m).sqrt();
            u += flat(nij) * (c1a * phi_alpha(zs, r_a, d_a));
            u += flat(n.rel_velocity_enu) * (c2a * bump(zs / r_a, H_ALPHA));
        }
        // β-agents: obstacle points and the lateral corridor walls, as (surface
        // distance, unit direction from the drone to the surface).
        obstacle_points(&self.m, o, &mut self.points);
        let d_b = sigma_norm(self.d_obs_m);
        let (c1b, c2b) = (self.c1_beta, self.c2_beta);
        let beta = |rho: f64, dir: Vector3<f64>| -> Vector3<f64> {
            let zs = sigma_norm(rho);
            if zs >= d_b {
                return Vector3::zeros();
            }
            let nik = dir * (rho / (1.0 + EPS * rho * rho).sqrt());
            let p_hat = p_i - dir * dir.dot(&p_i);
            nik * (c1b * phi_beta(zs, d_b)) + (p_hat - p_i) * (c2b * bump(zs / d_b, H_BETA))
        };
        let mut ub = Vector3::zeros();
        let body = self.m.body_radius_m;
        for &(rho, dir) in &self.points {
            ub += beta((rho - body).max(0.0), dir);
        }
        if self.m.corridor {
            let left = corridor_left(&self.m, o);
            let lat = o.corridor_lateral_m;
            ub += beta(self.m.half_width_m - lat, left);
            ub += beta(self.m.half_width_m + lat, -left);
        }
        u += ub;
        // γ-agent.
        let goal = guidance(&self.m, o);
        let e = detour(
            &self.m,
            o,
            &self.points,
            goal,
            self.detour_range_m,
            self.detour_near_m,
        );
        let (c1g, c2g) = (self.c1_gamma, self.c2_gamma);
        let to_goal = flat(o.goal_direction_enu * o.goal_distance_m);
        let pull = sigma_1_vec(&to_goal).norm();
        u += e * (c1g * pull) + (e * self.cruise_m_s - p_i) * c2g;
        u
    }

    fn one(&mut self, o: &Observation) -> Vector3<f64> {
        let u = clip_norm(self.input(o), self.u_max_m_s2);
        let mut v = Vector3::new(o.velocity_enu.x, o.velocity_enu.y, 0.0) + u * self.tau_s;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controllers::testutil::*;

    #[test]
    fn common_behaviour_holds() {
        common_behaviour(|m| Box::new(OlfatiSaber::new(m)));
    }

    #[test]
    fn sigma_norm_bump_and_phi_match_hand_values() {
        // ‖2‖_σ = (√(1 + 0.1·4) − 1)/0.1 = (√1.4 − 1)·10.
        assert!((sigma_norm(2.0) - (1.4f64.sqrt() - 1.0) * 10.0).abs() < 1e-12);
        assert!((sigma_norm(2.0) - 1.832_159_566).abs() < 1e-9);
        assert_eq!(sigma_norm(0.0), 0.0);
        // Bump: 1 below h, ½ half-way through [h, 1], 0 beyond 1.
        assert_eq!(bump(0.1, 0.2), 1.0);
        assert!((bump(0.6, 0.2) - 0.5).abs() < 1e-12);
        assert!((bump(0.95, 0.9) - 0.5).abs() < 1e-12);
        assert_eq!(bump(1.0, 0.2), 0.0);
        assert_eq!(bump(1.5, 0.2), 0.0);
        // φ with a = b = 5: c = 0, φ(0) = 0, φ(1) = 5/√2, odd, bounded by ±5.
        assert!(phi(0.0).abs() < 1e-12);
        assert!((phi(1.0) - 5.0 / 2f64.sqrt()).abs() < 1e-12);
        assert!((phi(-1.0) + phi(1.0)).abs() < 1e-12);
        assert!(phi(1e6) < 5.0 && phi(1e6) > 4.999);
        // φ_α vanishes at the desired distance and beyond the range; repulsive inside.
        let (r_a, d_a) = (sigma_norm(3.0), sigma_norm(2.5));
        assert!(phi_alpha(d_a, r_a, d_a).abs() < 1e-12);
        assert_eq!(phi_alpha(1.01 * r_a, r_a, d_a), 0.0);
        assert!(phi_alpha(0.5 * d_a, r_a, d_a) < 0.0);
        // φ_β: σ₁(−d_β/2) − 1 at half the range (bump = 1), 0 at the range.
        let d_b = sigma_norm(1.5);
        let want = -0.5 * d_b / (1.0 + 0.25 * d_b * d_b).sqrt() - 1.0;
        assert!((phi_beta(0.5 * d_b, d_b) - want).abs() < 1e-12);
        assert_eq!(phi_beta(d_b, d_b), 0.0);
        // σ₁ of a vector keeps the direction, norm ‖z‖/√(1 + ‖z‖²).
        let z = Vector3::new(3.0, 4.0, 0.0);
        assert!((sigma_1_vec(&z).norm() - 5.0 / 26f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn velocity_setpoint_asks_the_airframe_for_u() {
        let m = mission();
        let c = OlfatiSaber::new(m);
        // τ = 1/k_p: the velocity loop's a = k_p (v_sp − v) then equals u.
        assert!((c.tau_s * m.velocity_gain_1_s - 1.0).abs() < 1e-12);
        assert!((c.d_m - 2.5).abs() < 1e-12 && (c.d_obs_m - 1.5).abs() < 1e-12);
    }
}
