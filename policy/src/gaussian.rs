//! The diagonal Gaussian action distribution with a state-independent log-std
//! (candle has no distributions module): log-density and entropy as candle ops
//! for the PPO loss, and the same formulas on plain `f32` for rollouts.
//!
//! For mean μ, log-std s (σ = eˢ) in A dimensions:
//! log p(a) = Σᵢ −½((aᵢ − μᵢ)/σᵢ)² − sᵢ − ½ ln 2π, and H = Σᵢ sᵢ + ½(1 + ln 2π).

use candle_core::{Result, Tensor};
use flock::rng::Rng;

const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;

/// Log-density of `actions` (B × A) under N(`mean` (B × A), diag(exp(`log_std`) (A))²), shape B.
pub fn log_prob(mean: &Tensor, log_std: &Tensor, actions: &Tensor) -> Result<Tensor> {
    let a = mean.dim(1)?;
    let z = actions
        .sub(mean)?
        .broadcast_div(&log_std.exp()?.unsqueeze(0)?)?;
    let quad = z.sqr()?.sum(1)?.affine(-0.5, 0.0)?;
    let norm = log_std.sum_all()?.affine(1.0, HALF_LN_2PI * a as f64)?;
    quad.broadcast_sub(&norm)
}

/// Entropy of the distribution (a scalar; the same for every state).
pub fn entropy(log_std: &Tensor) -> Result<Tensor> {
    let a = log_std.dim(0)?;
    log_std
        .sum_all()?
        .affine(1.0, (0.5 + HALF_LN_2PI) * a as f64)
}

/// [`log_prob`] of one action on plain numbers.
pub fn log_prob_f32(mean: &[f32], log_std: &[f32], action: &[f32]) -> f32 {
    let mut lp = 0.0f64;
    for ((m, s), a) in mean.iter().zip(log_std).zip(action) {
        let z = f64::from(a - m) / f64::from(*s).exp();
        lp += -0.5 * z * z - f64::from(*s) - HALF_LN_2PI;
    }
    lp as f32
}

/// Draws `mean + σ·ε`, ε ~ N(0, I), into `out`.
pub fn sample_f32(mean: &[f32], log_std: &[f32], rng: &mut Rng, out: &mut [f32]) {
    for ((o, m), s) in out.iter_mut().zip(mean).zip(log_std) {
        *o = m + f64::from(*s).exp() as f32 * rng.normal() as f32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn log_prob_and_entropy_match_the_closed_form() -> Result<()> {
        let dev = Device::Cpu;
        // Reference (by hand): μ = (0, 1), σ = (1, 0.5), a = (1, 1.5):
        // z = (1, 1) → log p = −½·2 − ln 0.5 − ln 2π = −1 + 0.693147 − 1.837877 = −2.144730
        let mean = Tensor::new(&[[0.0f32, 1.0], [0.0, 1.0]], &dev)?;
        let log_std = Tensor::new(&[0.0f32, 0.5f32.ln()], &dev)?;
        let act = Tensor::new(&[[1.0f32, 1.5], [0.0, 1.0]], &dev)?;
        let lp: Vec<f32> = log_prob(&mean, &log_std, &act)?.to_vec1()?;
        assert!((lp[0] - (-2.144_73)).abs() < 1e-5, "{lp:?}");
        // At the mean: −ln σ₁σ₂ − ln 2π = 0.693147 − 1.837877 = −1.144730
        assert!((lp[1] - (-1.144_73)).abs() < 1e-5, "{lp:?}");
        // f32 path agrees.
        let lpf = log_prob_f32(&[0.0, 1.0], &[0.0, 0.5f32.ln()], &[1.0, 1.5]);
        assert!((lpf - lp[0]).abs() < 1e-6);
        // H = Σ ln σ + 1 + ln 2π = −0.693147 + 2.837877 = 2.144730
        let h: f32 = entropy(&log_std)?.to_scalar()?;
        assert!((h - 2.144_73).abs() < 1e-5, "{h}");
        Ok(())
    }

    #[test]
    fn samples_have_the_right_moments() {
        let mut rng = Rng::new(5);
        let n = 20_000;
        let (mut s1, mut s2) = (0.0f64, 0.0f64);
        let mut out = [0.0f32];
        for _ in 0..n {
            sample_f32(&[2.0], &[0.3f32.ln()], &mut rng, &mut out);
            s1 += f64::from(out[0]);
            s2 += f64::from(out[0]).powi(2);
        }
        let m = s1 / n as f64;
        let sd = (s2 / n as f64 - m * m).sqrt();
        assert!(
            (m - 2.0).abs() < 0.01 && (sd - 0.3).abs() < 0.01,
            "{m} {sd}"
        );
    }
}
