//! PPO (Schulman et al. 2017) in its MAPPO form (Yu et al. 2021): GAE advantages,
//! the clipped surrogate, a Huber value loss on normalised returns (ValueNorm),
//! an entropy bonus, global-norm gradient clipping per network and Adam, over
//! epochs of minibatches. Minibatches are made of whole swarm-steps (groups), so
//! the critic's pooling sees every drone of a group; each minibatch runs as parts of
//! at most [`PART_ROWS`] samples whose gradients are summed in a fixed order, which
//! makes the update's bits independent of the CPU it runs on.

use std::collections::BTreeMap;

use candle_core::{Device, Tensor, Var};
use flock::rng::Rng;
use policy::gaussian;
use policy::net::{ActorCritic, Groups};
use policy::norm::RunningMeanStd;
use policy::optim::{clip_grad_norm, Adam};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::rollout::Batch;

/// PPO hyperparameters (defaults: MAPPO's, where measurement did not say otherwise).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Hyper {
    /// Discount γ (per decision).
    pub gamma: f64,
    /// GAE λ.
    pub lambda: f64,
    /// Surrogate clip ε.
    pub clip: f64,
    /// Entropy coefficient.
    pub ent_coef: f64,
    /// Value-loss coefficient.
    pub vf_coef: f64,
    /// Huber δ of the value loss.
    pub huber_delta: f64,
    /// Value clipping ε in normalised units (0: off): the loss is the larger of the
    /// losses of V and of V_old + clip(V − V_old, ±ε) (PPO2 / MAPPO).
    #[serde(default)]
    pub value_clip: f64,
    /// Global-norm bound on each network's gradient.
    pub max_grad_norm: f64,
    /// Adam learning rate.
    pub lr: f64,
    /// Anneal the learning rate linearly from `lr` to `lr`/10 over `--steps`
    /// agent steps (MAPPO's linear decay, floored).
    #[serde(default)]
    pub lr_decay: bool,
    /// Adam ε.
    pub adam_eps: f64,
    /// Epochs per update.
    pub epochs: usize,
    /// Minibatches per epoch.
    pub minibatches: usize,
    /// Episodes (environments) collected per update.
    pub envs: usize,
    /// Control ticks a decision is held.
    pub action_repeat: u32,
    /// Setpoint smoothing α (see `policy::controller`).
    pub action_smoothing: f64,
    /// Hidden width.
    pub hidden: usize,
    /// Initial log-std (horizontal).
    pub log_std_init: f32,
    /// Initial log-std (vertical).
    pub log_std_init_z: f32,
}

impl Default for Hyper {
    fn default() -> Self {
        Self {
            gamma: 0.99,
            lambda: 0.95,
            clip: 0.2,
            ent_coef: 0.01,
            vf_coef: 1.0,
            huber_delta: 10.0,
            value_clip: 0.0,
            max_grad_norm: 10.0,
            lr: 5e-4,
            lr_decay: false,
            adam_eps: 1e-5,
            epochs: 5,
            minibatches: 4,
            envs: 8,
            action_repeat: 5,
            action_smoothing: 0.5,
            hidden: 64,
            log_std_init: -1.6,
            log_std_init_z: -2.0,
        }
    }
}

/// GAE(γ, λ) advantages of one agent's trajectory: `rewards[t]`, `values[t]` =
/// V(s_t), and `bootstrap` = V(s_T) after the last step (0 when the trajectory
/// ended in a terminal state: arrival or collision; V of the last observation when
/// it was cut by the timeout).
///
/// δ_t = r_t + γ V(s_{t+1}) − V(s_t), A_t = δ_t + γλ A_{t+1}; returns = A + V.
pub fn gae(rewards: &[f32], values: &[f32], bootstrap: f32, gamma: f64, lambda: f64) -> Vec<f32> {
    let n = rewards.len();
    let mut adv = vec![0.0f32; n];
    let mut next_v = f64::from(bootstrap);
    let mut next_a = 0.0f64;
    for t in (0..n).rev() {
        let v = f64::from(values[t]);
        let delta = f64::from(rewards[t]) + gamma * next_v - v;
        next_a = delta + gamma * lambda * next_a;
        adv[t] = next_a as f32;
        next_v = v;
    }
    adv
}

/// The clipped surrogate loss −mean(min(ρA, clip(ρ, 1 − ε, 1 + ε)A)), ρ = exp(new − old),
/// and ρ itself.
pub fn clipped_surrogate(
    logp_new: &Tensor,
    logp_old: &Tensor,
    adv: &Tensor,
    clip: f64,
) -> candle_core::Result<(Tensor, Tensor)> {
    let ratio = logp_new.sub(logp_old)?.exp()?;
    let s1 = ratio.mul(adv)?;
    let s2 = ratio.clamp(1.0 - clip, 1.0 + clip)?.mul(adv)?;
    let loss = s1.minimum(&s2)?.mean_all()?.neg()?;
    Ok((loss, ratio))
}

/// Huber loss (δ) of `err`, averaged.
pub fn huber(err: &Tensor, delta: f64) -> candle_core::Result<Tensor> {
    huber_each(err, delta)?.mean_all()
}

/// Huber loss (δ) of each entry of `err`.
pub fn huber_each(err: &Tensor, delta: f64) -> candle_core::Result<Tensor> {
    let a = err.abs()?;
    let quad = a.clamp(0.0, delta)?;
    let lin = a.sub(&quad)?;
    quad.sqr()?.affine(0.5, 0.0)? + lin.affine(delta, 0.0)?
}

/// Averages of one update.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct UpdateStats {
    /// Clipped surrogate loss.
    pub policy_loss: f64,
    /// Value loss (normalised units).
    pub value_loss: f64,
    /// Entropy.
    pub entropy: f64,
    /// Approximate KL(old ‖ new), mean of (ρ − 1) − ln ρ.
    pub approx_kl: f64,
    /// Share of samples with |ρ − 1| > ε.
    pub clip_frac: f64,
    /// Actor gradient norm before clipping.
    pub grad_norm: f64,
    /// Mean action std after the update.
    pub std: f64,
}

/// What one part of a minibatch needs.
struct PartCtx<'a> {
    net: &'a ActorCritic,
    batch: &'a Batch,
    adv: &'a [f32],
    targets: &'a [f32],
    /// V_old in normalised units (for value clipping).
    old_values: &'a [f32],
    h: &'a Hyper,
    /// Samples in the whole minibatch.
    total: usize,
}

/// Losses (already weighted by the part's share), ratios and gradients of a part.
struct PartOut {
    policy_loss: f64,
    value_loss: f64,
    entropy: f64,
    ratio: Vec<f32>,
    grads: candle_core::backprop::GradStore,
}

impl PartCtx<'_> {
    /// Forward and backward of samples `idx` (whole groups); the entropy bonus is
    /// counted in the `with_entropy` part only.
    fn run(&self, idx: &[usize], with_entropy: bool) -> candle_core::Result<PartOut> {
        let dev = Device::Cpu;
        let (batch, h) = (self.batch, self.h);
        let d = batch.obs_dim;
        let b = idx.len();
        let w = b as f64 / self.total as f64;
        let mut x = Vec::with_capacity(b * d);
        let mut a = Vec::with_capacity(b * 3);
        let (mut lo, mut ad, mut tg, mut gid, mut vo) = (
            Vec::with_capacity(b),
            Vec::with_capacity(b),
            Vec::with_capacity(b),
            Vec::with_capacity(b),
            Vec::with_capacity(b),
        );
        for &k in idx {
            x.extend_from_slice(&batch.obs[k * d..(k + 1) * d]);
            a.extend_from_slice(&batch.actions[k * 3..(k + 1) * 3]);
            lo.push(batch.logp[k]);
            ad.push(self.adv[k]);
            tg.push(self.targets[k]);
            gid.push(batch.group[k]);
            vo.push(self.old_values[k]);
        }
        let x = Tensor::from_vec(x, (b, d), &dev)?;
        let a = Tensor::from_vec(a, (b, 3), &dev)?;
        let lo = Tensor::from_vec(lo, b, &dev)?;
        let ad = Tensor::from_vec(ad, b, &dev)?;
        let tg = Tensor::from_vec(tg, b, &dev)?;
        let groups = Groups::from_ids(&gid);
        let mu = self.net.actor_mean(&x).map_err(to_candle)?;
        let logp = gaussian::log_prob(&mu, self.net.log_std(), &a)?;
        let (pl, ratio) = clipped_surrogate(&logp, &lo, &ad, h.clip)?;
        let v = self.net.values(&x, &groups).map_err(to_candle)?;
        let vl = if h.value_clip > 0.0 {
            let vo = Tensor::from_vec(vo, b, &dev)?;
            let vc = (&vo + v.sub(&vo)?.clamp(-h.value_clip, h.value_clip)?)?;
            huber_each(&v.sub(&tg)?, h.huber_delta)?
                .maximum(&huber_each(&vc.sub(&tg)?, h.huber_delta)?)?
                .mean_all()?
        } else {
            huber(&v.sub(&tg)?, h.huber_delta)?
        };
        let mut loss = (pl.clone() + vl.affine(h.vf_coef, 0.0)?)?.affine(w, 0.0)?;
        let mut entropy = 0.0;
        if with_entropy {
            let ent = gaussian::entropy(self.net.log_std())?;
            entropy = f64::from(ent.to_scalar::<f32>()?);
            loss = loss.sub(&ent.affine(h.ent_coef, 0.0)?)?;
        }
        let grads = loss.backward()?;
        Ok(PartOut {
            policy_loss: w * f64::from(pl.to_scalar::<f32>()?),
            value_loss: w * f64::from(vl.to_scalar::<f32>()?),
            entropy,
            ratio: ratio.to_vec1()?,
            grads,
        })
    }
}

/// Most samples in one part of a minibatch: every matrix product of a part's forward
/// and backward pass then sums over at most this many terms. gemm (candle's CPU
/// matmul) splits a longer reduction into blocks whose length it derives from the
/// CPU's cache sizes (never below 512), and a different split rounds differently, so
/// with longer parts the update's bits depended on the machine. Parts of at most
/// 512 rows are summed whole on every x86-64 CPU, and the parts' gradients are
/// added in part order, so the update is the same bits everywhere (given FMA, which
/// every x86-64-v3 CPU has; see the README's reproducibility note).
pub const PART_ROWS: usize = 512;

/// Splits a minibatch (`idx`, made of whole groups of the given sizes, in order) into
/// parts of whole groups of at most [`PART_ROWS`] samples (a larger group is a part
/// of its own).
fn parts_of(group_sizes: impl Iterator<Item = usize>, idx: &[usize]) -> Vec<&[usize]> {
    let mut parts = Vec::new();
    let (mut start, mut end) = (0, 0);
    for len in group_sizes {
        if end > start && end - start + len > PART_ROWS {
            parts.push(&idx[start..end]);
            start = end;
        }
        end += len;
    }
    if end > start {
        parts.push(&idx[start..end]);
    }
    parts
}

fn to_candle(e: policy::PolicyError) -> candle_core::Error {
    candle_core::Error::Msg(e.to_string())
}

fn shuffle(v: &mut [usize], rng: &mut Rng) {
    for i in (1..v.len()).rev() {
        let j = rng.below(i + 1);
        v.swap(i, j);
    }
}

/// One PPO update on `batch` (advantages and returns already computed; the value
/// normaliser already updated with the returns).
pub fn update(
    net: &ActorCritic,
    opt: &mut Adam,
    batch: &Batch,
    value_norm: &RunningMeanStd,
    h: &Hyper,
    rng: &mut Rng,
    pool: &rayon::ThreadPool,
) -> anyhow::Result<UpdateStats> {
    let n = batch.len();
    // Normalised advantages over the whole batch.
    let mean = batch.advantages.iter().map(|x| f64::from(*x)).sum::<f64>() / n.max(1) as f64;
    let var = batch
        .advantages
        .iter()
        .map(|x| (f64::from(*x) - mean).powi(2))
        .sum::<f64>()
        / n.max(1) as f64;
    let sd = var.sqrt() + 1e-8;
    let adv: Vec<f32> = batch
        .advantages
        .iter()
        .map(|x| ((f64::from(*x) - mean) / sd) as f32)
        .collect();
    let targets: Vec<f32> = batch
        .returns
        .iter()
        .map(|r| value_norm.normalize_scalar(f64::from(*r)) as f32)
        .collect();
    // V_old in the units of this update's targets (the normaliser already holds
    // this batch's returns).
    let old_values: Vec<f32> = batch
        .values
        .iter()
        .map(|v| value_norm.normalize_scalar(f64::from(*v)) as f32)
        .collect();
    // Samples of each group.
    let mut by_group: BTreeMap<u64, Vec<usize>> = BTreeMap::new();
    for (k, g) in batch.group.iter().enumerate() {
        by_group.entry(*g).or_default().push(k);
    }
    let groups: Vec<&Vec<usize>> = by_group.values().collect();
    let actor: Vec<&Var> = net
        .vars()
        .iter()
        .filter(|(k, _)| k.starts_with("actor."))
        .map(|(_, v)| v)
        .collect();
    let critic: Vec<&Var> = net
        .vars()
        .iter()
        .filter(|(k, _)| k.starts_with("critic."))
        .map(|(_, v)| v)
        .collect();
    let mut st = UpdateStats::default();
    let mut count = 0usize;
    let mbs = h.minibatches.clamp(1, groups.len().max(1));
    for _ in 0..h.epochs {
        let mut order: Vec<usize> = (0..groups.len()).collect();
        shuffle(&mut order, rng);
        for m in 0..mbs {
            let idx: Vec<usize> = order
                .iter()
                .skip(m)
                .step_by(mbs)
                .flat_map(|g| groups[*g].iter().copied())
                .collect();
            if idx.is_empty() {
                continue;
            }
            let b = idx.len();
            let parts = parts_of(
                order.iter().skip(m).step_by(mbs).map(|g| groups[*g].len()),
                &idx,
            );
            let ctx = PartCtx {
                net,
                batch,
                adv: &adv,
                targets: &targets,
                old_values: &old_values,
                h,
                total: b,
            };
            // Parts run on the pool's threads a wave at a time; their parameter
            // gradients are added in part order (the same sums for any thread count),
            // and each wave's graphs are dropped before the next.
            let wave = pool.current_num_threads().max(1);
            let mut grads = candle_core::backprop::GradStore::default();
            let (mut pl, mut vl, mut ent) = (0.0f64, 0.0f64, 0.0f64);
            let mut r: Vec<f32> = Vec::with_capacity(b);
            for (w, chunk) in parts.chunks(wave).enumerate() {
                let outs: Vec<candle_core::Result<PartOut>> = pool.install(|| {
                    chunk
                        .par_iter()
                        .enumerate()
                        .map(|(k, p)| ctx.run(p, w == 0 && k == 0))
                        .collect()
                });
                for o in outs {
                    let o = o?;
                    pl += o.policy_loss;
                    vl += o.value_loss;
                    ent += o.entropy;
                    r.extend(o.ratio);
                    for v in net.vars().values() {
                        let t = v.as_tensor();
                        if let Some(y) = o.grads.get(t) {
                            let sum = match grads.remove(t) {
                                Some(x) => (x + y)?,
                                None => y.clone(),
                            };
                            grads.insert(t, sum);
                        }
                    }
                }
            }
            let gn = clip_grad_norm(&mut grads, actor.iter().copied(), h.max_grad_norm)?;
            clip_grad_norm(&mut grads, critic.iter().copied(), h.max_grad_norm)?;
            opt.step(net.vars(), &grads)?;
            // Statistics.
            let kl = r
                .iter()
                .map(|x| f64::from(*x) - 1.0 - f64::from(*x).ln())
                .sum::<f64>()
                / b as f64;
            let cf = r
                .iter()
                .filter(|x| (f64::from(**x) - 1.0).abs() > h.clip)
                .count() as f64
                / b as f64;
            st.policy_loss += pl;
            st.value_loss += vl;
            st.entropy += ent;
            st.approx_kl += kl;
            st.clip_frac += cf;
            st.grad_norm += gn;
            count += 1;
        }
    }
    let c = count.max(1) as f64;
    st.policy_loss /= c;
    st.value_loss /= c;
    st.entropy /= c;
    st.approx_kl /= c;
    st.clip_frac /= c;
    st.grad_norm /= c;
    let ls: Vec<f32> = net.log_std().to_vec1()?;
    st.std = ls.iter().map(|s| f64::from(s.exp())).sum::<f64>() / ls.len().max(1) as f64;
    Ok(st)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gae_matches_hand_computed_values() {
        // γ = 0.9, λ = 0.8; r = (1, 0, 2), V = (0.5, 1.0, 1.5).
        // Terminal (bootstrap 0):
        // δ₂ = 2 − 1.5 = 0.5                A₂ = 0.5
        // δ₁ = 0 + 0.9·1.5 − 1.0 = 0.35      A₁ = 0.35 + 0.72·0.5 = 0.71
        // δ₀ = 1 + 0.9·1.0 − 0.5 = 1.4       A₀ = 1.4 + 0.72·0.71 = 1.9112
        let a = gae(&[1.0, 0.0, 2.0], &[0.5, 1.0, 1.5], 0.0, 0.9, 0.8);
        for (x, y) in a.iter().zip([1.9112f32, 0.71, 0.5]) {
            assert!((x - y).abs() < 1e-5, "{a:?}");
        }
        // Returns = A + V = (2.4112, 1.71, 2.0).
        // Truncated with V(s_T) = 2: δ₂ = 2 + 1.8 − 1.5 = 2.3, A₁ = 0.35 + 0.72·2.3 = 2.006,
        // A₀ = 1.4 + 0.72·2.006 = 2.84432.
        let a = gae(&[1.0, 0.0, 2.0], &[0.5, 1.0, 1.5], 2.0, 0.9, 0.8);
        for (x, y) in a.iter().zip([2.84432f32, 2.006, 2.3]) {
            assert!((x - y).abs() < 1e-5, "{a:?}");
        }
        // λ = 1, V = 0: discounted returns. r = (1, 1), γ = 0.5 → (1.5, 1).
        let a = gae(&[1.0, 1.0], &[0.0, 0.0], 0.0, 0.5, 1.0);
        assert_eq!(a, vec![1.5, 1.0]);
    }

    #[test]
    fn clipped_objective_and_its_gradient_on_a_tiny_batch() -> candle_core::Result<()> {
        let dev = Device::Cpu;
        // Old log-probs 0; new ones give ratios (1.5, 0.5, 1.5, 1.1), A = (1, 1, −1, 2), ε = 0.2.
        // min(ρA, clip(ρ)A) per sample: (1.2, 0.5, −1.5, 2.2) → loss = −(2.4)/4 = −0.6.
        // d loss / d logp_new = −ρA/4 where the unclipped term is the minimum, else 0:
        // sample 0: clipped (1.2 < 1.5) → 0; sample 1: 0.5 < 0.8 → −0.5/4 = −0.125;
        // sample 2: −1.5 < −1.2 → +1.5/4 = 0.375; sample 3: inside the clip → −2.2/4 = −0.55.
        let lp = Var::new(&[1.5f32.ln(), 0.5f32.ln(), 1.5f32.ln(), 1.1f32.ln()], &dev)?;
        let old = Tensor::zeros(4, candle_core::DType::F32, &dev)?;
        let adv = Tensor::new(&[1.0f32, 1.0, -1.0, 2.0], &dev)?;
        let (loss, ratio) = clipped_surrogate(lp.as_tensor(), &old, &adv, 0.2)?;
        assert!((loss.to_scalar::<f32>()? + 0.6).abs() < 1e-5);
        let r: Vec<f32> = ratio.to_vec1()?;
        assert!((r[0] - 1.5).abs() < 1e-5 && (r[1] - 0.5).abs() < 1e-5);
        let g = loss.backward()?;
        let gl: Vec<f32> = g
            .get(lp.as_tensor())
            .map(|t| t.to_vec1())
            .transpose()?
            .unwrap_or_default();
        for (x, y) in gl.iter().zip([0.0f32, -0.125, 0.375, -0.55]) {
            assert!((x - y).abs() < 1e-5, "{gl:?}");
        }
        Ok(())
    }

    #[test]
    fn huber_is_quadratic_then_linear() -> candle_core::Result<()> {
        let e = Tensor::new(&[0.5f32, -3.0], &Device::Cpu)?;
        // δ = 1: 0.5·0.25 = 0.125 and 1·(3 − 0.5) = 2.5 → mean 1.3125.
        let l: f32 = huber(&e, 1.0)?.to_scalar()?;
        assert!((l - 1.3125).abs() < 1e-6);
        Ok(())
    }

    #[test]
    fn two_part_gradient_equals_the_whole_minibatch_gradient() -> anyhow::Result<()> {
        use policy::net::NetConfig;
        let mut cfg = NetConfig::new(4);
        cfg.hidden = 8;
        cfg.embed = 4;
        let net = ActorCritic::new(cfg, 7)?;
        let n = 7;
        let f = |k: usize, m: f32| ((k as f32 + 1.0) * m).sin();
        let batch = Batch {
            obs_dim: 4,
            obs: (0..n * 4).map(|k| f(k, 0.37)).collect(),
            actions: (0..n * 3).map(|k| f(k, 0.91) * 0.3).collect(),
            logp: (0..n).map(|k| f(k, 1.3) - 1.0).collect(),
            group: vec![1, 1, 1, 2, 2, 3, 3],
            ..Batch::default()
        };
        let adv: Vec<f32> = (0..n).map(|k| f(k, 2.1)).collect();
        let targets: Vec<f32> = (0..n).map(|k| f(k, 0.5) * 2.0).collect();
        let old_values: Vec<f32> = (0..n).map(|k| f(k, 0.7)).collect();
        for value_clip in [0.0, 0.05] {
            let h = Hyper {
                value_clip,
                ..Hyper::default()
            };
            let ctx = PartCtx {
                net: &net,
                batch: &batch,
                adv: &adv,
                targets: &targets,
                old_values: &old_values,
                h: &h,
                total: n,
            };
            let all: Vec<usize> = (0..n).collect();
            let whole = ctx.run(&all, true)?;
            let a = ctx.run(&all[..3], true)?;
            let b = ctx.run(&all[3..], false)?;
            assert!((a.policy_loss + b.policy_loss - whole.policy_loss).abs() < 1e-6);
            assert!((a.value_loss + b.value_loss - whole.value_loss).abs() < 1e-6);
            for (name, v) in net.vars() {
                let t = v.as_tensor();
                let gw: Vec<f32> = whole.grads.get(t).expect("grad").flatten_all()?.to_vec1()?;
                let ga: Vec<f32> = a.grads.get(t).expect("grad").flatten_all()?.to_vec1()?;
                let gb: Vec<f32> = match b.grads.get(t) {
                    Some(g) => g.flatten_all()?.to_vec1()?,
                    None => vec![0.0; ga.len()],
                };
                for k in 0..gw.len() {
                    assert!(
                        (ga[k] + gb[k] - gw[k]).abs() < 1e-5,
                        "{name}[{k}] (value_clip {value_clip}): {} + {} vs {}",
                        ga[k],
                        gb[k],
                        gw[k]
                    );
                }
            }
        }
        Ok(())
    }

    #[test]
    fn parts_are_whole_groups_of_at_most_part_rows() {
        let idx: Vec<usize> = (0..1310).collect();
        let parts = parts_of([300, 300, 100, 600, 10].into_iter(), &idx);
        let spans: Vec<(usize, usize)> = parts.iter().map(|p| (p[0], p.len())).collect();
        // 300 | 300 + 100 (400 ≤ 512) | 600 (one group larger than a part) | 10
        assert_eq!(spans, vec![(0, 300), (300, 400), (700, 600), (1300, 10)]);
        assert_eq!(parts_of(std::iter::empty(), &idx[..0]).len(), 0);
        let one = parts_of([5].into_iter(), &idx[..5]);
        assert_eq!(one, vec![&idx[..5]]);
    }

    #[test]
    fn huber_each_is_elementwise() -> candle_core::Result<()> {
        // Errors −0.5 and −0.8 (δ = 10, quadratic): 0.125 and 0.32.
        let e = Tensor::new(&[-0.5f32, -0.8], &Device::Cpu)?;
        let l: Vec<f32> = huber_each(&e, 10.0)?.to_vec1()?;
        assert!(
            (l[0] - 0.125).abs() < 1e-6 && (l[1] - 0.32).abs() < 1e-6,
            "{l:?}"
        );
        Ok(())
    }
}
