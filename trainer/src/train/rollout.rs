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

use rayon::prelude::*;

use super::common::Held;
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

/// One running episode of a rollout: its environment, sampling stream, experience
/// so far and the sample awaiting each drone's reward.
struct Running<'a> {
    held: Held,
    layout: ObsLayout,
    rng: Rng,
    exp: Experience,
    pending: Vec<Option<usize>>,
    decision: u32,
    env_s: f64,
    infer_s: f64,
    policy: &'a Frozen,
}

impl Running<'_> {
    /// The raw and the normalised observations (rows × D) of drones `drones`.
    fn observe(&self, drones: &[usize]) -> (Vec<f32>, Vec<f32>) {
        let d = self.policy.net.obs_dim();
        let mut raws = vec![0.0f32; drones.len() * d];
        let mut x = vec![0.0f32; drones.len() * d];
        for ((&i, raw), norm) in drones
            .iter()
            .zip(raws.chunks_exact_mut(d))
            .zip(x.chunks_exact_mut(d))
        {
            self.layout.write(&self.held.env.observations()[i], raw);
            self.policy.obs_norm.normalize(raw, norm);
        }
        (raws, x)
    }

    /// One decision of every flying drone (inference on this episode's drones alone,
    /// which gives the bits a batch of all episodes would: see [`policy::plain`]), then
    /// `repeat` control ticks, then the decisions' rewards, ends and bootstraps.
    fn advance(&mut self, h: &Hyper, v_max_m_s: f64) {
        if self.held.env.done() {
            return;
        }
        let t0 = Instant::now();
        let d = self.policy.net.obs_dim();
        let who: Vec<usize> = (0..self.held.env.status().len())
            .filter(|i| self.held.env.status()[*i] == Status::Flying)
            .collect();
        let (raws, x) = self.observe(&who);
        if who.is_empty() {
            return;
        }
        let mu = self.policy.net.actor_means(&x);
        let v = self.policy.net.values(&x, &vec![0; who.len()], 1);
        let log_std = &self.policy.net.log_std;
        let mut a = [0.0f32; 3];
        for (k, &i) in who.iter().enumerate() {
            let m = &mu[k * 3..k * 3 + 3];
            gaussian::sample_f32(m, log_std, &mut self.rng, &mut a);
            let ex = &mut self.exp;
            let idx = ex.logp.len();
            ex.logp.push(gaussian::log_prob_f32(m, log_std, &a));
            ex.actions.extend_from_slice(&a);
            ex.values
                .push(self.policy.value_norm.denormalize_scalar(f64::from(v[k])) as f32);
            ex.rewards.push(0.0);
            ex.decision.push(self.decision);
            ex.drone.push(i as u32);
            ex.raw_obs.extend_from_slice(&raws[k * d..(k + 1) * d]);
            self.held.decide(i, &a, v_max_m_s, h.action_smoothing);
            self.pending[i] = Some(idx);
        }
        let t1 = Instant::now();
        self.infer_s += (t1 - t0).as_secs_f64();
        self.held.step(h.action_repeat.max(1));
        let t2 = Instant::now();
        self.env_s += (t2 - t1).as_secs_f64();
        // Close the decisions: rewards, terminals, truncations.
        let mut trunc = Vec::new();
        for (i, p) in self.pending.iter_mut().enumerate() {
            let Some(idx) = *p else { continue };
            self.exp.rewards[idx] = self.held.acc[i] as f32;
            self.held.acc[i] = 0.0;
            match self.held.env.status()[i] {
                Status::Flying if self.held.env.done() => {
                    trunc.push(i);
                    self.exp.end[i] = End::Truncated;
                    *p = None;
                }
                Status::Flying => {}
                _ => {
                    self.exp.end[i] = End::Terminal; // bootstrap 0
                    *p = None;
                }
            }
        }
        // Bootstrap values of the trajectories cut by the timeout (the critic pooled
        // over this episode's truncated drones).
        if !trunc.is_empty() {
            let (_, x) = self.observe(&trunc);
            let v = self.policy.net.values(&x, &vec![0; trunc.len()], 1);
            for (k, &i) in trunc.iter().enumerate() {
                self.exp.bootstrap[i] =
                    self.policy.value_norm.denormalize_scalar(f64::from(v[k])) as f32;
            }
        }
        self.infer_s += t2.elapsed().as_secs_f64();
        self.decision += 1;
    }
}

/// Runs `specs` to their end with the policy sampled (each episode from its own
/// stream); the episodes advance in parallel on `pool`, each with its own inference.
/// Returns each episode's experience in the order of `specs`, and the seconds spent
/// stepping and in inference (summed over the pool's threads).
pub fn run_episodes(
    policy: &Frozen,
    specs: &[EpisodeSpec],
    h: &Hyper,
    v_max_m_s: f64,
    pool: &rayon::ThreadPool,
) -> anyhow::Result<Collected> {
    let d = policy.net.obs_dim();
    let mut runs = Vec::with_capacity(specs.len());
    for s in specs {
        // Scenarios may differ in corridor size, which scales the observation (its
        // length is the same for all).
        let layout = super::common::layout(&s.scenario, policy.layout_version)?;
        if layout.len() != d {
            anyhow::bail!(
                "the policy reads {d} observation entries, the scenario writes {}",
                layout.len()
            );
        }
        let held = Held::new(&s.scenario, s.world_seed);
        let n = s.scenario.config.agents;
        let exp = Experience {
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
            out: episode_out(&held.env, &held.terms),
        };
        runs.push(Running {
            held,
            layout,
            rng: Rng::new(s.sample_seed),
            exp,
            pending: vec![None; n],
            decision: 0,
            env_s: 0.0,
            infer_s: 0.0,
            policy,
        });
    }
    while runs.iter().any(|r| !r.held.env.done()) {
        pool.install(|| runs.par_iter_mut().for_each(|r| r.advance(h, v_max_m_s)));
    }
    let (mut env_s, mut infer_s) = (0.0, 0.0);
    let exps = runs
        .into_iter()
        .map(|mut r| {
            env_s += r.env_s;
            infer_s += r.infer_s;
            r.exp.agent_steps = r.held.steps;
            r.exp.out = episode_out(&r.held.env, &r.held.terms);
            r.exp
        })
        .collect();
    Ok((exps, env_s, infer_s))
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
