//! The training rollout's networks on plain numbers: the actor's means and the pooled
//! critic's values for a batch of observations, each row computed on its own in a
//! fixed order.
//!
//! Why not candle: gemm (candle's CPU matmul) picks its kernel by the matrix shape, so a
//! row's bits depend on how many other rows share its batch (measured: a product with
//! 1–4 rows differs from one with 5 or more; with 3 outputs, fewer than 100 rows
//! differ from more). A rollout's batch is every flying drone of every environment of
//! the update, so with candle an episode's trajectory depended on the other episodes
//! it was collected with. Here every output is Σ_k x_k·w_k in input order (a multiply
//! then an add, never fused), then the bias, then [`crate::act::tanh_f32`] for hidden
//! layers: a row's outputs depend on that row alone (and, through the critic's pooling,
//! on its swarm's rows at that decision, summed in row order), and on no CPU feature.
//! That is what lets `trainer worker` collect a share of an update's episodes in
//! batches of its own and give exactly the samples in-process training gives. The
//! loops run over outputs innermost, so the compiler vectorises them without
//! reordering any sum.

use policy_infer::actor::MeanOutput;

use crate::act::tanh_f32;
use crate::error::Result;
use crate::net::ActorCritic;

/// One dense layer, its weight stored transposed (inputs × outputs) so the inner loop
/// runs over outputs.
#[derive(Debug, Clone, PartialEq)]
struct Layer {
    inputs: usize,
    outputs: usize,
    /// `wt[k·outputs + j]` = W[j][k].
    wt: Vec<f32>,
    bias: Vec<f32>,
}

impl Layer {
    fn of(net: &ActorCritic, name: &str) -> Result<Self> {
        let w = net
            .vars()
            .get(&format!("{name}.weight"))
            .map(|v| v.as_tensor().clone());
        let b = net
            .vars()
            .get(&format!("{name}.bias"))
            .map(|v| v.as_tensor().clone());
        let (Some(w), Some(b)) = (w, b) else {
            return Err(candle_core::Error::Msg(format!("no layer {name}")).into());
        };
        let (outputs, inputs) = w.dims2()?;
        let wt: Vec<f32> = w.t()?.contiguous()?.flatten_all()?.to_vec1()?;
        let bias: Vec<f32> = b.to_vec1()?;
        Ok(Self {
            inputs,
            outputs,
            wt,
            bias,
        })
    }

    /// Many rows (`x`: rows × inputs, `y`: rows × outputs), each exactly as [`Layer::row`]
    /// computes it: blocks of 4 rows × 16 outputs keep their sums in registers and share
    /// each weight load (3× fewer memory operations than row by row); the rest row by row.
    fn rows(&self, x: &[f32], y: &mut [f32], squash: bool) {
        const R: usize = 4;
        const J: usize = 16;
        let (i, o) = (self.inputs, self.outputs);
        let n = x.len() / i.max(1);
        let full = n / R * R;
        for r0 in (0..full).step_by(R) {
            let xs = &x[r0 * i..(r0 + R) * i];
            let ys = &mut y[r0 * o..(r0 + R) * o];
            let mut j0 = 0;
            while j0 + J <= o {
                let mut acc = [[0.0f32; J]; R];
                for k in 0..i {
                    let w = &self.wt[k * o + j0..k * o + j0 + J];
                    for (r, a) in acc.iter_mut().enumerate() {
                        let xk = xs[r * i + k];
                        for (aj, wj) in a.iter_mut().zip(w) {
                            *aj += xk * wj;
                        }
                    }
                }
                for (r, a) in acc.iter().enumerate() {
                    let yr = &mut ys[r * o + j0..r * o + j0 + J];
                    for ((yj, aj), bj) in yr.iter_mut().zip(a).zip(&self.bias[j0..j0 + J]) {
                        *yj = aj + bj;
                    }
                }
                j0 += J;
            }
            if j0 < o {
                // Leftover outputs (the mean layer's 3, the value's 1): one at a time.
                for r in 0..R {
                    let xr = &xs[r * i..(r + 1) * i];
                    for j in j0..o {
                        let mut s = 0.0f32;
                        for (k, xk) in xr.iter().enumerate() {
                            s += xk * self.wt[k * o + j];
                        }
                        ys[r * o + j] = s + self.bias[j];
                    }
                }
            }
            if squash {
                for v in ys.iter_mut() {
                    *v = tanh_f32(*v);
                }
            }
        }
        for r in full..n {
            self.row(&x[r * i..(r + 1) * i], &mut y[r * o..(r + 1) * o], squash);
        }
    }

    /// One row: `y = x·Wᵀ` (summed over inputs in order) `+ b`, through tanh if `squash`.
    #[inline]
    fn row(&self, x: &[f32], y: &mut [f32], squash: bool) {
        y.fill(0.0);
        for (k, xk) in x.iter().enumerate().take(self.inputs) {
            let w = &self.wt[k * self.outputs..(k + 1) * self.outputs];
            for (yj, wj) in y.iter_mut().zip(w) {
                *yj += xk * wj;
            }
        }
        for (yj, bj) in y.iter_mut().zip(&self.bias) {
            *yj += bj;
        }
        if squash {
            for yj in y.iter_mut() {
                *yj = tanh_f32(*yj);
            }
        }
    }
}

/// The actor and critic of an [`ActorCritic`], copied into plain numbers for a rollout
/// (the parameters are frozen during one).
#[derive(Debug, Clone, PartialEq)]
pub struct RolloutNet {
    obs_dim: usize,
    embed: usize,
    hidden: usize,
    mean_output: MeanOutput,
    actor: [Layer; 3],
    phi: Layer,
    critic: [Layer; 3],
    /// The Gaussian's log-std (A).
    pub log_std: Vec<f32>,
}

impl RolloutNet {
    /// A copy of `net`'s current parameters.
    pub fn of(net: &ActorCritic) -> Result<Self> {
        let log_std: Vec<f32> = net.log_std().to_vec1()?;
        Ok(Self {
            obs_dim: net.config.obs_dim,
            embed: net.config.embed,
            hidden: net.config.hidden,
            mean_output: net.config.mean_output,
            actor: [
                Layer::of(net, "actor.l0")?,
                Layer::of(net, "actor.l1")?,
                Layer::of(net, "actor.mu")?,
            ],
            phi: Layer::of(net, "critic.phi")?,
            critic: [
                Layer::of(net, "critic.l0")?,
                Layer::of(net, "critic.l1")?,
                Layer::of(net, "critic.v")?,
            ],
            log_std,
        })
    }

    /// Observation length D.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Action means (rows × 3, units of v_max) of normalised observations (rows × D).
    pub fn actor_means(&self, obs: &[f32]) -> Vec<f32> {
        let d = self.obs_dim;
        let rows = obs.len() / d.max(1);
        let a = self.actor[2].outputs;
        let mut out = vec![0.0f32; rows * a];
        let mut h0 = vec![0.0f32; rows * self.hidden];
        let mut h1 = vec![0.0f32; rows * self.hidden];
        let squash = self.mean_output == MeanOutput::Tanh;
        self.actor[0].rows(&obs[..rows * d], &mut h0, true);
        self.actor[1].rows(&h0, &mut h1, true);
        self.actor[2].rows(&h1, &mut out, squash);
        out
    }

    /// Values (one per row, in the critic's normalised units) of normalised
    /// observations (rows × D); `group[r]` is row r's swarm (dense ids `0..groups`):
    /// the critic pools φ over a swarm's rows, summed in row order, then divided by
    /// the swarm's size (the deep-set critic of [`ActorCritic::values`]).
    pub fn values(&self, obs: &[f32], group: &[u32], groups: usize) -> Vec<f32> {
        let (d, e) = (self.obs_dim, self.embed);
        let rows = group.len();
        let mut phi = vec![0.0f32; rows * e];
        self.phi.rows(&obs[..rows * d], &mut phi, true);
        let mut pooled = vec![0.0f32; groups * e];
        let mut size = vec![0u32; groups];
        for (f, g) in phi.chunks_exact(e.max(1)).zip(group) {
            let p = &mut pooled[*g as usize * e..(*g as usize + 1) * e];
            for (a, b) in p.iter_mut().zip(f) {
                *a += b;
            }
            size[*g as usize] += 1;
        }
        for (p, n) in pooled.chunks_exact_mut(e.max(1)).zip(&size) {
            let n = *n as f32;
            for a in p.iter_mut() {
                *a /= n;
            }
        }
        let mut input = Vec::with_capacity(rows * (d + e));
        for (x, g) in obs.chunks_exact(d).zip(group) {
            input.extend_from_slice(x);
            input.extend_from_slice(&pooled[*g as usize * e..(*g as usize + 1) * e]);
        }
        let mut h0 = vec![0.0f32; rows * self.hidden];
        let mut h1 = vec![0.0f32; rows * self.hidden];
        let mut out = vec![0.0f32; rows];
        self.critic[0].rows(&input, &mut h0, true);
        self.critic[1].rows(&h0, &mut h1, true);
        self.critic[2].rows(&h1, &mut out, false);
        out
    }
}
