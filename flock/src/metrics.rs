//! Events and metrics: one definition, used by the trainer, the sim-server and
//! every report (DESIGN.md §6).
//!
//! Per-agent rates (the thesis' figures):
//! - `success_rate` = agents that came within d_max^g of the goal before the timeout / agents;
//! - `collision_rate` = agents with ≥ 1 collision (obstacle, drone, ground, ceiling) / agents;
//! - `deconfliction_rate` = agents with ≥ 1 loss of separation (true distance to another
//!   flying drone < d_min^sep) / agents.
//!
//! Per-step rates beside them: collisions per agent-step and agent-steps in loss of
//! separation per agent-step. Flock quality: `min_separation_m` (smallest
//! nearest-neighbour distance of the episode), `mean_separation_m` (mean
//! nearest-neighbour distance over agent-steps, neighbours within d_com),
//! `order_parameter` (mean over ticks of |Σv| / Σ|v| over flying drones),
//! `corridor_conformance` (share of agent-steps inside the corridor),
//! `corridor_exits_per_agent` (corridor exits, counted at onset, per agent),
//! `mean_time_to_goal_s` (over arrived agents) and `path_efficiency` (straight
//! distance start → arrival point / flown distance, over arrived agents).
//! All distances are ground truth, not what the drones observe.

use nalgebra::Vector3;
use serde::Serialize;

/// What happened.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case", tag = "kind", content = "other")]
pub enum EventKind {
    /// Reached the goal region.
    Arrival,
    /// Hit an obstacle.
    CollisionObstacle,
    /// Hit another drone (its id).
    CollisionDrone(usize),
    /// Hit the ground.
    CollisionGround,
    /// Hit the ceiling.
    CollisionCeiling,
    /// Came closer than d_min^sep to another drone (its id); logged at onset.
    LossOfSeparation(usize),
    /// Left the corridor (onset).
    CorridorExit,
    /// Came back inside the corridor after a [`EventKind::CorridorExit`].
    CorridorReentry,
    /// Still flying at the timeout.
    Timeout,
    /// Runtime only (sim-server, bridge): the drone's agent went silent and the
    /// drone holds position.
    Failsafe,
    /// Runtime only: a silent agent came back and took over again.
    AgentRejoined,
}

impl EventKind {
    /// Short name for CSV and plots.
    pub fn name(&self) -> &'static str {
        match self {
            EventKind::Arrival => "arrival",
            EventKind::CollisionObstacle => "collision_obstacle",
            EventKind::CollisionDrone(_) => "collision_drone",
            EventKind::CollisionGround => "collision_ground",
            EventKind::CollisionCeiling => "collision_ceiling",
            EventKind::LossOfSeparation(_) => "loss_of_separation",
            EventKind::CorridorExit => "corridor_exit",
            EventKind::CorridorReentry => "corridor_reentry",
            EventKind::Timeout => "timeout",
            EventKind::Failsafe => "failsafe",
            EventKind::AgentRejoined => "agent_rejoined",
        }
    }

    /// The other drone involved, if any.
    pub fn other(&self) -> Option<usize> {
        match *self {
            EventKind::CollisionDrone(j) | EventKind::LossOfSeparation(j) => Some(j),
            _ => None,
        }
    }

    /// Whether this is a collision.
    pub fn is_collision(&self) -> bool {
        matches!(
            self,
            EventKind::CollisionObstacle
                | EventKind::CollisionDrone(_)
                | EventKind::CollisionGround
                | EventKind::CollisionCeiling
        )
    }
}

/// One event.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Event {
    /// Control tick at which it was detected.
    pub tick: u64,
    /// Drone id.
    pub agent: usize,
    /// What.
    pub kind: EventKind,
    /// Where (ENU, m).
    pub position_enu: [f64; 3],
}

/// Per-agent record of an episode.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AgentRecord {
    /// Tick of arrival.
    pub arrived_tick: Option<u64>,
    /// Its collision, if it had one (it stops flying at the first): one of the four
    /// `Collision*` kinds.
    pub collision: Option<EventKind>,
    /// Had at least one loss of separation.
    pub lost_separation: bool,
    /// Currently in loss of separation (for onset detection).
    pub in_los: bool,
    /// Currently outside the corridor (for onset detection).
    pub outside_corridor: bool,
    /// Corridor exits (onsets of being outside).
    pub corridor_exits: u32,
    /// Flown distance (m).
    pub path_length_m: f64,
    /// Start position.
    pub start_enu: [f64; 3],
    /// Arrival position.
    pub arrival_enu: [f64; 3],
}

/// Running sums over an episode; [`EpisodeStats::finish`] turns them into metrics.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EpisodeStats {
    /// One record per agent.
    pub agents: Vec<AgentRecord>,
    /// Flying agent-steps.
    pub agent_steps: u64,
    /// Collision events.
    pub collision_events: u64,
    /// Agent-steps in loss of separation.
    pub los_agent_steps: u64,
    /// Agent-steps inside the corridor.
    pub inside_corridor_steps: u64,
    /// Sum of nearest-neighbour distances and their count.
    pub nn_sum_m: f64,
    /// Count for `nn_sum_m`.
    pub nn_count: u64,
    /// Smallest nearest-neighbour distance seen.
    pub min_separation_m: f64,
    /// Smallest clearance seen between a flying drone's body (its collision radius) and
    /// an obstacle's surface, within the scan range (negative: a collision).
    pub min_obstacle_clearance_m: f64,
    /// Sum of the order parameter over ticks with ≥ 2 flying drones, and their count.
    pub order_sum: f64,
    /// Count for `order_sum`.
    pub order_count: u64,
    /// Sum of total rewards over agents and ticks.
    pub return_sum: f64,
}

impl EpisodeStats {
    /// Fresh statistics for drones starting at `starts`.
    pub fn new(starts: &[Vector3<f64>]) -> Self {
        Self {
            agents: starts
                .iter()
                .map(|p| AgentRecord {
                    start_enu: [p.x, p.y, p.z],
                    ..AgentRecord::default()
                })
                .collect(),
            min_separation_m: f64::INFINITY,
            min_obstacle_clearance_m: f64::INFINITY,
            ..Self::default()
        }
    }

    /// Order parameter of a set of velocities: |Σv| / Σ|v| (None if all are still).
    pub fn order_parameter<'a>(velocities: impl Iterator<Item = &'a Vector3<f64>>) -> Option<f64> {
        let mut sum = Vector3::zeros();
        let mut norms = 0.0;
        let mut n = 0;
        for v in velocities {
            sum += v;
            norms += v.norm();
            n += 1;
        }
        (n >= 2 && norms > 1e-9).then(|| sum.norm() / norms)
    }

    /// The episode's metrics; `control_dt_s` converts ticks to seconds.
    pub fn finish(&self, control_dt_s: f64, ticks: u64) -> EpisodeMetrics {
        let n = self.agents.len().max(1) as f64;
        let arrived: Vec<&AgentRecord> = self
            .agents
            .iter()
            .filter(|a| a.arrived_tick.is_some())
            .collect();
        let share = |hit: fn(Option<EventKind>) -> bool| {
            self.agents.iter().filter(|a| hit(a.collision)).count() as f64 / n
        };
        let ratio = |num: u64, den: u64| {
            if den == 0 {
                0.0
            } else {
                num as f64 / den as f64
            }
        };
        let mean_time = (!arrived.is_empty()).then(|| {
            arrived
                .iter()
                .filter_map(|a| a.arrived_tick)
                .map(|t| t as f64 * control_dt_s)
                .sum::<f64>()
                / arrived.len() as f64
        });
        let eff: Vec<f64> = arrived
            .iter()
            .filter(|a| a.path_length_m > 1e-9)
            .map(|a| {
                (Vector3::from(a.arrival_enu) - Vector3::from(a.start_enu)).norm() / a.path_length_m
            })
            .collect();
        EpisodeMetrics {
            success_rate: arrived.len() as f64 / n,
            collision_rate: share(|c| c.is_some()),
            collision_obstacle_rate: share(|c| c == Some(EventKind::CollisionObstacle)),
            collision_drone_rate: share(|c| matches!(c, Some(EventKind::CollisionDrone(_)))),
            deconfliction_rate: self.agents.iter().filter(|a| a.lost_separation).count() as f64 / n,
            collision_step_rate: ratio(self.collision_events, self.agent_steps),
            deconfliction_step_rate: ratio(self.los_agent_steps, self.agent_steps),
            min_separation_m: self
                .min_separation_m
                .is_finite()
                .then_some(self.min_separation_m),
            min_obstacle_clearance_m: self
                .min_obstacle_clearance_m
                .is_finite()
                .then_some(self.min_obstacle_clearance_m),
            mean_separation_m: (self.nn_count > 0).then(|| self.nn_sum_m / self.nn_count as f64),
            order_parameter: (self.order_count > 0)
                .then(|| self.order_sum / self.order_count as f64),
            corridor_conformance: ratio(self.inside_corridor_steps, self.agent_steps),
            corridor_exits_per_agent: self
                .agents
                .iter()
                .map(|a| f64::from(a.corridor_exits))
                .sum::<f64>()
                / n,
            mean_time_to_goal_s: mean_time,
            path_efficiency: (!eff.is_empty()).then(|| eff.iter().sum::<f64>() / eff.len() as f64),
            mean_return: self.return_sum / n,
            agents: self.agents.len(),
            agent_steps: self.agent_steps,
            ticks,
        }
    }
}

/// Metrics of one episode. `None` where undefined (no arrivals, no neighbours).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EpisodeMetrics {
    /// Share of agents that arrived.
    pub success_rate: f64,
    /// Share of agents with ≥ 1 collision.
    pub collision_rate: f64,
    /// Share of agents whose collision was with an obstacle (part of `collision_rate`).
    pub collision_obstacle_rate: f64,
    /// Share of agents whose collision was with another drone (part of
    /// `collision_rate`; both drones of a pair count).
    pub collision_drone_rate: f64,
    /// Share of agents with ≥ 1 loss of separation.
    pub deconfliction_rate: f64,
    /// Collisions per flying agent-step.
    pub collision_step_rate: f64,
    /// Agent-steps in loss of separation per flying agent-step.
    pub deconfliction_step_rate: f64,
    /// Smallest nearest-neighbour distance (m).
    pub min_separation_m: Option<f64>,
    /// Smallest clearance between a drone's body and an obstacle (m; `None` if no
    /// obstacle came within the scan range).
    pub min_obstacle_clearance_m: Option<f64>,
    /// Mean nearest-neighbour distance (m).
    pub mean_separation_m: Option<f64>,
    /// Mean order parameter.
    pub order_parameter: Option<f64>,
    /// Share of flying agent-steps inside the corridor.
    pub corridor_conformance: f64,
    /// Corridor exits per agent (each exit counted at its onset).
    pub corridor_exits_per_agent: f64,
    /// Mean arrival time of arrived agents (s).
    pub mean_time_to_goal_s: Option<f64>,
    /// Mean path efficiency of arrived agents.
    pub path_efficiency: Option<f64>,
    /// Mean per-agent return (sum of total rewards).
    pub mean_return: f64,
    /// Swarm size.
    pub agents: usize,
    /// Flying agent-steps (the denominator of the per-step rates and of the corridor
    /// conformance).
    pub agent_steps: u64,
    /// Episode length in control ticks.
    pub ticks: u64,
}

/// Two-sided 95 % normal quantile.
pub const Z95: f64 = 1.959_963_984_540_054;

/// Wilson score interval (Wilson 1927) of `k` successes in `n` trials at normal
/// quantile `z`; `n` may be fractional (an effective sample size). Unlike the normal
/// approximation it never leaves [0, 1] and gives a real upper bound at k = 0
/// (z² / (n + z²)). `(0, 1)` when `n` is 0.
pub fn wilson(k: f64, n: f64, z: f64) -> (f64, f64) {
    if n <= 0.0 {
        return (0.0, 1.0);
    }
    let p = (k / n).clamp(0.0, 1.0);
    let z2 = z * z;
    let den = 1.0 + z2 / n;
    let centre = (p + z2 / (2.0 * n)) / den;
    let half = z * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt() / den;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// A rate over episodes with its 95 % interval.
///
/// The trials of one episode (its drones, its agent-steps) are correlated: drones fly
/// as a flock, and one bad obstacle field fails several. So the episode is the unit:
/// the rate is pooled (Σ events / Σ trials), its variance is the between-episode
/// (cluster) variance of that ratio, and the Wilson interval uses the effective sample
/// size n / deff, with the design effect deff = cluster variance / binomial variance
/// (Kish 1965), at least 1. With no events at all (or all trials events) the cluster
/// variance says nothing and deff is 1, so a zero count prints the Wilson upper bound
/// of the trials seen, not "± 0".
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RateCi {
    /// Σ events / Σ trials (0 with no trials).
    pub rate: f64,
    /// Lower end of the 95 % interval.
    pub lo: f64,
    /// Upper end of the 95 % interval.
    pub hi: f64,
    /// Events counted.
    pub events: u64,
    /// Trials counted.
    pub trials: u64,
    /// Design effect used (≥ 1).
    pub design_effect: f64,
}

impl RateCi {
    /// From (events, trials) per episode.
    pub fn clustered(episodes: &[(u64, u64)]) -> RateCi {
        let k: u64 = episodes.iter().map(|e| e.0).sum();
        let n: u64 = episodes.iter().map(|e| e.1).sum();
        if n == 0 {
            return RateCi {
                rate: 0.0,
                lo: 0.0,
                hi: 1.0,
                events: 0,
                trials: 0,
                design_effect: 1.0,
            };
        }
        let (kf, nf) = (k as f64, n as f64);
        let p = kf / nf;
        let m = episodes.len() as f64;
        let binomial = p * (1.0 - p) / nf;
        let mut deff = 1.0;
        if episodes.len() > 1 && binomial > 0.0 {
            // Variance of the ratio estimator Σk / Σn over m clusters.
            let ss: f64 = episodes
                .iter()
                .map(|&(ke, ne)| (ke as f64 - p * ne as f64).powi(2))
                .sum();
            let cluster = m / (m - 1.0) * ss / (nf * nf);
            deff = (cluster / binomial).max(1.0);
        }
        let n_eff = nf / deff;
        let (lo, hi) = wilson(p * n_eff, n_eff, Z95);
        RateCi {
            rate: p,
            lo,
            hi,
            events: k,
            trials: n,
            design_effect: deff,
        }
    }

    /// `0.987 [0.962, 0.996]`.
    pub fn show(&self) -> String {
        format!("{:.3} [{:.3}, {:.3}]", self.rate, self.lo, self.hi)
    }
}

/// Interquartile mean: the mean of the middle half of `xs` (a trimmed mean cutting
/// ⌊n/4⌋ values at each end, as rliable's IQM and `scipy.stats.trim_mean(xs, 0.25)`);
/// None if empty. Robust across training seeds, unlike the best seed or the mean.
pub fn iqm(xs: &[f64]) -> Option<f64> {
    if xs.is_empty() {
        return None;
    }
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let cut = v.len() / 4;
    let mid = &v[cut..v.len() - cut];
    Some(mid.iter().sum::<f64>() / mid.len() as f64)
}

/// Metrics over many episodes: pooled rates with 95 % intervals ([`RateCi`]) and
/// means of the other metrics (over episodes where defined).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// Arrived agents / agents, with its interval.
    pub success: RateCi,
    /// Agents with ≥ 1 collision / agents.
    pub collision: RateCi,
    /// Agents whose collision was with an obstacle / agents.
    pub collision_obstacle: RateCi,
    /// Agents whose collision was with another drone / agents.
    pub collision_drone: RateCi,
    /// Agents with ≥ 1 loss of separation / agents.
    pub deconfliction: RateCi,
    /// Agent-steps inside the corridor / agent-steps.
    pub corridor: RateCi,
    /// `success.rate`.
    pub success_rate: f64,
    /// `collision.rate`.
    pub collision_rate: f64,
    /// `deconfliction.rate`.
    pub deconfliction_rate: f64,
    /// Mean per-step collision rate.
    pub collision_step_rate: f64,
    /// Mean per-step deconfliction rate.
    pub deconfliction_step_rate: f64,
    /// Mean of the episodes' minimum separations (m).
    pub min_separation_m: Option<f64>,
    /// The smallest obstacle clearance of any episode (m): the worst case, the margin
    /// the run had left.
    pub min_obstacle_clearance_m: Option<f64>,
    /// Mean nearest-neighbour separation (m).
    pub mean_separation_m: Option<f64>,
    /// Mean order parameter.
    pub order_parameter: Option<f64>,
    /// `corridor.rate`.
    pub corridor_conformance: f64,
    /// Mean corridor exits per agent.
    pub corridor_exits_per_agent: f64,
    /// Mean time to goal (s).
    pub mean_time_to_goal_s: Option<f64>,
    /// Mean path efficiency.
    pub path_efficiency: Option<f64>,
    /// Mean per-agent return.
    pub mean_return: f64,
    /// Number of episodes.
    pub episodes: usize,
}

impl Summary {
    /// Aggregates episode metrics (at least one).
    pub fn of(eps: &[EpisodeMetrics]) -> Summary {
        let mean = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
        let opt = |f: fn(&EpisodeMetrics) -> Option<f64>| -> Option<f64> {
            let v: Vec<f64> = eps.iter().filter_map(f).collect();
            mean(&v)
        };
        let m = |f: fn(&EpisodeMetrics) -> f64| {
            let v: Vec<f64> = eps.iter().map(f).collect();
            mean(&v).unwrap_or(0.0)
        };
        // Per-agent rates are k / agents exactly; k is recovered by rounding.
        let per_agent = |f: fn(&EpisodeMetrics) -> f64| {
            let v: Vec<(u64, u64)> = eps
                .iter()
                .map(|e| ((f(e) * e.agents as f64).round() as u64, e.agents as u64))
                .collect();
            RateCi::clustered(&v)
        };
        let success = per_agent(|e| e.success_rate);
        let collision = per_agent(|e| e.collision_rate);
        let collision_obstacle = per_agent(|e| e.collision_obstacle_rate);
        let collision_drone = per_agent(|e| e.collision_drone_rate);
        let deconfliction = per_agent(|e| e.deconfliction_rate);
        let corridor = RateCi::clustered(
            &eps.iter()
                .map(|e| {
                    let n = e.agent_steps;
                    ((e.corridor_conformance * n as f64).round() as u64, n)
                })
                .collect::<Vec<_>>(),
        );
        Summary {
            success_rate: success.rate,
            collision_rate: collision.rate,
            deconfliction_rate: deconfliction.rate,
            corridor_conformance: corridor.rate,
            success,
            collision,
            collision_obstacle,
            collision_drone,
            deconfliction,
            corridor,
            collision_step_rate: m(|e| e.collision_step_rate),
            deconfliction_step_rate: m(|e| e.deconfliction_step_rate),
            min_separation_m: opt(|e| e.min_separation_m),
            min_obstacle_clearance_m: eps
                .iter()
                .filter_map(|e| e.min_obstacle_clearance_m)
                .reduce(f64::min),
            mean_separation_m: opt(|e| e.mean_separation_m),
            order_parameter: opt(|e| e.order_parameter),
            corridor_exits_per_agent: m(|e| e.corridor_exits_per_agent),
            mean_time_to_goal_s: opt(|e| e.mean_time_to_goal_s),
            path_efficiency: opt(|e| e.path_efficiency),
            mean_return: m(|e| e.mean_return),
            episodes: eps.len(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A scripted 4-agent episode: agent 0 arrives at tick 100 after flying 20 m from
    /// (0,0,5) to (16,0,5) [straight 16 m]; agent 1 arrives at tick 200 with a straight
    /// path; agent 2 collides; agent 3 loses separation once and times out.
    #[test]
    fn scripted_episode_metrics_match_hand_computation() {
        let starts = [
            Vector3::new(0.0, 0.0, 5.0),
            Vector3::new(0.0, 2.0, 5.0),
            Vector3::new(0.0, 4.0, 5.0),
            Vector3::new(0.0, 6.0, 5.0),
        ];
        let mut s = EpisodeStats::new(&starts);
        s.agents[0].arrived_tick = Some(100);
        s.agents[0].path_length_m = 20.0;
        s.agents[0].arrival_enu = [16.0, 0.0, 5.0];
        s.agents[1].arrived_tick = Some(200);
        s.agents[1].path_length_m = 10.0;
        s.agents[1].arrival_enu = [10.0, 2.0, 5.0];
        s.agents[2].collision = Some(EventKind::CollisionObstacle);
        s.collision_events = 1;
        s.agents[3].lost_separation = true;
        s.agents[1].corridor_exits = 2;
        s.agents[3].corridor_exits = 1;
        s.agent_steps = 1000;
        s.los_agent_steps = 5;
        s.inside_corridor_steps = 900;
        s.nn_sum_m = 2500.0;
        s.nn_count = 1000;
        s.min_separation_m = 0.8;
        s.order_sum = 180.0;
        s.order_count = 200;
        let m = s.finish(0.02, 300);
        assert_eq!(m.success_rate, 0.5);
        assert_eq!(m.collision_rate, 0.25);
        assert_eq!(m.collision_obstacle_rate, 0.25);
        assert_eq!(m.collision_drone_rate, 0.0);
        assert_eq!(m.deconfliction_rate, 0.25);
        assert_eq!(m.collision_step_rate, 0.001);
        assert_eq!(m.deconfliction_step_rate, 0.005);
        assert_eq!(m.corridor_conformance, 0.9);
        // (0 + 2 + 0 + 1) exits / 4 agents
        assert_eq!(m.corridor_exits_per_agent, 0.75);
        assert_eq!(m.mean_separation_m, Some(2.5));
        assert_eq!(m.min_separation_m, Some(0.8));
        assert_eq!(m.order_parameter, Some(0.9));
        // (100·0.02 + 200·0.02) / 2 = 3 s
        assert!((m.mean_time_to_goal_s.unwrap_or(0.0) - 3.0).abs() < 1e-12);
        // (16/20 + 10/10) / 2 = 0.9
        assert!((m.path_efficiency.unwrap_or(0.0) - 0.9).abs() < 1e-12);
    }

    #[test]
    fn undefined_metrics_are_none_not_zero() {
        let s = EpisodeStats::new(&[Vector3::zeros()]);
        let m = s.finish(0.02, 10);
        assert_eq!(m.mean_time_to_goal_s, None);
        assert_eq!(m.path_efficiency, None);
        assert_eq!(m.min_separation_m, None);
        assert_eq!(m.success_rate, 0.0);
    }

    #[test]
    fn order_parameter_closed_form() {
        let v = [Vector3::new(1.0, 0.0, 0.0), Vector3::new(0.0, 1.0, 0.0)];
        let op = EpisodeStats::order_parameter(v.iter()).unwrap_or(0.0);
        assert!((op - 2f64.sqrt() / 2.0).abs() < 1e-12);
        let v = [Vector3::new(1.0, 0.0, 0.0), Vector3::new(-1.0, 0.0, 0.0)];
        assert!(EpisodeStats::order_parameter(v.iter()).unwrap_or(1.0).abs() < 1e-12);
        assert_eq!(
            EpisodeStats::order_parameter([Vector3::new(1.0, 0.0, 0.0)].iter()),
            None
        );
    }

    /// The summary's obstacle clearance is the worst episode's; episodes that saw no
    /// obstacle do not count.
    #[test]
    fn summary_clearance_is_the_worst_episode() {
        let mut eps = [episode(1.0, 5), episode(1.0, 5), episode(1.0, 5)];
        assert_eq!(Summary::of(&eps).min_obstacle_clearance_m, None);
        eps[0].min_obstacle_clearance_m = Some(0.4);
        eps[2].min_obstacle_clearance_m = Some(0.25);
        assert_eq!(Summary::of(&eps).min_obstacle_clearance_m, Some(0.25));
    }

    fn episode(success: f64, agents: usize) -> EpisodeMetrics {
        EpisodeMetrics {
            success_rate: success,
            collision_rate: 0.0,
            collision_obstacle_rate: 0.0,
            collision_drone_rate: 0.0,
            deconfliction_rate: 0.0,
            collision_step_rate: 0.0,
            deconfliction_step_rate: 0.0,
            min_separation_m: None,
            min_obstacle_clearance_m: None,
            mean_separation_m: Some(2.0),
            order_parameter: None,
            corridor_conformance: 1.0,
            corridor_exits_per_agent: 0.5,
            mean_time_to_goal_s: None,
            path_efficiency: None,
            mean_return: 0.0,
            agents,
            agent_steps: 100,
            ticks: 1,
        }
    }

    #[test]
    fn wilson_matches_hand_computed_bounds() {
        // k = 0 of 10: upper bound z² / (n + z²) = 3.8415 / 13.8415.
        let (lo, hi) = wilson(0.0, 10.0, Z95);
        assert_eq!(lo, 0.0);
        assert!((hi - 0.277_533).abs() < 1e-5, "{hi}");
        // 5 of 10: the textbook [0.2366, 0.7634].
        let (lo, hi) = wilson(5.0, 10.0, Z95);
        assert!((lo - 0.236_593).abs() < 1e-5 && (hi - 0.763_407).abs() < 1e-5);
        // 10 of 10 mirrors 0 of 10.
        let (lo, hi) = wilson(10.0, 10.0, Z95);
        assert!((lo - (1.0 - 0.277_533)).abs() < 1e-5 && (hi - 1.0).abs() < 1e-12);
        assert_eq!(wilson(0.0, 0.0, Z95), (0.0, 1.0));
    }

    #[test]
    fn clustered_rates_widen_with_between_episode_spread() {
        // Equal episodes: no spread beyond the binomial, deff = 1, plain Wilson.
        let even = RateCi::clustered(&[(2, 4), (2, 4)]);
        assert_eq!((even.rate, even.events, even.trials), (0.5, 4, 8));
        assert_eq!(even.design_effect, 1.0);
        let (lo, hi) = wilson(4.0, 8.0, Z95);
        assert_eq!((even.lo, even.hi), (lo, hi));
        // All-or-nothing episodes: Σ(k − p n)² = 4 + 4 = 8, cluster variance
        // 2/1 · 8 / 64 = 0.25, binomial 0.25 / 8: deff = 8, n_eff = 1:
        // centre 0.5, half 1.96 · √(0.25 + 0.9604) / 4.8415 = 0.44539.
        let split = RateCi::clustered(&[(0, 4), (4, 4)]);
        assert!((split.design_effect - 8.0).abs() < 1e-12);
        assert!((split.lo - 0.054_61).abs() < 1e-4, "{}", split.lo);
        assert!((split.hi - 0.945_39).abs() < 1e-4, "{}", split.hi);
        // Zero events in 100 episodes of 50 drones: an upper bound, never ± 0.
        let zero = RateCi::clustered(&vec![(0, 50); 100]);
        assert_eq!((zero.rate, zero.lo, zero.design_effect), (0.0, 0.0, 1.0));
        assert!((zero.hi - Z95 * Z95 / (5000.0 + Z95 * Z95)).abs() < 1e-12);
        assert!(
            zero.show().starts_with("0.000 [0.000, 0.001]"),
            "{}",
            zero.show()
        );
    }

    #[test]
    fn iqm_is_the_mean_of_the_middle_half() {
        assert_eq!(iqm(&[4.0, 1.0, 3.0, 2.0]), Some(2.5));
        assert_eq!(iqm(&[8.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]), Some(4.5));
        // Fewer than 4 values: nothing is cut.
        assert_eq!(iqm(&[1.0, 2.0, 6.0]), Some(3.0));
        // 5 values cut 1 at each end.
        assert_eq!(iqm(&[100.0, 0.0, 1.0, 2.0, 3.0]), Some(2.0));
        assert_eq!(iqm(&[]), None);
    }

    #[test]
    fn summary_pools_rates_and_means_the_rest() {
        let s = Summary::of(&[
            episode(1.0, 4),
            episode(0.5, 4),
            episode(0.75, 4),
            episode(0.75, 4),
        ]);
        assert_eq!(s.success_rate, 0.75);
        assert_eq!((s.success.events, s.success.trials), (12, 16));
        assert!(s.success.lo < 0.75 && s.success.hi > 0.75 && s.success.hi <= 1.0);
        assert_eq!(s.corridor_conformance, 1.0);
        assert_eq!(s.corridor.trials, 400);
        assert_eq!(s.corridor_exits_per_agent, 0.5);
        assert_eq!(s.mean_separation_m, Some(2.0));
        assert_eq!(s.min_separation_m, None);
        // Different swarm sizes: pooled over agents, not a mean of episode rates.
        let s = Summary::of(&[episode(1.0, 2), episode(0.0, 6)]);
        assert_eq!(s.success_rate, 0.25);
    }
}
