//! The networks: a parameter-shared actor and a permutation-invariant centralised
//! critic, built on candle from explicitly named [`Var`]s (so they can be saved,
//! loaded and optimised by name).
//!
//! - **Actor** π(a | oᵢ): oᵢ → 64 → 64 (tanh) → μ (3, linear, or tanh-squashed
//!   when [`NetConfig::mean_output`] is [`MeanOutput::Tanh`]: MADDPG's
//!   deterministic bounded actor); a state-independent log-std vector (3). Actions
//!   are in units of v_max and clipped to [−1, 1] per component before scaling
//!   (the log-density is of the unclipped sample).
//! - **Critic** V(s, oᵢ) (deep set, Zaheer et al. 2017): every flying drone j of the
//!   same swarm at the same step is embedded, φ(oⱼ) = tanh(W_φ oⱼ + b), the
//!   embeddings are mean-pooled, and [oᵢ, mean φ] → 64 → 64 (tanh) → value. Mean
//!   pooling makes it independent of the drones' order and of their number, so one
//!   critic serves any swarm size.
//!
//! The sizes ([`NetConfig`]) and the plain-number actor that evaluation runs
//! ([`ActorWeights`]) live in `policy_infer::actor` (re-exported here), so the agent
//! binary flies a policy without linking candle.
//!
//! Initialisation: orthogonal (gain √2 hidden, 0.01 for μ, 1 for the value), biases
//! zero, from [`flock::rng::Rng`].

use std::collections::BTreeMap;

use candle_core::{DType, Device, Tensor, Var};
use flock::rng::Rng;
pub use policy_infer::actor::{ActorWeights, Dense, MeanOutput, NetConfig};

use crate::act::{add_bias, tanh, tanh_bias};
use crate::error::Result;
use crate::init::orthogonal;

/// How the samples of a batch form swarms (groups): the critic pools over a group.
#[derive(Debug, Clone, PartialEq)]
pub struct Groups {
    /// Number of groups G.
    pub count: usize,
    /// Largest group size.
    pub max_size: usize,
    /// G × max_size sample indices, padded with B (a zero row).
    pub pad_index: Vec<u32>,
    /// Size of each group.
    pub sizes: Vec<f32>,
    /// Group of each sample.
    pub sample_group: Vec<u32>,
}

impl Groups {
    /// Groups from the group id of each sample (ids need not be dense or sorted).
    pub fn from_ids(ids: &[u64]) -> Self {
        let mut dense: BTreeMap<u64, u32> = BTreeMap::new();
        for id in ids {
            let n = dense.len() as u32;
            dense.entry(*id).or_insert(n);
        }
        let count = dense.len();
        let sample_group: Vec<u32> = ids.iter().map(|id| dense[id]).collect();
        let mut members: Vec<Vec<u32>> = vec![Vec::new(); count];
        for (k, g) in sample_group.iter().enumerate() {
            members[*g as usize].push(k as u32);
        }
        let max_size = members.iter().map(Vec::len).max().unwrap_or(0);
        let pad = ids.len() as u32;
        let mut pad_index = Vec::with_capacity(count * max_size);
        for m in &members {
            pad_index.extend_from_slice(m);
            pad_index.extend(std::iter::repeat_n(pad, max_size - m.len()));
        }
        Self {
            count,
            max_size,
            pad_index,
            sizes: members.iter().map(|m| m.len() as f32).collect(),
            sample_group,
        }
    }
}

/// Actor and critic parameters.
#[derive(Debug, Clone)]
pub struct ActorCritic {
    /// Sizes.
    pub config: NetConfig,
    vars: BTreeMap<String, Var>,
}

fn linear(x: &Tensor, w: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    add_bias(&x.matmul(&w.t()?)?, b)
}

/// tanh(x Wᵀ + b), the bias and tanh in one pass ([`tanh_bias`]).
fn linear_tanh(x: &Tensor, w: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    tanh_bias(&x.matmul(&w.t()?)?, b)
}

impl ActorCritic {
    /// Freshly initialised networks (orthogonal, from `seed`).
    pub fn new(config: NetConfig, seed: u64) -> Result<Self> {
        let mut rng = Rng::new(seed);
        let mut vars = BTreeMap::new();
        for (name, shape) in config.shapes() {
            let data: Vec<f32> = if name.ends_with(".bias") {
                vec![0.0; shape[0]]
            } else if name == "actor.log_std" {
                (0..shape[0])
                    .map(|k| {
                        if k == 2 {
                            config.log_std_init_z
                        } else {
                            config.log_std_init
                        }
                    })
                    .collect()
            } else {
                let gain = match name.as_str() {
                    "actor.mu.weight" => 0.01,
                    "critic.v.weight" => 1.0,
                    _ => std::f64::consts::SQRT_2,
                };
                orthogonal(shape[0], shape[1], gain, &mut rng)
            };
            let t = Tensor::from_vec(data, shape.as_slice(), &Device::Cpu)?;
            vars.insert(name, Var::from_tensor(&t)?);
        }
        Ok(Self { config, vars })
    }

    /// Networks from named tensors (a loaded checkpoint); `Err((name, msg))` names a
    /// missing or misshapen tensor.
    pub fn from_tensors(
        config: NetConfig,
        tensors: &std::collections::HashMap<String, Tensor>,
    ) -> std::result::Result<Self, (String, String)> {
        let mut vars = BTreeMap::new();
        for (name, shape) in config.shapes() {
            let t = tensors
                .get(&name)
                .ok_or_else(|| (name.clone(), "missing".to_string()))?;
            if t.dims() != shape.as_slice() {
                return Err((name, format!("shape {:?}, expected {shape:?}", t.dims())));
            }
            let t = t
                .to_dtype(DType::F32)
                .and_then(|t| Var::from_tensor(&t))
                .map_err(|e| (name.clone(), e.to_string()))?;
            vars.insert(name, t);
        }
        Ok(Self { config, vars })
    }

    /// All parameters by name (a deep copy of their current values).
    pub fn tensors(&self) -> Result<BTreeMap<String, Tensor>> {
        let mut out = BTreeMap::new();
        for (k, v) in &self.vars {
            out.insert(k.clone(), v.as_tensor().copy()?);
        }
        Ok(out)
    }

    /// The parameters by name.
    pub fn vars(&self) -> &BTreeMap<String, Var> {
        &self.vars
    }

    fn t(&self, name: &str) -> &Tensor {
        // Every name used below is in `NetConfig::shapes`, inserted at construction.
        self.vars[name].as_tensor()
    }

    /// Action means (B × A, units of v_max) for normalised observations (B × D).
    pub fn actor_mean(&self, obs: &Tensor) -> Result<Tensor> {
        let h = linear_tanh(obs, self.t("actor.l0.weight"), self.t("actor.l0.bias"))?;
        let h = linear_tanh(&h, self.t("actor.l1.weight"), self.t("actor.l1.bias"))?;
        let mu = linear(&h, self.t("actor.mu.weight"), self.t("actor.mu.bias"))?;
        Ok(match self.config.mean_output {
            MeanOutput::Linear => mu,
            MeanOutput::Tanh => tanh(&mu)?,
        })
    }

    /// The state-independent log-std (A).
    pub fn log_std(&self) -> &Tensor {
        self.t("actor.log_std")
    }

    /// Values (B, in the critic's normalised units) of normalised observations
    /// (B × D) whose swarms are `groups`.
    pub fn values(&self, obs: &Tensor, groups: &Groups) -> Result<Tensor> {
        let dev = obs.device();
        let b = obs.dim(0)?;
        let e = self.config.embed;
        let phi = linear_tanh(obs, self.t("critic.phi.weight"), self.t("critic.phi.bias"))?;
        let phi = Tensor::cat(&[&phi, &Tensor::zeros((1, e), DType::F32, dev)?], 0)?;
        let idx = Tensor::from_slice(&groups.pad_index, groups.pad_index.len(), dev)?;
        let pooled = phi
            .index_select(&idx, 0)?
            .reshape((groups.count, groups.max_size, e))?
            .sum(1)?;
        let sizes = Tensor::from_slice(&groups.sizes, (groups.count, 1), dev)?;
        let pooled = pooled.broadcast_div(&sizes)?;
        let sg = Tensor::from_slice(&groups.sample_group, b, dev)?;
        let per = pooled.index_select(&sg, 0)?;
        let x = Tensor::cat(&[obs, &per], 1)?;
        let h = linear_tanh(&x, self.t("critic.l0.weight"), self.t("critic.l0.bias"))?;
        let h = linear_tanh(&h, self.t("critic.l1.weight"), self.t("critic.l1.bias"))?;
        Ok(linear(&h, self.t("critic.v.weight"), self.t("critic.v.bias"))?.squeeze(1)?)
    }

    /// Plain-number copy of the actor: what every evaluation runs
    /// ([`ActorWeights::mean`], bit-reproducible; see `policy_infer::actor`).
    pub fn actor_weights(&self) -> Result<ActorWeights> {
        let mut layers = Vec::new();
        for n in policy_infer::actor::ACTOR_LAYERS {
            let w = self.t(&format!("{n}.weight"));
            let (o, i) = w.dims2()?;
            layers.push(Dense {
                inputs: i,
                outputs: o,
                weight: w.flatten_all()?.to_vec1()?,
                bias: self.t(&format!("{n}.bias")).to_vec1()?,
            });
        }
        Ok(ActorWeights {
            layers,
            log_std: self.log_std().to_vec1()?,
            mean_output: self.config.mean_output,
        })
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// |plain − candle| ≤ 1e-5 · max(|candle|, 1): 1e-5 relative, and for outputs
    /// below 1 (v_max) 1e-5 of v_max. An output near zero is a sum of terms of order
    /// 1 that cancel; its f32 rounding (~1e-7 absolute, summed in different orders)
    /// has no meaningful relative size.
    pub(crate) fn close(plain: f32, candle: f32) -> bool {
        (plain - candle).abs() <= 1e-5 * candle.abs().max(1.0)
    }

    #[test]
    fn plain_actor_matches_candle_on_random_inputs_and_networks() -> Result<()> {
        // Random networks (orthogonal init, random biases, a scaled mean layer) and
        // random inputs (normal, then ±10: what the clipped normaliser can give).
        let mut rng = Rng::new(2027);
        let mut worst = 0.0f32;
        for trial in 0..6 {
            let mut cfg = NetConfig::new(80);
            cfg.mean_output = if trial % 2 == 0 {
                MeanOutput::Linear
            } else {
                MeanOutput::Tanh
            };
            let net = ActorCritic::new(cfg, 100 + trial)?;
            let mut map: std::collections::HashMap<String, Tensor> =
                net.tensors()?.into_iter().collect();
            for (name, shape) in cfg.actor_shapes() {
                if name.ends_with(".bias") {
                    let b: Vec<f32> = (0..shape[0]).map(|_| rng.normal() as f32 * 0.3).collect();
                    map.insert(name, Tensor::from_vec(b, shape[0], &Device::Cpu)?);
                }
            }
            map.insert(
                "actor.mu.weight".into(),
                map["actor.mu.weight"].affine(100.0, 0.0)?,
            );
            let net = ActorCritic::from_tensors(cfg, &map).map_err(|(n, m)| {
                crate::PolicyError::Candle(candle_core::Error::Msg(format!("{n}: {m}")))
            })?;
            let rows = 64;
            let obs: Vec<f32> = (0..rows * 80)
                .map(|k| {
                    let z = rng.normal() as f32;
                    if k % 7 == 0 {
                        z.signum() * 10.0
                    } else {
                        z
                    }
                })
                .collect();
            let x = Tensor::from_slice(&obs, (rows, 80), &Device::Cpu)?;
            let want: Vec<Vec<f32>> = net.actor_mean(&x)?.to_vec2()?;
            let aw = net.actor_weights()?;
            let mut scratch = [Vec::new(), Vec::new()];
            for (r, w) in want.iter().enumerate() {
                let mut out = [0.0; 3];
                aw.mean(&obs[r * 80..(r + 1) * 80], &mut scratch, &mut out);
                for k in 0..3 {
                    assert!(close(out[k], w[k]), "trial {trial} row {r}: {out:?} {w:?}");
                    if w[k].abs() > 0.1 {
                        worst = worst.max((out[k] - w[k]).abs() / w[k].abs());
                    }
                }
            }
        }
        eprintln!("largest relative difference plain vs candle (|μ| > 0.1): {worst:e}");
        assert!(
            worst > 0.0,
            "different summation orders should differ somewhere"
        );
        Ok(())
    }

    #[test]
    fn plain_actor_matches_candle_for_both_mean_outputs() -> Result<()> {
        let obs: Vec<f32> = (0..21).map(|k| (k as f32 * 0.37).sin()).collect();
        let x = Tensor::from_slice(&obs, (3, 7), &Device::Cpu)?;
        let mut outs = Vec::new();
        for mo in [MeanOutput::Linear, MeanOutput::Tanh] {
            let mut cfg = NetConfig::new(7);
            cfg.mean_output = mo;
            let net = ActorCritic::new(cfg, 3)?;
            let mut map: std::collections::HashMap<String, Tensor> =
                net.tensors()?.into_iter().collect();
            // Large weights so that tanh(μ) differs visibly from μ.
            map.insert(
                "actor.mu.weight".into(),
                map["actor.mu.weight"].affine(300.0, 0.2)?,
            );
            let net = ActorCritic::from_tensors(cfg, &map).map_err(|(n, m)| {
                crate::PolicyError::Candle(candle_core::Error::Msg(format!("{n}: {m}")))
            })?;
            let want: Vec<Vec<f32>> = net.actor_mean(&x)?.to_vec2()?;
            let aw = net.actor_weights()?;
            let mut scratch = [Vec::new(), Vec::new()];
            for r in 0..3 {
                let mut out = [0.0; 3];
                aw.mean(&obs[r * 7..(r + 1) * 7], &mut scratch, &mut out);
                for k in 0..3 {
                    assert!(close(out[k], want[r][k]), "{mo:?} {out:?} {want:?}");
                }
            }
            outs.push(want);
        }
        // Same weights: the tanh actor is tanh of the linear one, and bounded.
        let mut beyond = false;
        for (l, t) in outs[0].iter().flatten().zip(outs[1].iter().flatten()) {
            assert!((l.tanh() - t).abs() < 1e-5, "{l} {t}");
            assert!(t.abs() < 1.0);
            beyond |= l.abs() > 1.0;
        }
        assert!(beyond, "test weights should push the linear mean beyond ±1");
        // (That old metadata without `mean_output` reads as linear is tested in
        // policy_infer::actor.)
        Ok(())
    }

    #[test]
    fn plain_actor_matches_candle_and_critic_is_permutation_invariant() -> Result<()> {
        let cfg = NetConfig::new(7);
        let mut net = ActorCritic::new(cfg, 3)?;
        // Make the mean layer non-trivial.
        let t = net.tensors()?;
        let mut map: std::collections::HashMap<String, Tensor> = t.into_iter().collect();
        map.insert(
            "actor.mu.weight".into(),
            map["actor.mu.weight"].affine(100.0, 0.1)?,
        );
        net = ActorCritic::from_tensors(cfg, &map).map_err(|(n, m)| {
            crate::PolicyError::Candle(candle_core::Error::Msg(format!("{n}: {m}")))
        })?;
        let obs: Vec<f32> = (0..21).map(|k| (k as f32 * 0.37).sin()).collect();
        let x = Tensor::from_slice(&obs, (3, 7), &Device::Cpu)?;
        let want: Vec<Vec<f32>> = net.actor_mean(&x)?.to_vec2()?;
        let aw = net.actor_weights()?;
        let mut scratch = [Vec::new(), Vec::new()];
        for r in 0..3 {
            let mut out = [0.0; 3];
            aw.mean(&obs[r * 7..(r + 1) * 7], &mut scratch, &mut out);
            for k in 0..3 {
                assert!(close(out[k], want[r][k]), "{out:?} {:?}", want[r]);
            }
        }
        // Critic: one group of 3; permuting the rows permutes the values.
        let g = Groups::from_ids(&[4, 4, 4]);
        let v: Vec<f32> = net.values(&x, &g)?.to_vec1()?;
        let perm = Tensor::new(&[2u32, 0, 1], &Device::Cpu)?;
        let vp: Vec<f32> = net.values(&x.index_select(&perm, 0)?, &g)?.to_vec1()?;
        for (a, b) in [(0, 2), (1, 0), (2, 1)] {
            assert!((vp[a] - v[b]).abs() < 1e-5);
        }
        // Two groups: the first sample's value depends only on its own group.
        let g2 = Groups::from_ids(&[1, 1, 2]);
        assert_eq!(g2.count, 2);
        assert_eq!(g2.pad_index, vec![0, 1, 2, 3]);
        let v2: Vec<f32> = net.values(&x, &g2)?.to_vec1()?;
        let x01 = x.narrow(0, 0, 2)?;
        let v01: Vec<f32> = net.values(&x01, &Groups::from_ids(&[0, 0]))?.to_vec1()?;
        assert!((v2[0] - v01[0]).abs() < 1e-5 && (v2[1] - v01[1]).abs() < 1e-5);
        Ok(())
    }
}
