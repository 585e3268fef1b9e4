//! MADDPG's rollouts: whole episodes of several environments stepped in parallel
//! on the trainer's pool (as `rollout.rs` does for MAPPO), with one batched candle
//! inference of the deterministic actor per decision, Gaussian exploration noise,
//! and every decision stored as a swarm-step (see `replay`).
//!
//! Action flown: a = clip(μ(o) + ε, −1, 1), ε ~ N(0, diag(σ², σ², (z·σ)²)), held
//! for `action_repeat` ticks (reward summed) and low-pass filtered with
//! `action_smoothing` exactly like MAPPO and `policy::PolicyController`. A drone
//! that arrives or collides during the decision is done (no bootstrap); drones
//! still flying when the episode times out are not (the target bootstraps from
//! their last observation).

use std::sync::Arc;
use std::time::Instant;

use candle_core::{Device, Tensor};
use flock::env::Status;
use flock::obs::ObsLayout;
use flock::rng::Rng;
use flock::scenario::Scenario;
use policy::net::ActorCritic;
use policy::norm::RunningMeanStd;

use super::replay::SwarmStep;
use crate::train::common::{finish, step_all, Held};
use crate::train::rollout::RolloutStats;

/// Exploration of one rollout.
#[derive(Debug, Clone, Copy)]
pub struct Noise {
    /// Std of the horizontal components (units of v_max).
    pub std: f64,
    /// The vertical component's std is `z_scale · std`.
    pub z_scale: f64,
}

/// Collects one episode per scenario (seeds `seeds`); returns its swarm-steps in
/// (decision, environment) order and the rollout statistics.
#[allow(clippy::too_many_arguments)]
pub fn collect(
    actor: &ActorCritic,
    obs_norm: &RunningMeanStd,
    layout_version: u32,
    scenarios: &[Arc<Scenario>],
    seeds: &[u64],
    action_repeat: u32,
    action_smoothing: f64,
    v_max_m_s: f64,
    noise: Noise,
    rng: &mut Rng,
    pool: &rayon::ThreadPool,
) -> anyhow::Result<(Vec<SwarmStep>, RolloutStats)> {
    let layouts: Vec<ObsLayout> = scenarios
        .iter()
        .map(|s| crate::train::common::layout(s, layout_version))
        .collect::<anyhow::Result<_>>()?;
    let d = layouts[0].len();
    let mut slots: Vec<Held> = scenarios
        .iter()
        .zip(seeds)
        .map(|(s, seed)| Held::new(s, *seed))
        .collect();
    let mut out = Vec::new();
    let mut stats = RolloutStats::default();
    let repeat = action_repeat.max(1);
    let sd = [noise.std, noise.std, noise.std * noise.z_scale];
    let mut raw = vec![0.0f32; d];
    let mut norm = vec![0.0f32; d];
    loop {
        let t0 = Instant::now();
        // Flying drones of running environments, and one open swarm-step per env.
        let mut who: Vec<(usize, usize)> = Vec::new();
        let mut x: Vec<f32> = Vec::new();
        let mut open: Vec<Option<(SwarmStep, Vec<usize>)>> = vec![None; slots.len()];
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
                x.extend_from_slice(&norm);
                let (step, ids) = open[e].get_or_insert_with(Default::default);
                step.obs.extend_from_slice(&raw);
                ids.push(i);
                who.push((e, i));
            }
        }
        if who.is_empty() {
            break;
        }
        let n = who.len();
        let xt = Tensor::from_vec(x, (n, d), &Device::Cpu)?;
        let mu: Vec<f32> = actor.actor_mean(&xt)?.flatten_all()?.to_vec1()?;
        for (k, &(e, i)) in who.iter().enumerate() {
            let mut a = [0.0f32; 3];
            for c in 0..3 {
                a[c] = (mu[k * 3 + c] + (sd[c] * rng.normal()) as f32).clamp(-1.0, 1.0);
            }
            if let Some((step, _)) = open[e].as_mut() {
                step.actions.extend_from_slice(&a);
            }
            slots[e].decide(i, &a, v_max_m_s, action_smoothing);
        }
        let t1 = Instant::now();
        stats.infer_s += (t1 - t0).as_secs_f64();
        step_all(pool, &mut slots, repeat);
        let t2 = Instant::now();
        stats.env_s += (t2 - t1).as_secs_f64();
        // Close the swarm-steps: rewards, done flags, next observations.
        for (e, o) in open.into_iter().enumerate() {
            let Some((mut step, ids)) = o else { continue };
            let s = &slots[e];
            for &i in &ids {
                step.rewards.push(s.acc[i] as f32);
                step.done.push(s.env.status()[i] != Status::Flying);
                layouts[e].write(&s.env.observations()[i], &mut raw);
                step.next_obs.extend_from_slice(&raw);
            }
            out.push(step);
        }
        stats.infer_s += t2.elapsed().as_secs_f64();
    }
    finish(&slots, &mut stats);
    Ok((out, stats))
}
