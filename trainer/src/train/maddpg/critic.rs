//! MADDPG's centralised critic Qᵢ(s, a₁..a_N) for any N, and Polyak averaging.
//!
//! Deep set over the swarm, like MAPPO's V critic: every drone j of the same
//! swarm-step (environment, decision) is embedded with its action,
//! ψ(oⱼ, aⱼ) = tanh(W_ψ [oⱼ, aⱼ] + b), the embeddings are mean-pooled, and
//! [oᵢ, aᵢ, mean ψ] → hidden → hidden (tanh) → Qᵢ (linear). The pool includes drone i
//! itself (as MAPPO's critic does), so Qᵢ is invariant to the other drones'
//! order and defined for any swarm size. One critic (parameter-shared, like the
//! actor) serves every drone.
//!
//! Initialisation: orthogonal (gain √2 hidden, 1 for the Q layer), biases zero,
//! from [`flock::rng::Rng`].

use std::collections::{BTreeMap, HashMap};

use candle_core::{DType, Device, Tensor, Var};
use flock::rng::Rng;
use policy::act::{add_bias, tanh_bias};
use policy::init::orthogonal;
use policy::net::Groups;

/// Action dimension.
pub const ACT: usize = 3;

/// The Q critic's parameters (names `q.psi`, `q.l0`, `q.l1`, `q.out`).
#[derive(Debug, Clone)]
pub struct QCritic {
    /// Observation length D.
    pub obs_dim: usize,
    /// Hidden width.
    pub hidden: usize,
    /// Width of the per-drone embedding ψ.
    pub embed: usize,
    vars: BTreeMap<String, Var>,
}

fn linear(x: &Tensor, w: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    add_bias(&x.matmul(&w.t()?)?, b)
}

fn linear_tanh(x: &Tensor, w: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    tanh_bias(&x.matmul(&w.t()?)?, b)
}

impl QCritic {
    /// Name → shape of every parameter.
    pub fn shapes(obs_dim: usize, hidden: usize, embed: usize) -> Vec<(String, Vec<usize>)> {
        let (d, h, e) = (obs_dim + ACT, hidden, embed);
        let mut v = Vec::new();
        for (n, i, o) in [
            ("q.psi", d, e),
            ("q.l0", d + e, h),
            ("q.l1", h, h),
            ("q.out", h, 1),
        ] {
            v.push((format!("{n}.weight"), vec![o, i]));
            v.push((format!("{n}.bias"), vec![o]));
        }
        v
    }

    /// A freshly initialised critic (orthogonal, from `seed`).
    pub fn new(
        obs_dim: usize,
        hidden: usize,
        embed: usize,
        seed: u64,
    ) -> candle_core::Result<Self> {
        let mut rng = Rng::new(seed);
        let mut vars = BTreeMap::new();
        for (name, shape) in Self::shapes(obs_dim, hidden, embed) {
            let data = if name.ends_with(".bias") {
                vec![0.0; shape[0]]
            } else {
                let gain = if name == "q.out.weight" {
                    1.0
                } else {
                    std::f64::consts::SQRT_2
                };
                orthogonal(shape[0], shape[1], gain, &mut rng)
            };
            let t = Tensor::from_vec(data, shape.as_slice(), &Device::Cpu)?;
            vars.insert(name, Var::from_tensor(&t)?);
        }
        Ok(Self {
            obs_dim,
            hidden,
            embed,
            vars,
        })
    }

    /// A critic from named tensors (deep copies), checking every name and shape.
    pub fn from_tensors(
        obs_dim: usize,
        hidden: usize,
        embed: usize,
        tensors: &HashMap<String, Tensor>,
    ) -> anyhow::Result<Self> {
        let mut vars = BTreeMap::new();
        for (name, shape) in Self::shapes(obs_dim, hidden, embed) {
            let t = tensors
                .get(&name)
                .ok_or_else(|| anyhow::anyhow!("critic tensor `{name}` missing"))?;
            if t.dims() != shape.as_slice() {
                anyhow::bail!(
                    "critic tensor `{name}`: shape {:?}, expected {shape:?}",
                    t.dims()
                );
            }
            vars.insert(name, Var::from_tensor(&t.to_dtype(DType::F32)?.copy()?)?);
        }
        Ok(Self {
            obs_dim,
            hidden,
            embed,
            vars,
        })
    }

    /// An independent copy (new storage): a target network.
    pub fn deep_copy(&self) -> anyhow::Result<Self> {
        let t: HashMap<String, Tensor> = self
            .vars
            .iter()
            .map(|(k, v)| Ok((k.clone(), v.as_tensor().copy()?)))
            .collect::<candle_core::Result<_>>()?;
        Self::from_tensors(self.obs_dim, self.hidden, self.embed, &t)
    }

    /// The parameters by name.
    pub fn vars(&self) -> &BTreeMap<String, Var> {
        &self.vars
    }

    fn t(&self, name: &str) -> &Tensor {
        // Every name used is in `shapes`, inserted at construction.
        self.vars[name].as_tensor()
    }

    /// ψ([o, a]) of every row (B × E).
    fn psi(&self, oa: &Tensor) -> candle_core::Result<Tensor> {
        linear_tanh(oa, self.t("q.psi.weight"), self.t("q.psi.bias"))
    }

    /// Per row, the mean of `rows` (B × E) over its group (B × E).
    fn pool(rows: &Tensor, groups: &Groups) -> candle_core::Result<Tensor> {
        let dev = rows.device();
        let (b, e) = rows.dims2()?;
        let padded = Tensor::cat(&[rows, &Tensor::zeros((1, e), DType::F32, dev)?], 0)?;
        let idx = Tensor::from_slice(&groups.pad_index, groups.pad_index.len(), dev)?;
        let sum = padded
            .index_select(&idx, 0)?
            .reshape((groups.count, groups.max_size, e))?
            .sum(1)?;
        let sizes = Tensor::from_slice(&groups.sizes, (groups.count, 1), dev)?;
        let mean = sum.broadcast_div(&sizes)?;
        let sg = Tensor::from_slice(&groups.sample_group, b, dev)?;
        mean.index_select(&sg, 0)
    }

    fn head(&self, oa: &Tensor, pooled: &Tensor) -> candle_core::Result<Tensor> {
        let x = Tensor::cat(&[oa, pooled], 1)?;
        let h = linear_tanh(&x, self.t("q.l0.weight"), self.t("q.l0.bias"))?;
        let h = linear_tanh(&h, self.t("q.l1.weight"), self.t("q.l1.bias"))?;
        linear(&h, self.t("q.out.weight"), self.t("q.out.bias"))?.squeeze(1)
    }

    /// Qᵢ (B) of normalised observations (B × D) and actions (B × 3) whose
    /// swarm-steps are `groups`: every drone's action is the given one.
    pub fn q(&self, obs: &Tensor, act: &Tensor, groups: &Groups) -> candle_core::Result<Tensor> {
        let oa = Tensor::cat(&[obs, act], 1)?;
        let pooled = Self::pool(&self.psi(&oa)?, groups)?;
        self.head(&oa, &pooled)
    }

    /// Qᵢ(s, a₁..aᵢ₋₁, `own`ᵢ, aᵢ₊₁..a_N) for every row i at once: drone i's action
    /// replaced by `own` (the actor's), the other drones' actions `act` (the
    /// replay buffer's) — MADDPG's policy-gradient critic. The pool is
    /// mean ψ(·, act) + (ψ(oᵢ, ownᵢ) − ψ(oᵢ, actᵢ)) / nᵢ.
    pub fn q_own_action(
        &self,
        obs: &Tensor,
        act: &Tensor,
        own: &Tensor,
        groups: &Groups,
    ) -> candle_core::Result<Tensor> {
        let dev = obs.device();
        let b = obs.dim(0)?;
        let oa = Tensor::cat(&[obs, act], 1)?;
        let oo = Tensor::cat(&[obs, own], 1)?;
        let psi_buf = self.psi(&oa)?.detach();
        let psi_own = self.psi(&oo)?;
        let n: Vec<f32> = groups
            .sample_group
            .iter()
            .map(|g| 1.0 / groups.sizes[*g as usize])
            .collect();
        let inv_n = Tensor::from_vec(n, (b, 1), dev)?;
        let pooled =
            (Self::pool(&psi_buf, groups)? + psi_own.sub(&psi_buf)?.broadcast_mul(&inv_n)?)?;
        self.head(&oo, &pooled)
    }
}

/// Polyak averaging θ' ← τ θ + (1 − τ) θ' of every target variable whose name
/// `online` also has.
pub fn polyak(
    target: &BTreeMap<String, Var>,
    online: &BTreeMap<String, Var>,
    tau: f64,
) -> candle_core::Result<()> {
    for (name, t) in target {
        if let Some(o) = online.get(name) {
            let new = (o.as_tensor().affine(tau, 0.0)? + t.as_tensor().affine(1.0 - tau, 0.0)?)?;
            t.set(&new.detach())?;
        }
    }
    Ok(())
}
