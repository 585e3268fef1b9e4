//! One MADDPG gradient step (Lowe et al. 2017, with a parameter-shared actor and
//! critic): the TD target from the target networks, the critic's regression, the
//! deterministic policy gradient through the updated critic, then Polyak
//! averaging of both targets.
//!
//! - Target: yᵢ = s·rᵢ + γ (1 − doneᵢ) Q'ᵢ(s', a'), a'ⱼ = μ'(o'ⱼ) for the drones of the
//!   swarm-step that are not done (the ones that still exist at s'); s is the
//!   reward scale.
//! - Critic: mean (Qᵢ(s, a) − yᵢ)² with the buffer's actions.
//! - Actor: −mean Qᵢ(s, a₁..μ(oᵢ)..a_N): drone i's action from the actor, the
//!   others' from the buffer (MADDPG's per-agent gradient), see
//!   [`QCritic::q_own_action`].
//!
//! Each network's gradient is clipped to a global norm and stepped with its own Adam.

use std::collections::BTreeMap;

use candle_core::{Device, Tensor, Var};
use policy::net::{ActorCritic, Groups};
use policy::norm::RunningMeanStd;
use policy::optim::{clip_grad_norm, Adam};

use super::critic::{polyak, QCritic, ACT};
use super::replay::Replay;
use super::Hyper;

/// The networks and optimisers besides the online actor (which is the checkpoint's).
#[derive(Debug, Clone)]
pub struct Learner {
    /// Online critic.
    pub critic: QCritic,
    /// Target actor (only its `actor.*` tensors are used).
    pub target_actor: ActorCritic,
    /// Target critic.
    pub target_critic: QCritic,
    /// The actor's Adam.
    pub actor_opt: Adam,
    /// The critic's Adam.
    pub critic_opt: Adam,
}

/// A sampled minibatch, normalised.
pub struct Minibatch {
    /// Observations (B × D).
    pub obs: Tensor,
    /// Buffer actions (B × 3).
    pub act: Tensor,
    /// Swarm-steps of the rows.
    pub groups: Groups,
    /// Rewards (B).
    pub rewards: Vec<f32>,
    /// Done flags (B).
    pub done: Vec<bool>,
    /// Next observations of the rows that are not done (B' × D).
    pub next_obs: Tensor,
    /// Their swarm-steps.
    pub next_groups: Groups,
    /// Row of each next observation.
    pub next_row: Vec<usize>,
}

impl Minibatch {
    /// The rows of swarm-steps `idx` (a swarm-step drawn twice is two groups).
    pub fn gather(replay: &Replay, idx: &[usize], norm: &RunningMeanStd) -> anyhow::Result<Self> {
        let d = replay.obs_dim;
        let dev = Device::Cpu;
        let (mut obs, mut act, mut rewards, mut done, mut gid) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let (mut next_obs, mut next_gid, mut next_row) = (Vec::new(), Vec::new(), Vec::new());
        let mut z = vec![0.0f32; d];
        for (g, &k) in idx.iter().enumerate() {
            let s = replay.get(k);
            for i in 0..s.len() {
                norm.normalize(&s.obs[i * d..(i + 1) * d], &mut z);
                obs.extend_from_slice(&z);
                if !s.done[i] {
                    norm.normalize(&s.next_obs[i * d..(i + 1) * d], &mut z);
                    next_obs.extend_from_slice(&z);
                    next_gid.push(g as u64);
                    next_row.push(rewards.len());
                }
                act.extend_from_slice(&s.actions[i * ACT..(i + 1) * ACT]);
                rewards.push(s.rewards[i]);
                done.push(s.done[i]);
                gid.push(g as u64);
            }
        }
        let b = rewards.len();
        let nb = next_row.len();
        Ok(Self {
            obs: Tensor::from_vec(obs, (b, d), &dev)?,
            act: Tensor::from_vec(act, (b, ACT), &dev)?,
            groups: Groups::from_ids(&gid),
            rewards,
            done,
            next_obs: Tensor::from_vec(next_obs, (nb, d), &dev)?,
            next_groups: Groups::from_ids(&next_gid),
            next_row,
        })
    }

    /// Rows.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }
}

/// TD targets yᵢ = scale·rᵢ + γ (1 − doneᵢ) q_nextᵢ (q_next of done rows is ignored).
pub fn td_targets(
    rewards: &[f32],
    done: &[bool],
    q_next: &[f32],
    gamma: f64,
    scale: f64,
) -> Vec<f32> {
    rewards
        .iter()
        .zip(done)
        .zip(q_next)
        .map(|((r, d), q)| {
            let boot = if *d { 0.0 } else { gamma * f64::from(*q) };
            (scale * f64::from(*r) + boot) as f32
        })
        .collect()
}

/// The targets of a minibatch from the target networks.
pub fn targets(l: &Learner, mb: &Minibatch, h: &Hyper) -> anyhow::Result<Vec<f32>> {
    let mut q_next = vec![0.0f32; mb.len()];
    if !mb.next_row.is_empty() {
        let a2 = l.target_actor.actor_mean(&mb.next_obs)?;
        let q: Vec<f32> = l
            .target_critic
            .q(&mb.next_obs, &a2, &mb.next_groups)?
            .to_vec1()?;
        for (k, row) in mb.next_row.iter().enumerate() {
            q_next[*row] = q[k];
        }
    }
    Ok(td_targets(
        &mb.rewards,
        &mb.done,
        &q_next,
        h.gamma,
        h.reward_scale,
    ))
}

/// The actor's variables (`actor.*` but the unused log-std).
pub fn actor_vars(net: &ActorCritic) -> BTreeMap<String, Var> {
    net.vars()
        .iter()
        .filter(|(k, _)| k.starts_with("actor.") && *k != "actor.log_std")
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect()
}

/// One deterministic-policy-gradient step: minimises −mean `q(μ(obs))` over the
/// actor's variables (gradient clipped to `max_norm`); returns (loss, grad norm).
pub fn actor_step(
    actor: &ActorCritic,
    opt: &mut Adam,
    obs: &Tensor,
    max_norm: f64,
    q: impl Fn(&Tensor) -> candle_core::Result<Tensor>,
) -> anyhow::Result<(f64, f64)> {
    let vars = actor_vars(actor);
    let mu = actor.actor_mean(obs)?;
    let loss = q(&mu)?.mean_all()?.neg()?;
    let mut grads = loss.backward()?;
    let gn = clip_grad_norm(&mut grads, vars.values(), max_norm)?;
    opt.step(&vars, &grads)?;
    Ok((f64::from(loss.to_scalar::<f32>()?), gn))
}

/// Averages of the gradient steps of one update.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepStats {
    /// Critic loss (mean squared TD error).
    pub critic_loss: f64,
    /// Actor loss (−mean Q).
    pub actor_loss: f64,
    /// Mean Q(s, a) of the buffer's actions.
    pub mean_q: f64,
    /// Critic gradient norm before clipping.
    pub critic_grad_norm: f64,
    /// Actor gradient norm before clipping.
    pub actor_grad_norm: f64,
}

/// One gradient step of critic, actor and targets on `mb`.
pub fn train_step(
    actor: &ActorCritic,
    l: &mut Learner,
    mb: &Minibatch,
    h: &Hyper,
) -> anyhow::Result<StepStats> {
    let y = targets(l, mb, h)?;
    let y = Tensor::from_vec(y, mb.len(), &Device::Cpu)?;
    let q = l.critic.q(&mb.obs, &mb.act, &mb.groups)?;
    let critic_loss = q.sub(&y)?.sqr()?.mean_all()?;
    let mut grads = critic_loss.backward()?;
    let cgn = clip_grad_norm(&mut grads, l.critic.vars().values(), h.max_grad_norm)?;
    l.critic_opt.step(l.critic.vars(), &grads)?;
    let critic = &l.critic;
    let (actor_loss, agn) = actor_step(actor, &mut l.actor_opt, &mb.obs, h.max_grad_norm, |mu| {
        critic.q_own_action(&mb.obs, &mb.act, mu, &mb.groups)
    })?;
    polyak(l.target_critic.vars(), l.critic.vars(), h.tau)?;
    polyak(l.target_actor.vars(), &actor_vars(actor), h.tau)?;
    Ok(StepStats {
        critic_loss: f64::from(critic_loss.to_scalar::<f32>()?),
        actor_loss,
        mean_q: f64::from(q.mean_all()?.to_scalar::<f32>()?),
        critic_grad_norm: cgn,
        actor_grad_norm: agn,
    })
}
