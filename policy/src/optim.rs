//! Optimisation pieces candle lacks or hides: global-norm gradient clipping and an
//! Adam whose moment estimates can be saved and restored (for `--resume`).

use std::collections::{BTreeMap, HashMap};

use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};

use crate::error::Result;

/// The global L2 norm of the gradients of `vars` (missing gradients count as 0).
pub fn global_norm<'a>(grads: &GradStore, vars: impl IntoIterator<Item = &'a Var>) -> Result<f64> {
    let mut s = 0.0f64;
    for v in vars {
        if let Some(g) = grads.get(v.as_tensor()) {
            s += f64::from(g.sqr()?.sum_all()?.to_scalar::<f32>()?);
        }
    }
    Ok(s.sqrt())
}

/// Scales the gradients of `vars` so that their global norm is at most `max_norm`
/// (as `torch.nn.utils.clip_grad_norm_`: factor max_norm / (norm + 1e-6) when the
/// norm exceeds it). Returns the norm before clipping.
pub fn clip_grad_norm<'a>(
    grads: &mut GradStore,
    vars: impl IntoIterator<Item = &'a Var> + Clone,
    max_norm: f64,
) -> Result<f64> {
    let norm = global_norm(grads, vars.clone())?;
    if norm > max_norm {
        let k = max_norm / (norm + 1e-6);
        for v in vars {
            if let Some(g) = grads.remove(v.as_tensor()) {
                grads.insert(v.as_tensor(), g.affine(k, 0.0)?);
            }
        }
    }
    Ok(norm)
}

/// Adam (Kingma & Ba 2015) over named variables, no weight decay.
#[derive(Debug, Clone)]
pub struct Adam {
    /// Learning rate.
    pub lr: f64,
    /// β₁.
    pub beta1: f64,
    /// β₂.
    pub beta2: f64,
    /// ε (MAPPO: 1e-5).
    pub eps: f64,
    /// Steps taken.
    pub steps: u64,
    m: BTreeMap<String, Tensor>,
    v: BTreeMap<String, Tensor>,
}

impl Adam {
    /// A fresh optimiser (β = 0.9, 0.999).
    pub fn new(lr: f64, eps: f64) -> Self {
        Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps,
            steps: 0,
            m: BTreeMap::new(),
            v: BTreeMap::new(),
        }
    }

    /// One step on every variable of `vars` that has a gradient.
    pub fn step(&mut self, vars: &BTreeMap<String, Var>, grads: &GradStore) -> Result<()> {
        self.steps += 1;
        let t = self.steps as i32;
        let c1 = 1.0 - self.beta1.powi(t);
        let c2 = 1.0 - self.beta2.powi(t);
        for (name, var) in vars {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            let g = g.detach();
            let m = match self.m.get(name) {
                Some(m) => (m.affine(self.beta1, 0.0)? + g.affine(1.0 - self.beta1, 0.0)?)?,
                None => g.affine(1.0 - self.beta1, 0.0)?,
            };
            let g2 = g.sqr()?;
            let v = match self.v.get(name) {
                Some(v) => (v.affine(self.beta2, 0.0)? + g2.affine(1.0 - self.beta2, 0.0)?)?,
                None => g2.affine(1.0 - self.beta2, 0.0)?,
            };
            let denom = v.affine(1.0 / c2, 0.0)?.sqrt()?.affine(1.0, self.eps)?;
            let upd = m.affine(self.lr / c1, 0.0)?.div(&denom)?;
            var.set(&var.as_tensor().detach().sub(&upd)?)?;
            self.m.insert(name.clone(), m);
            self.v.insert(name.clone(), v);
        }
        Ok(())
    }

    /// The moment estimates as named tensors (`adam.m.NAME`, `adam.v.NAME`).
    pub fn state_tensors(&self) -> BTreeMap<String, Tensor> {
        let mut out = BTreeMap::new();
        for (k, t) in &self.m {
            out.insert(format!("adam.m.{k}"), t.clone());
        }
        for (k, t) in &self.v {
            out.insert(format!("adam.v.{k}"), t.clone());
        }
        out
    }

    /// Restores the moment estimates written by [`Adam::state_tensors`] and the
    /// step count.
    pub fn restore(&mut self, tensors: &HashMap<String, Tensor>, steps: u64) {
        self.steps = steps;
        self.m.clear();
        self.v.clear();
        for (k, t) in tensors {
            if let Some(n) = k.strip_prefix("adam.m.") {
                self.m.insert(n.to_string(), t.clone());
            } else if let Some(n) = k.strip_prefix("adam.v.") {
                self.v.insert(n.to_string(), t.clone());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn clipping_scales_to_the_max_norm_and_leaves_small_gradients() -> Result<()> {
        let dev = Device::Cpu;
        let a = Var::new(&[1.0f32, 2.0], &dev)?;
        let b = Var::new(&[3.0f32], &dev)?;
        // loss = 3·Σa + 4·Σb → grads (3, 3) and (4): norm √(9 + 9 + 16) = √34.
        let loss = (a.as_tensor().sum_all()?.affine(3.0, 0.0)?
            + b.as_tensor().sum_all()?.affine(4.0, 0.0)?)?;
        let mut g = loss.backward()?;
        let vars = [&a, &b];
        let n = clip_grad_norm(&mut g, vars, 1.0)?;
        assert!((n - 34f64.sqrt()).abs() < 1e-5);
        let after = global_norm(&g, vars)?;
        assert!((after - 1.0).abs() < 1e-5, "{after}");
        let ga: Vec<f32> = g
            .get(a.as_tensor())
            .map(|t| t.to_vec1())
            .transpose()?
            .unwrap_or_default();
        let k = 1.0 / 34f32.sqrt();
        assert!((ga[0] - 3.0 * k).abs() < 1e-5 && (ga[1] - 3.0 * k).abs() < 1e-5);
        // Below the bound: unchanged.
        let n2 = clip_grad_norm(&mut g, vars, 10.0)?;
        assert!((n2 - 1.0).abs() < 1e-5);
        assert!((global_norm(&g, vars)? - 1.0).abs() < 1e-5);
        Ok(())
    }

    #[test]
    fn adam_first_step_moves_each_weight_by_lr_and_restores() -> Result<()> {
        let dev = Device::Cpu;
        let w = Var::new(&[1.0f32, -1.0], &dev)?;
        let mut vars = BTreeMap::new();
        vars.insert("w".to_string(), w.clone());
        let mut opt = Adam::new(0.1, 1e-8);
        // d/dw Σ w² = 2w: Adam's first step is −lr·sign(g).
        let g = w.as_tensor().sqr()?.sum_all()?.backward()?;
        opt.step(&vars, &g)?;
        let v: Vec<f32> = w.as_tensor().to_vec1()?;
        assert!(
            (v[0] - 0.9).abs() < 1e-6 && (v[1] + 0.9).abs() < 1e-6,
            "{v:?}"
        );
        // Save / restore gives the same next step.
        let st: HashMap<String, Tensor> = opt.state_tensors().into_iter().collect();
        let mut opt2 = Adam::new(0.1, 1e-8);
        opt2.restore(&st, opt.steps);
        let w2 = Var::new(&[0.9f32, -0.9], &dev)?;
        let mut vars2 = BTreeMap::new();
        vars2.insert("w".to_string(), w2.clone());
        let g = w.as_tensor().sqr()?.sum_all()?.backward()?;
        opt.step(&vars, &g)?;
        let g2 = w2.as_tensor().sqr()?.sum_all()?.backward()?;
        opt2.step(&vars2, &g2)?;
        assert_eq!(
            w.as_tensor().to_vec1::<f32>()?,
            w2.as_tensor().to_vec1::<f32>()?
        );
        Ok(())
    }
}
