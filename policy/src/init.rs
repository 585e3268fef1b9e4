//! Orthogonal initialisation (Saxe et al. 2014) from our own seeded RNG: candle's
//! CPU RNG cannot be seeded, so every initial weight comes from [`flock::rng::Rng`].

use flock::rng::Rng;
use nalgebra::DMatrix;

/// A `rows × cols` matrix (row-major) with orthonormal rows or columns (whichever
/// are fewer) scaled by `gain`: the QR factor of a Gaussian matrix with the signs
/// of R's diagonal folded in, as in `torch.nn.init.orthogonal_`.
pub fn orthogonal(rows: usize, cols: usize, gain: f64, rng: &mut Rng) -> Vec<f32> {
    let (big, small) = (rows.max(cols), rows.min(cols));
    let a = DMatrix::<f64>::from_fn(big, small, |_, _| rng.normal());
    let qr = a.qr();
    let mut q = qr.q(); // big × small
    let r = qr.r();
    for j in 0..small {
        if r[(j, j)] < 0.0 {
            for i in 0..big {
                q[(i, j)] = -q[(i, j)];
            }
        }
    }
    let mut out = Vec::with_capacity(rows * cols);
    for i in 0..rows {
        for j in 0..cols {
            let v = if rows >= cols { q[(i, j)] } else { q[(j, i)] };
            out.push((gain * v) as f32);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gram(w: &[f32], rows: usize, cols: usize, by_rows: bool) -> Vec<f64> {
        let n = if by_rows { rows } else { cols };
        let mut g = vec![0.0; n * n];
        for a in 0..n {
            for b in 0..n {
                let mut s = 0.0;
                for k in 0..if by_rows { cols } else { rows } {
                    let (x, y) = if by_rows {
                        (w[a * cols + k], w[b * cols + k])
                    } else {
                        (w[k * cols + a], w[k * cols + b])
                    };
                    s += f64::from(x) * f64::from(y);
                }
                g[a * n + b] = s;
            }
        }
        g
    }

    #[test]
    fn orthogonal_rows_or_columns_are_orthonormal_times_gain() {
        let mut rng = Rng::new(1);
        for (r, c, by_rows) in [(8, 5, false), (5, 8, true), (6, 6, true)] {
            let w = orthogonal(r, c, 2.0, &mut rng);
            let g = gram(&w, r, c, by_rows);
            let n = if by_rows { r } else { c };
            for a in 0..n {
                for b in 0..n {
                    let want = if a == b { 4.0 } else { 0.0 };
                    assert!((g[a * n + b] - want).abs() < 1e-4, "{r}x{c} {a},{b}");
                }
            }
        }
        // Seeded: same seed, same weights.
        assert_eq!(
            orthogonal(4, 3, 1.0, &mut Rng::new(9)),
            orthogonal(4, 3, 1.0, &mut Rng::new(9))
        );
    }
}
