//! Rollouts: complete episodes of several environments, stepped in parallel on
//! the trainer's own thread pool, with one batched inference per decision for all
//! flying drones of all environments ([`policy::plain::RolloutNet`]).
//!
//! Every drone is an agent with the shared policy. A drone's trajectory ends when
//! it arrives or collides (terminal: it leaves the world, no bootstrap) or when
//! its environment times out (truncated: bootstrapped with V of its last
//! observation). A decision is held for `action_repeat` control ticks and its
//! reward is the sum of the per-tick rewards; the setpoint flown is the sampled
//! action low-pass filtered with `action_smoothing`, exactly as
//! `policy::PolicyController` does with the mean. Each update collects whole episodes,
//! so no environment state crosses an update (which makes `--resume` exact).
//!
//! # Episodes are independent
//! An episode's experience ([`Experience`]) is a function of the frozen policy
//! ([`Frozen`]) and its [`EpisodeSpec`] alone: its world seed, and an action-sampling
//! stream of its own (`sample_seed`); the plain-number inference gives a row the same
//! bits whatever else shares its batch. So [`run_episodes`] may run an update's episodes
//! all together (in-process training) or in shares on other machines
//! (`trainer worker`), and [`assemble`] turns the experiences, in episode order, into
//! the same [`Batch`] bit for bit: samples ordered by decision, then episode, then drone,
//! as one in-process rollout makes them.

use std::sync::Arc;
use std::time::Instant;

use flock::env::{Env, Status};
use flock::metrics::{EpisodeMetrics, EventKind};
use flock::obs::ObsLayout;
use flock::rng::Rng;
use flock::scenario::Scenario;
use policy::gaussian;
use policy::net::ActorCritic;
use policy::norm::RunningMeanStd;
use policy::plain::RolloutNet;

use super::common::{step_all, Held};
use super::ppo::{gae, Hyper};

/// Samples of one update, flat (sample k: `obs[k·D..]`, `actions[k·3..]`, ...).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Batch {
    /// Observation length D.
    pub obs_dim: usize,
    /// Normalised observations (as the policy saw them).
    pub obs: Vec<f32>,
    /// Raw observations (for the normaliser's update).
    pub raw_obs: Vec<f32>,
    /// Sampled (unclipped) actions, units of v_max.
    pub actions: Vec<f32>,
    /// Their log-densities.
    pub logp: Vec<f32>,
    /// V(s_t) (denormalised).
    pub values: Vec<f32>,
    /// Decision rewards.
    pub rewards: Vec<f32>,
    /// Swarm-step id (environment, decision) — the critic pools over it.
    pub group: Vec<u64>,
    /// GAE advantages.
    pub advantages: Vec<f32>,
    /// Value targets (advantages + values).
    pub returns: Vec<f32>,
}

impl Batch {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.logp.len()
    }
}

/// One finished training episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeOut {
    /// Its metrics.
    pub metrics: EpisodeMetrics,
    /// Mean over drones of each reward term's sum (see `RewardTerms::NAMES`).
    pub terms: [f64; 7],
    /// Share of drones that hit an obstacle, another drone, the ground, the ceiling.
    pub collisions: [f64; 4],
    /// Share of drones still flying at the timeout.
    pub timeouts: f64,
}

/// Timing and outcome of a rollout.
#[derive(Debug, Clone, Default)]
pub struct RolloutStats {
    /// Finished episodes.
    pub episodes: Vec<EpisodeOut>,
    /// Agent control steps simulated.
    pub agent_steps: u64,
    /// Seconds stepping environments (summed over workers when distributed).
    pub env_s: f64,
    /// Seconds in inference (actor, critic, sampling; summed over workers).
    pub infer_s: f64,
}

/// One training episode to run: which world, which drones, which sampling stream.
#[derive(Debug, Clone)]
pub struct EpisodeSpec {
    /// Training episode number (counted from the run's start).
    pub index: u64,
    /// Which `--scenario` file (index).
    pub file: u32,
    /// The scenario at its drone count.
    pub scenario: Arc<Scenario>,
    /// World seed.
    pub world_seed: u64,
    /// Seed of the episode's action-sampling stream.
    pub sample_seed: u64,
}

/// How a drone's trajectory ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum End {
    /// It never decided (it was not flying at the first decision).
    None = 0,
    /// It arrived or collided: no bootstrap.
    Terminal = 1,
    /// The episode timed out while it flew: bootstrapped with V of its last observation.
    Truncated = 2,
}

impl End {
    /// From its wire code.
    pub fn from_code(c: u8) -> Option<Self> {
        match c {
            0 => Some(End::None),
            1 => Some(End::Terminal),
            2 => Some(End::Truncated),
            _ => None,
        }
    }
}

/// One episode's experience: its samples ordered by (decision, drone), each drone's
/// trajectory end, and its outcome. What a rollout worker sends back (see
/// `train::dist::proto` for the bytes).
#[derive(Debug, Clone, PartialEq)]
pub struct Experience {
    /// Training episode number.
    pub index: u64,
    /// Drones.
    pub agents: u32,
    /// Observation length D.
    pub obs_dim: usize,
    /// Decision number of each sample.
    pub decision: Vec<u32>,
    /// Drone of each sample.
    pub drone: Vec<u32>,
    /// Raw observations (sample × D).
    pub raw_obs: Vec<f32>,
    /// Sampled actions (sample × 3, units of v_max).
    pub actions: Vec<f32>,
    /// Their log-densities.
    pub logp: Vec<f32>,
    /// V(s) (denormalised; the critic pooled over the drones flying at that decision).
    pub values: Vec<f32>,
    /// Decision rewards.
    pub rewards: Vec<f32>,
    /// Per drone: how its trajectory ended.
    pub end: Vec<End>,
    /// Per drone: the bootstrap value (denormalised; 0 unless truncated).
    pub bootstrap: Vec<f32>,
    /// Agent control steps simulated.
    pub agent_steps: u64,
    /// Its outcome.
    pub out: EpisodeOut,
}

impl Experience {
    /// Samples.
    pub fn len(&self) -> usize {
        self.logp.len()
    }
}

/// The policy of one update, frozen: the plain-number networks and the normalisers.
#[derive(Debug, Clone)]
pub struct Frozen {
    /// Actor and critic.
    pub net: RolloutNet,
    /// Observation normaliser (not updated during a rollout).
    pub obs_norm: RunningMeanStd,
    /// Value normaliser (the critic predicts normalised returns).
    pub value_norm: RunningMeanStd,
    /// Observation layout version the policy reads.
    pub layout_version: u32,
}

impl Frozen {
    /// A copy of the current parameters.
    pub fn of(
        net: &ActorCritic,
        obs_norm: &RunningMeanStd,
        value_norm: &RunningMeanStd,
        layout_version: u32,
    ) -> anyhow::Result<Self> {
        Ok(Self {
            net: RolloutNet::of(net)?,
            obs_norm: obs_norm.clone(),
            value_norm: value_norm.clone(),
            layout_version,
        })
    }
}

/// The summary of a finished episode, from its environment and each drone's
/// reward-term sums.
pub fn episode_out(env: &Env, drone_terms: &[[f64; 7]]) -> EpisodeOut {
    let n = drone_terms.len().max(1) as f64;
    let mut terms = [0.0; 7];
    for t in drone_terms {
        for (a, v) in terms.iter_mut().zip(t) {
            *a += v / n;
        }
    }
    let mut collisions = [0.0; 4];
    let mut timeouts = 0.0;
    for ev in env.events() {
        let k = match ev.kind {
            EventKind::CollisionObstacle => 0,
            EventKind::CollisionDrone(_) => 1,
            EventKind::CollisionGround => 2,
            EventKind::CollisionCeiling => 3,
            EventKind::Timeout => {
                timeouts += 1.0 / n;
                continue;
            }
            _ => continue,
        };
        collisions[k] += 1.0 / n;
    }
    EpisodeOut {
        metrics: env.metrics(),
        terms,
        collisions,
        timeouts,
    }
}

/// Experiences of some episodes, with the seconds spent stepping environments and in
/// inference.
pub type Collected = (Vec<Experience>, f64, f64);

/// Runs `specs` to their end with the policy sampled (each episode from its own
/// stream), stepping environments on `pool`; returns each episode's experience in the
/// order of `specs`, and the seconds spent stepping and in inference.
pub fn run_episodes(
    policy: &Frozen,
    specs: &[EpisodeSpec],
    h: &Hyper,
    v_max_m_s: f64,
    pool: &rayon::ThreadPool,
) -> anyhow::Result<Collected> {
    // Per environment: scenarios may differ in corridor size, which scales the
    // observation (its length is the same for all).
    let layouts: Vec<ObsLayout> = specs
        .iter()
        .map(|s| super::common::layout(&s.scenario, policy.layout_version))
        .collect::<anyhow::Result<_>>()?;
    let d = policy.net.obs_dim();
    if let Some(l) = layouts.iter().find(|l| l.len() != d) {
        anyhow::bail!(
            "the policy reads {d} observation entries, the scenario writes {}",
            l.len()
        );
    }
    let mut slots: Vec<Held> = specs
        .iter()
        .map(|s| Held::new(&s.scenario, s.world_seed))
        .collect();
    let mut rngs: Vec<Rng> = specs.iter().map(|s| Rng::new(s.sample_seed)).collect();
    let mut exp: Vec<Experience> = specs
        .iter()
        .zip(&slots)
        .map(|(s, slot)| {
            let n = s.scenario.config.agents;
            Experience {
                index: s.index,
                agents: n as u32,
                obs_dim: d,
                decision: Vec::new(),
                drone: Vec::new(),
                raw_obs: Vec::new(),
                actions: Vec::new(),
                logp: Vec::new(),
                values: Vec::new(),
                rewards: Vec::new(),
                end: vec![End::None; n],
                bootstrap: vec![0.0; n],
                agent_steps: 0,
                // Replaced by the finished episode's outcome.
                out: episode_out(&slot.env, &slot.terms),
            }
        })
        .collect();
    // Per environment, the pending sample (index into its experience) of each drone.
    let mut pending: Vec<Vec<Option<usize>>> = specs
        .iter()
        .map(|s| vec![None; s.scenario.config.agents])
        .collect();
    let (mut env_s, mut infer_s) = (0.0, 0.0);
    let repeat = h.action_repeat.max(1);
    let log_std = policy.net.log_std.clone();
    let mut raw = vec![0.0f32; d];
    let mut norm = vec![0.0f32; d];
    let mut decision: u32 = 0;
    let mut who: Vec<(usize, usize)> = Vec::new();
    let mut x: Vec<f32> = Vec::new();
    let mut raws: Vec<f32> = Vec::new();
    let mut group: Vec<u32> = Vec::new();
    loop {
        let t0 = Instant::now();
        // Gather the flying drones of running environments.
        who.clear();
        x.clear();
        raws.clear();
        group.clear();
        let mut groups = 0u32;
        for (e, s) in slots.iter().enumerate() {
            if s.env.done() {
                continue;
            }
            let before = who.len();
            for (i, st) in s.env.status().iter().enumerate() {
                if *st != Status::Flying {
                    continue;
                }
                layouts[e].write(&s.env.observations()[i], &mut raw);
                policy.obs_norm.normalize(&raw, &mut norm);
                raws.extend_from_slice(&raw);
                x.extend_from_slice(&norm);
                who.push((e, i));
                group.push(groups);
            }
            if who.len() > before {
                groups += 1;
            }
        }
        if who.is_empty() {
            break;
        }
        let mu = policy.net.actor_means(&x);
        let v = policy.net.values(&x, &group, groups as usize);
        let mut a = [0.0f32; 3];
        for (k, &(e, i)) in who.iter().enumerate() {
            let m = &mu[k * 3..k * 3 + 3];
            gaussian::sample_f32(m, &log_std, &mut rngs[e], &mut a);
            let ex = &mut exp[e];
            let idx = ex.logp.len();
            ex.logp.push(gaussian::log_prob_f32(m, &log_std, &a));
            ex.actions.extend_from_slice(&a);
            ex.values
                .push(policy.value_norm.denormalize_scalar(f64::from(v[k])) as f32);
            ex.rewards.push(0.0);
            ex.decision.push(decision);
            ex.drone.push(i as u32);
            ex.raw_obs.extend_from_slice(&raws[k * d..(k + 1) * d]);
            slots[e].decide(i, &a, v_max_m_s, h.action_smoothing);
            pending[e][i] = Some(idx);
        }
        let t1 = Instant::now();
        infer_s += (t1 - t0).as_secs_f64();
        // Step every running environment `repeat` ticks, in parallel.
        step_all(pool, &mut slots, repeat);
        let t2 = Instant::now();
        env_s += (t2 - t1).as_secs_f64();
        // Close the decisions: rewards, terminals, truncations.
        let mut trunc: Vec<(usize, usize)> = Vec::new();
        for (e, (s, pend)) in slots.iter_mut().zip(&mut pending).enumerate() {
            for (i, p) in pend.iter_mut().enumerate() {
                let Some(idx) = *p else { continue };
                exp[e].rewards[idx] = s.acc[i] as f32;
                s.acc[i] = 0.0;
                match s.env.status()[i] {
                    Status::Flying if s.env.done() => {
                        trunc.push((e, i));
                        exp[e].end[i] = End::Truncated;
                        *p = None;
                    }
                    Status::Flying => {}
                    _ => {
                        exp[e].end[i] = End::Terminal; // bootstrap 0
                        *p = None;
                    }
                }
            }
        }
        // Bootstrap values of trajectories cut by the timeout (the critic pooled over
        // the truncated drones of each environment).
        if !trunc.is_empty() {
            let mut x = Vec::with_capacity(trunc.len() * d);
            let mut g = Vec::with_capacity(trunc.len());
            let mut groups = 0u32;
            for (k, &(e, i)) in trunc.iter().enumerate() {
                layouts[e].write(&slots[e].env.observations()[i], &mut raw);
                policy.obs_norm.normalize(&raw, &mut norm);
                x.extend_from_slice(&norm);
                if k > 0 && trunc[k - 1].0 != e {
                    groups += 1;
                }
                g.push(groups);
            }
            let v = policy.net.values(&x, &g, groups as usize + 1);
            for (k, &(e, i)) in trunc.iter().enumerate() {
                exp[e].bootstrap[i] = policy.value_norm.denormalize_scalar(f64::from(v[k])) as f32;
            }
        }
        infer_s += t2.elapsed().as_secs_f64();
        decision += 1;
    }
    for (ex, s) in exp.iter_mut().zip(&slots) {
        ex.agent_steps = s.steps;
        ex.out = episode_out(&s.env, &s.terms);
    }
    Ok((exp, env_s, infer_s))
}

/// The update's batch from its episodes' experiences (in episode order): samples
/// ordered by decision, then episode, then drone; observations normalised with
/// `obs_norm` (the rollout's); the critic's group of a sample is (its episode's
/// position, its decision); GAE advantages and returns per drone trajectory.
pub fn assemble(
    exps: &[Experience],
    obs_norm: &RunningMeanStd,
    h: &Hyper,
) -> (Batch, RolloutStats) {
    let d = exps.first().map_or(obs_norm.dim(), |e| e.obs_dim);
    let total: usize = exps.iter().map(Experience::len).sum();
    let mut b = Batch {
        obs_dim: d,
        obs: Vec::with_capacity(total * d),
        raw_obs: Vec::with_capacity(total * d),
        actions: Vec::with_capacity(total * 3),
        logp: Vec::with_capacity(total),
        values: Vec::with_capacity(total),
        rewards: Vec::with_capacity(total),
        group: Vec::with_capacity(total),
        advantages: Vec::new(),
        returns: Vec::new(),
    };
    // Batch indices of each (episode, drone) trajectory.
    let mut traj: Vec<Vec<Vec<usize>>> = exps
        .iter()
        .map(|e| vec![Vec::new(); e.agents as usize])
        .collect();
    let mut cursor = vec![0usize; exps.len()];
    let mut norm = vec![0.0f32; d];
    let mut t: u32 = 0;
    while cursor.iter().zip(exps).any(|(c, e)| *c < e.len()) {
        for (e, ex) in exps.iter().enumerate() {
            while cursor[e] < ex.len() && ex.decision[cursor[e]] == t {
                let k = cursor[e];
                let raw = &ex.raw_obs[k * d..(k + 1) * d];
                obs_norm.normalize(raw, &mut norm);
                traj[e][ex.drone[k] as usize].push(b.logp.len());
                b.obs.extend_from_slice(&norm);
                b.raw_obs.extend_from_slice(raw);
                b.actions.extend_from_slice(&ex.actions[k * 3..k * 3 + 3]);
                b.logp.push(ex.logp[k]);
                b.values.push(ex.values[k]);
                b.rewards.push(ex.rewards[k]);
                b.group.push(((e as u64) << 32) | u64::from(t));
                cursor[e] += 1;
            }
        }
        t += 1;
    }
    b.advantages = vec![0.0; b.len()];
    b.returns = vec![0.0; b.len()];
    for (ex, per_drone) in exps.iter().zip(&traj) {
        for (i, idx) in per_drone.iter().enumerate() {
            if idx.is_empty() {
                continue;
            }
            let r: Vec<f32> = idx.iter().map(|k| b.rewards[*k]).collect();
            let v: Vec<f32> = idx.iter().map(|k| b.values[*k]).collect();
            let a = gae(&r, &v, ex.bootstrap[i], h.gamma, h.lambda);
            for (j, k) in idx.iter().enumerate() {
                b.advantages[*k] = a[j];
                b.returns[*k] = a[j] + v[j];
            }
        }
    }
    let stats = RolloutStats {
        episodes: exps.iter().map(|e| e.out).collect(),
        agent_steps: exps.iter().map(|e| e.agent_steps).sum(),
        env_s: 0.0,
        infer_s: 0.0,
    };
    (b, stats)
}

/// Collects the episodes `specs` in this process: [`run_episodes`] then [`assemble`].
pub fn collect(
    policy: &Frozen,
    specs: &[EpisodeSpec],
    h: &Hyper,
    v_max_m_s: f64,
    pool: &rayon::ThreadPool,
) -> anyhow::Result<(Batch, RolloutStats)> {
    let (exps, env_s, infer_s) = run_episodes(policy, specs, h, v_max_m_s, pool)?;
    let (b, mut stats) = assemble(&exps, &policy.obs_norm, h);
    stats.env_s = env_s;
    stats.infer_s = infer_s;
    Ok((b, stats))
}
