//! Rollouts: complete episodes of several environments, stepped in parallel on
//! the trainer's own thread pool, with one batched candle inference per decision
//! for all flying drones of all environments.
//!
//! Every drone is an agent with the shared policy. A drone's trajectory ends when
//! it arrives or collides (terminal: it leaves the world, no bootstrap) or when
//! its environment times out (truncated: bootstrapped with V of its last
//! observation). A decision is held for `action_repeat` control ticks and its
//! reward is the sum of the per-tick rewards; the setpoint flown is the sampled
//! action low-pass filtered with `action_smoothing`, exactly as
//! `policy::PolicyController` does with the mean. Each update collects whole episodes,
//! so no environment state crosses an update (which makes `--resume` exact).

use std::sync::Arc;
use std::time::Instant;

use candle_core::{Device, Tensor};
use flock::env::{Env, Status};
use flock::metrics::{EpisodeMetrics, EventKind};
use flock::obs::ObsLayout;
use flock::rng::Rng;
use flock::scenario::Scenario;
use policy::gaussian;
use policy::net::{ActorCritic, Groups};
use policy::norm::RunningMeanStd;

use super::common::{finish, step_all, Held};
use super::ppo::{gae, Hyper};

/// Samples of one update, flat (sample k: `obs[k·D..]`, `actions[k·3..]`, ...).
#[derive(Debug, Clone, Default)]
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
#[derive(Debug, Clone, Copy)]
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
    /// Seconds stepping environments.
    pub env_s: f64,
    /// Seconds in inference (actor, critic, sampling).
    pub infer_s: f64,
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

/// Collects one episode per scenario (seeds `seeds`), with the policy sampled
/// from `rng`. Values are denormalised with `value_norm`; observations are
/// normalised with `obs_norm` (not updated here).
#[allow(clippy::too_many_arguments)]
pub fn collect(
    net: &ActorCritic,
    obs_norm: &RunningMeanStd,
    layout_version: u32,
    value_norm: &RunningMeanStd,
    scenarios: &[Arc<Scenario>],
    seeds: &[u64],
    h: &Hyper,
    v_max_m_s: f64,
    rng: &mut Rng,
    pool: &rayon::ThreadPool,
) -> anyhow::Result<(Batch, RolloutStats)> {
    // Per environment: scenarios may differ in corridor size, which scales the
    // observation (its length is the same for all).
    let layouts: Vec<ObsLayout> = scenarios
        .iter()
        .map(|s| super::common::layout(s, layout_version))
        .collect::<anyhow::Result<_>>()?;
    let d = layouts[0].len();
    let mut slots: Vec<Held> = scenarios
        .iter()
        .zip(seeds)
        .map(|(s, seed)| Held::new(s, *seed))
        .collect();
    // Per environment, the pending sample index of each drone (awaiting its reward).
    let mut pending: Vec<Vec<Option<usize>>> = scenarios
        .iter()
        .map(|s| vec![None; s.config.agents])
        .collect();
    let mut b = Batch {
        obs_dim: d,
        ..Batch::default()
    };
    // Trajectory (sample indices) and bootstrap of every (env, drone).
    let mut trajectories: Vec<Vec<usize>> = Vec::new();
    let mut traj_of: Vec<Vec<usize>> = slots
        .iter()
        .map(|s| {
            let n = s.actions.len();
            let base = trajectories.len();
            trajectories.extend((0..n).map(|_| Vec::new()));
            (base..base + n).collect()
        })
        .collect();
    let mut bootstrap = vec![0.0f32; trajectories.len()];
    let mut stats = RolloutStats::default();
    let repeat = h.action_repeat.max(1);
    let log_std: Vec<f32> = net.log_std().to_vec1()?;
    let mut raw = vec![0.0f32; d];
    let mut norm = vec![0.0f32; d];
    let mut decision: u64 = 0;
    loop {
        let t0 = Instant::now();
        // Gather the flying drones of running environments.
        let mut who: Vec<(usize, usize)> = Vec::new();
        let mut x: Vec<f32> = Vec::new();
        let mut gid: Vec<u64> = Vec::new();
        for (e, s) in slots.iter().enumerate() {
            if s.env.done() {
                continue;
            }
            for (i, st) in s.env.status().iter().enumerate() {
                if *st != Status::Flying {
                    continue;
                }
                layouts[e].write(&s.env.observations()[i], &mut raw);
                obs_norm.normalize(&raw, &mut norm);
                b.raw_obs.extend_from_slice(&raw);
                x.extend_from_slice(&norm);
                who.push((e, i));
                gid.push(((e as u64) << 32) | decision);
            }
        }
        if who.is_empty() {
            break;
        }
        let n = who.len();
        let xt = Tensor::from_vec(x.clone(), (n, d), &Device::Cpu)?;
        let mu: Vec<f32> = net.actor_mean(&xt)?.flatten_all()?.to_vec1()?;
        let groups = Groups::from_ids(&gid);
        let v: Vec<f32> = net.values(&xt, &groups)?.to_vec1()?;
        let mut a = [0.0f32; 3];
        for (k, &(e, i)) in who.iter().enumerate() {
            let m = &mu[k * 3..k * 3 + 3];
            gaussian::sample_f32(m, &log_std, rng, &mut a);
            let idx = b.logp.len();
            b.logp.push(gaussian::log_prob_f32(m, &log_std, &a));
            b.actions.extend_from_slice(&a);
            b.values
                .push(value_norm.denormalize_scalar(f64::from(v[k])) as f32);
            b.group.push(gid[k]);
            b.rewards.push(0.0);
            slots[e].decide(i, &a, v_max_m_s, h.action_smoothing);
            pending[e][i] = Some(idx);
            trajectories[traj_of[e][i]].push(idx);
        }
        b.obs.extend_from_slice(&x);
        let t1 = Instant::now();
        stats.infer_s += (t1 - t0).as_secs_f64();
        // Step every running environment `repeat` ticks, in parallel.
        step_all(pool, &mut slots, repeat);
        let t2 = Instant::now();
        stats.env_s += (t2 - t1).as_secs_f64();
        // Close the decisions: rewards, terminals, truncations.
        let mut trunc: Vec<(usize, usize)> = Vec::new();
        for (e, (s, pend)) in slots.iter_mut().zip(&mut pending).enumerate() {
            for (i, p) in pend.iter_mut().enumerate() {
                let Some(idx) = *p else { continue };
                b.rewards[idx] = s.acc[i] as f32;
                s.acc[i] = 0.0;
                match s.env.status()[i] {
                    Status::Flying if s.env.done() => {
                        trunc.push((e, i));
                        *p = None;
                    }
                    Status::Flying => {}
                    _ => *p = None, // terminal: bootstrap 0
                }
            }
        }
        // Bootstrap values of trajectories cut by the timeout.
        if !trunc.is_empty() {
            let mut x = Vec::with_capacity(trunc.len() * d);
            let mut g = Vec::with_capacity(trunc.len());
            for &(e, i) in &trunc {
                layouts[e].write(&slots[e].env.observations()[i], &mut raw);
                obs_norm.normalize(&raw, &mut norm);
                x.extend_from_slice(&norm);
                g.push(e as u64);
            }
            let xt = Tensor::from_vec(x, (trunc.len(), d), &Device::Cpu)?;
            let v: Vec<f32> = net.values(&xt, &Groups::from_ids(&g))?.to_vec1()?;
            for (k, &(e, i)) in trunc.iter().enumerate() {
                bootstrap[traj_of[e][i]] = value_norm.denormalize_scalar(f64::from(v[k])) as f32;
            }
        }
        stats.infer_s += t2.elapsed().as_secs_f64();
        decision += 1;
    }
    finish(&slots, &mut stats);
    // Advantages and returns per trajectory.
    b.advantages = vec![0.0; b.len()];
    b.returns = vec![0.0; b.len()];
    for (t, idx) in trajectories.iter().enumerate() {
        if idx.is_empty() {
            continue;
        }
        let r: Vec<f32> = idx.iter().map(|k| b.rewards[*k]).collect();
        let v: Vec<f32> = idx.iter().map(|k| b.values[*k]).collect();
        let a = gae(&r, &v, bootstrap[t], h.gamma, h.lambda);
        for (j, k) in idx.iter().enumerate() {
            b.advantages[*k] = a[j];
            b.returns[*k] = a[j] + v[j];
        }
    }
    traj_of.clear();
    Ok((b, stats))
}
