//! Running mean and variance (Chan et al.'s parallel update), used for observation
//! normalisation (stored in the checkpoint) and for value normalisation
//! (MAPPO's ValueNorm: the critic predicts normalised returns).

/// Running per-dimension mean and variance over everything seen so far.
#[derive(Debug, Clone, PartialEq)]
pub struct RunningMeanStd {
    /// Mean per dimension.
    pub mean: Vec<f64>,
    /// Population variance per dimension.
    pub var: Vec<f64>,
    /// Number of rows seen.
    pub count: f64,
}

/// Normalised values are clipped to ± this.
pub const CLIP: f32 = 10.0;
const EPS: f64 = 1e-8;

impl RunningMeanStd {
    /// Mean 0, variance 1 (the identity until the first update), count 0, in
    /// `dim` dimensions.
    pub fn new(dim: usize) -> Self {
        Self {
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
            count: 0.0,
        }
    }

    /// Dimension.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Adds a batch of rows (`rows.len()` a multiple of the dimension).
    pub fn update(&mut self, rows: &[f32]) {
        let d = self.dim();
        if d == 0 || rows.len() < d {
            return;
        }
        let n = (rows.len() / d) as f64;
        let mut bm = vec![0.0; d];
        for r in rows.chunks_exact(d) {
            for (m, x) in bm.iter_mut().zip(r) {
                *m += f64::from(*x);
            }
        }
        bm.iter_mut().for_each(|m| *m /= n);
        let mut bv = vec![0.0; d];
        for r in rows.chunks_exact(d) {
            for ((v, x), m) in bv.iter_mut().zip(r).zip(&bm) {
                let e = f64::from(*x) - m;
                *v += e * e;
            }
        }
        bv.iter_mut().for_each(|v| *v /= n);
        let tot = self.count + n;
        for k in 0..d {
            let delta = bm[k] - self.mean[k];
            let m2 = self.var[k] * self.count + bv[k] * n + delta * delta * self.count * n / tot;
            self.mean[k] += delta * n / tot;
            self.var[k] = m2 / tot;
        }
        self.count = tot;
    }

    /// Writes `(x − mean) / sqrt(var + ε)`, clipped to ±[`CLIP`], into `out`.
    pub fn normalize(&self, x: &[f32], out: &mut [f32]) {
        let d = self.dim();
        for (k, (o, v)) in out.iter_mut().zip(x).enumerate() {
            let j = k % d;
            let z = (f64::from(*v) - self.mean[j]) / (self.var[j] + EPS).sqrt();
            *o = (z as f32).clamp(-CLIP, CLIP);
        }
    }

    /// `(x − mean) / sqrt(var + ε)` of a scalar (dimension 1), unclipped.
    pub fn normalize_scalar(&self, x: f64) -> f64 {
        (x - self.mean[0]) / (self.var[0] + EPS).sqrt()
    }

    /// Inverse of [`RunningMeanStd::normalize_scalar`].
    pub fn denormalize_scalar(&self, z: f64) -> f64 {
        z * (self.var[0] + EPS).sqrt() + self.mean[0]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn running_stats_match_the_batch_statistics() {
        let xs: Vec<f32> = (0..1000)
            .map(|k| ((k * 37) % 101) as f32 * 0.1 - 3.0)
            .collect();
        let mut r = RunningMeanStd::new(1);
        for c in xs.chunks(64) {
            r.update(c);
        }
        let n = xs.len() as f64;
        let m = xs.iter().map(|x| f64::from(*x)).sum::<f64>() / n;
        let v = xs.iter().map(|x| (f64::from(*x) - m).powi(2)).sum::<f64>() / n;
        assert!((r.mean[0] - m).abs() < 1e-6, "{} {m}", r.mean[0]);
        assert!((r.var[0] - v).abs() < 1e-4, "{} {v}", r.var[0]);
    }

    #[test]
    fn value_normalisation_round_trip() {
        let mut r = RunningMeanStd::new(1);
        r.update(&[10.0, 20.0, 30.0, -5.0]);
        for x in [-100.0, 0.0, 3.25, 17.0, 1e4] {
            let z = r.normalize_scalar(x);
            assert!((r.denormalize_scalar(z) - x).abs() < 1e-9 * x.abs().max(1.0));
        }
        // Normalised data has mean 0 and variance 1.
        let data = [10.0, 20.0, 30.0, -5.0];
        let zs: Vec<f64> = data.iter().map(|x| r.normalize_scalar(*x)).collect();
        let m = zs.iter().sum::<f64>() / 4.0;
        let v = zs.iter().map(|z| (z - m) * (z - m)).sum::<f64>() / 4.0;
        assert!(m.abs() < 1e-3 && (v - 1.0).abs() < 1e-3, "{m} {v}");
    }

    #[test]
    fn normalize_clips_and_handles_two_dimensions() {
        let mut r = RunningMeanStd::new(2);
        r.update(&[0.0, 100.0, 2.0, 100.0, 4.0, 100.0]);
        let mut out = [0.0; 4];
        r.normalize(&[2.0, 100.0, 1e6, 100.0], &mut out);
        assert!(out[0].abs() < 1e-3);
        assert!(out[1].abs() < 1e-3);
        assert_eq!(out[2], CLIP);
    }
}
