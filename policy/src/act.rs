//! The training networks' tanh: a candle op ([`tanh`]) over Starling's own f32 tanh
//! ([`tanh_f32`]), in place of candle's, which calls the C library's `tanhf` one
//! element at a time.
//!
//! Why: in the PPO update the C library's `tanhf` (through `expm1f`) was 36 % of the
//! trainer's time, more than every matrix product together. [`tanh_f32`] is a
//! branch-free function of `+ − × ÷` and comparisons only, so the compiler vectorises
//! it over a slice, and — no FMA contraction in Rust, no library call — it gives the
//! same bits on every x86-64 CPU and with every C library (glibc picks its `tanhf`
//! and `expm1f` variants by CPU feature at load time and changes them between
//! versions). Its error is at most 2 ulp against the correctly rounded tanh (tested
//! on a dense grid), which training does not notice; evaluation keeps the plain
//! actor's own tanh (`policy_infer::actor::tanh`), so flying a checkpoint is
//! unchanged.
//!
//! The backward pass is one fused pass, ∂L/∂x = ∂L/∂y · (1 − y²), instead of candle's
//! four elementwise tensors.
//!
//! A layer's bias is added by [`add_bias`] (or [`tanh_bias`], tanh(x + b) in one
//! pass), whose backward sums the gradient's rows in row order: candle's
//! broadcast-add backward reduces over the batch dimension through its generic
//! strided reduction, which took 15 % of the trainer's time once tanh was fast.

use candle_core::{CpuStorage, CustomOp1, CustomOp2, Layout, Shape, Tensor};

/// Inputs beyond ±9.1 give ±1: 1 − tanh 9.1 < 2.5e-8 is less than half the gap
/// below 1 (2.98e-8), so 1 is the correctly rounded value there.
const CLAMP: f32 = 9.1;
/// Below this |x| the odd Taylor series is used, above it 1 − 2/(e^{2|x|} + 1).
const SERIES_BELOW: f32 = 0.4;
/// 1.5 · 2²³: adding and subtracting it rounds an f32 below 2²² to the nearest
/// integer (ties to even), with no library call.
const ROUND: f32 = 12_582_912.0;
/// ln 2 split for the range reduction: `LN2_HI` has 9 low mantissa bits zero, so
/// k · `LN2_HI` is exact for the k that occur here (|k| ≤ 26).
const LN2_HI: f32 = 0.693_145_75;
const LN2_LO: f32 = 1.428_606_8e-6;

/// tanh of one f32, within 2 ulp of the correctly rounded value; odd, NaN stays NaN,
/// ±∞ gives ±1. The same bits on every machine (see the module docs).
#[inline(always)]
pub fn tanh_f32(x: f32) -> f32 {
    let a = x.abs();
    // A comparison, not `min`: NaN stays NaN.
    let a = if a > CLAMP { CLAMP } else { a };
    // e^{2a} = 2^k e^r, |r| ≤ ln2 / 2, e^r by its Taylor series to degree 7
    // (truncation < 6e-9 relative).
    let y = 2.0 * a;
    let k = (y * std::f32::consts::LOG2_E + ROUND) - ROUND;
    let r = (y - k * LN2_HI) - k * LN2_LO;
    let mut p = 1.0 / 5040.0;
    p = p * r + 1.0 / 720.0;
    p = p * r + 1.0 / 120.0;
    p = p * r + 1.0 / 24.0;
    p = p * r + 1.0 / 6.0;
    p = p * r + 0.5;
    p = p * r + 1.0;
    p = p * r + 1.0;
    // 2^k from its bits, without a float-to-integer cast (which does not vectorise):
    // the mantissa of 2²³ + 127 + k is k + 127 (0 ≤ k ≤ 26), moved into the exponent.
    let e = p * f32::from_bits((k + (8_388_608.0 + 127.0)).to_bits() << 23);
    let large = 1.0 - 2.0 / (e + 1.0);
    // tanh a = a − a³/3 + 2a⁵/15 − 17a⁷/315 + …, to a¹⁵ (the next term is < 3e-9 of a
    // at a = 0.4).
    let z = a * a;
    let mut q = -929_569.0 / 638_512_875.0;
    q = q * z + 21_844.0 / 6_081_075.0;
    q = q * z - 1_382.0 / 155_925.0;
    q = q * z + 62.0 / 2_835.0;
    q = q * z - 17.0 / 315.0;
    q = q * z + 2.0 / 15.0;
    q = q * z - 1.0 / 3.0;
    let small = a + a * z * q;
    let t = if a < SERIES_BELOW { small } else { large };
    t.copysign(x)
}

/// [`tanh_f32`] of every element of `xs` into `out` (vectorised).
pub fn tanh_slice(xs: &[f32], out: &mut [f32]) {
    for (o, x) in out.iter_mut().zip(xs) {
        *o = tanh_f32(*x);
    }
}

struct Tanh;

impl CustomOp1 for Tanh {
    fn name(&self) -> &'static str {
        "starling-tanh"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let CpuStorage::F32(v) = s else {
            candle_core::bail!("starling-tanh: f32 only");
        };
        // `tanh` hands over contiguous tensors only.
        let Some((a, b)) = l.contiguous_offsets() else {
            candle_core::bail!("starling-tanh: a strided input");
        };
        let out: Vec<f32> = v[a..b].iter().map(|x| tanh_f32(*x)).collect();
        Ok((CpuStorage::F32(out), l.shape().clone()))
    }

    fn bwd(
        &self,
        _arg: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let d = tanh_grad(res, grad)?;
        Ok(Some(Tensor::from_vec(d, res.shape(), res.device())?))
    }
}

/// tanh of a tensor (f32, CPU) with its gradient: what the training networks use.
pub fn tanh(x: &Tensor) -> candle_core::Result<Tensor> {
    if x.is_contiguous() {
        x.apply_op1(Tanh)
    } else {
        x.contiguous()?.apply_op1(Tanh)
    }
}

/// The rows of an `r × n` contiguous f32 tensor's data, checked.
fn rows_of<'a>(
    s: &'a CpuStorage,
    l: &Layout,
    what: &str,
) -> candle_core::Result<(&'a [f32], usize)> {
    let CpuStorage::F32(v) = s else {
        candle_core::bail!("{what}: f32 only");
    };
    let Some((a, b)) = l.contiguous_offsets() else {
        candle_core::bail!("{what}: a strided input");
    };
    let n = match l.dims() {
        [_, n] => *n,
        d => candle_core::bail!("{what}: a matrix, got shape {d:?}"),
    };
    Ok((&v[a..b], n))
}

/// x + b per row (x: B × n, b: n), then `f` of each element.
fn bias_fwd(
    s1: &CpuStorage,
    l1: &Layout,
    s2: &CpuStorage,
    l2: &Layout,
    what: &str,
    f: impl Fn(f32) -> f32,
) -> candle_core::Result<(CpuStorage, Shape)> {
    let (x, n) = rows_of(s1, l1, what)?;
    let CpuStorage::F32(bv) = s2 else {
        candle_core::bail!("{what}: f32 only");
    };
    let Some((a, b)) = l2.contiguous_offsets() else {
        candle_core::bail!("{what}: a strided bias");
    };
    let bias = &bv[a..b];
    if bias.len() != n {
        candle_core::bail!("{what}: {} biases for {n} columns", bias.len());
    }
    let mut out = Vec::with_capacity(x.len());
    for r in x.chunks_exact(n.max(1)) {
        out.extend(r.iter().zip(bias).map(|(x, b)| f(x + b)));
    }
    Ok((CpuStorage::F32(out), l1.shape().clone()))
}

/// The column sums of `g` (B × n), adding rows in order: the same bits on every CPU.
fn column_sums(g: &[f32], n: usize) -> Vec<f32> {
    let mut s = vec![0.0f32; n];
    for r in g.chunks_exact(n.max(1)) {
        for (s, x) in s.iter_mut().zip(r) {
            *s += x;
        }
    }
    s
}

struct AddBias;

impl CustomOp2 for AddBias {
    fn name(&self) -> &'static str {
        "starling-add-bias"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        bias_fwd(s1, l1, s2, l2, self.name(), |x| x)
    }

    fn bwd(
        &self,
        _x: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let n = b.dim(0)?;
        let gb = Tensor::from_vec(with_f32(grad, |g| column_sums(g, n))?, n, b.device())?;
        Ok((Some(grad.clone()), Some(gb)))
    }
}

struct TanhBias;

impl CustomOp2 for TanhBias {
    fn name(&self) -> &'static str {
        "starling-tanh-bias"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        bias_fwd(s1, l1, s2, l2, self.name(), tanh_f32)
    }

    fn bwd(
        &self,
        _x: &Tensor,
        b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let n = b.dim(0)?;
        let d = tanh_grad(res, grad)?;
        let gb = Tensor::from_vec(column_sums(&d, n), n, b.device())?;
        Ok((
            Some(Tensor::from_vec(d, res.shape(), res.device())?),
            Some(gb),
        ))
    }
}

/// `f` of a tensor's f32 data, without a copy where it is contiguous on the CPU.
fn with_f32<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> candle_core::Result<R> {
    {
        let (st, l) = t.storage_and_layout();
        if let (candle_core::Storage::Cpu(CpuStorage::F32(v)), Some((a, b))) =
            (&*st, l.contiguous_offsets())
        {
            return Ok(f(&v[a..b]));
        }
    }
    let v: Vec<f32> = t.flatten_all()?.to_vec1()?;
    Ok(f(&v))
}

/// ∂L/∂x = ∂L/∂y · (1 − y²) for y = tanh x.
fn tanh_grad(res: &Tensor, grad: &Tensor) -> candle_core::Result<Vec<f32>> {
    with_f32(res, |y| {
        with_f32(grad, |g| {
            y.iter()
                .zip(g)
                .map(|(y, g)| g * (1.0 - y * y))
                .collect::<Vec<f32>>()
        })
    })?
}

fn contiguous(x: &Tensor) -> candle_core::Result<Tensor> {
    if x.is_contiguous() {
        Ok(x.clone())
    } else {
        x.contiguous()
    }
}

/// x + b on every row (x: B × n, b: n; f32, CPU), with its gradient.
pub fn add_bias(x: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    contiguous(x)?.apply_op2(&contiguous(b)?, AddBias)
}

/// tanh(x + b) on every row (x: B × n, b: n; f32, CPU), with its gradient, in one pass
/// each way.
pub fn tanh_bias(x: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    contiguous(x)?.apply_op2(&contiguous(b)?, TanhBias)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    fn ulps(a: f32, b: f32) -> i64 {
        (i64::from(a.to_bits() as i32) - i64::from(b.to_bits() as i32)).abs()
    }

    #[test]
    fn within_two_ulp_of_the_correctly_rounded_tanh() {
        // Every 2⁻¹³ from −10 to 10, plus a log grid down to 1e-30.
        let mut worst = (0, 0.0f32);
        let mut check = |x: f32| {
            let want = f64::from(x).tanh() as f32;
            let u = ulps(tanh_f32(x), want);
            if u > worst.0 {
                worst = (u, x);
            }
        };
        for k in -81_920..=81_920 {
            check(k as f32 / 8192.0);
        }
        let mut x = 1e-30f32;
        while x < 10.0 {
            check(x);
            check(-x);
            x *= 1.001;
        }
        assert!(worst.0 <= 2, "{} ulp at {}", worst.0, worst.1);
        assert!(worst.0 >= 1, "an approximation should be off somewhere");
    }

    #[test]
    fn special_values() {
        assert_eq!(tanh_f32(0.0).to_bits(), 0.0f32.to_bits());
        assert_eq!(tanh_f32(-0.0).to_bits(), (-0.0f32).to_bits());
        assert_eq!(tanh_f32(9.5), 1.0);
        assert_eq!(tanh_f32(f32::INFINITY), 1.0);
        assert_eq!(tanh_f32(f32::NEG_INFINITY), -1.0);
        assert!(tanh_f32(f32::NAN).is_nan());
        // tanh(atanh 0.5) = 0.5, atanh 0.5 = ½ ln 3.
        assert!((tanh_f32(0.549_306_15) - 0.5).abs() < 1e-7);
        for x in [1e-3f32, 0.3, 0.41, 2.0, 5.0] {
            assert_eq!(tanh_f32(-x), -tanh_f32(x));
        }
    }

    #[test]
    fn the_slice_and_the_scalar_give_the_same_bits() {
        let xs: Vec<f32> = (0..1001)
            .map(|k| ((k as f32) * 0.618).sin() * 6.0)
            .collect();
        let mut out = vec![0.0; xs.len()];
        tanh_slice(&xs, &mut out);
        for (x, o) in xs.iter().zip(&out) {
            assert_eq!(o.to_bits(), tanh_f32(*x).to_bits());
        }
    }

    #[test]
    fn the_op_and_its_gradient_match_candles_tanh() -> candle_core::Result<()> {
        let dev = Device::Cpu;
        let data: Vec<f32> = (0..24).map(|k| (k as f32 * 0.77).sin() * 3.0).collect();
        let x = Var::from_vec(data, (4, 6), &dev)?;
        // A loss that weighs the elements differently, through a transposed (strided)
        // view too.
        let w = Tensor::from_vec(
            (0..24).map(|k| k as f32 * 0.1 - 1.0).collect(),
            (4, 6),
            &dev,
        )?;
        let ours = tanh(x.as_tensor())?;
        let theirs = x.as_tensor().tanh()?;
        let (a, b): (Vec<f32>, Vec<f32>) = (
            ours.flatten_all()?.to_vec1()?,
            theirs.flatten_all()?.to_vec1()?,
        );
        for (p, q) in a.iter().zip(&b) {
            assert!(ulps(*p, *q) <= 2, "{p} vs {q}");
        }
        let strided: Vec<f32> = tanh(&x.as_tensor().t()?)?.t()?.flatten_all()?.to_vec1()?;
        assert_eq!(strided, a);
        let g_ours = (ours * &w)?.sum_all()?.backward()?;
        let g_theirs = (theirs * &w)?.sum_all()?.backward()?;
        let go: Vec<f32> = g_ours
            .get(x.as_tensor())
            .expect("grad")
            .flatten_all()?
            .to_vec1()?;
        let gt: Vec<f32> = g_theirs
            .get(x.as_tensor())
            .expect("grad")
            .flatten_all()?
            .to_vec1()?;
        for (p, q) in go.iter().zip(&gt) {
            assert!((p - q).abs() <= 1e-6 * q.abs().max(1.0), "{p} vs {q}");
        }
        // And the gradient by hand at one element: w · (1 − tanh² x).
        let x5 = (5.0f32 * 0.77).sin() * 3.0;
        let want = (0.5 - 1.0) * (1.0 - x5.tanh().powi(2));
        assert!((go[5] - want).abs() < 1e-6, "{} vs {want}", go[5]);
        Ok(())
    }

    #[test]
    fn bias_ops_and_their_gradients_match_candles() -> candle_core::Result<()> {
        let dev = Device::Cpu;
        let x = Var::from_vec(
            (0..15).map(|k| (k as f32 * 0.53).cos() * 2.0).collect(),
            (5, 3),
            &dev,
        )?;
        let b = Var::from_vec(vec![0.3f32, -1.2, 0.05], 3, &dev)?;
        let w = Tensor::from_vec(
            (0..15).map(|k| k as f32 * 0.2 - 1.5).collect(),
            (5, 3),
            &dev,
        )?;
        for fused in [false, true] {
            let ours = if fused {
                tanh_bias(x.as_tensor(), b.as_tensor())?
            } else {
                add_bias(x.as_tensor(), b.as_tensor())?
            };
            let sum = x.as_tensor().broadcast_add(b.as_tensor())?;
            let theirs = if fused { sum.tanh()? } else { sum };
            let go = (&ours * &w)?.sum_all()?.backward()?;
            let gt = (&theirs * &w)?.sum_all()?.backward()?;
            for (p, q) in [
                (ours.flatten_all()?, theirs.flatten_all()?),
                (
                    go.get(x.as_tensor()).expect("dx").flatten_all()?,
                    gt.get(x.as_tensor()).expect("dx").flatten_all()?,
                ),
                (
                    go.get(b.as_tensor()).expect("db").clone(),
                    gt.get(b.as_tensor()).expect("db").clone(),
                ),
            ] {
                let (p, q): (Vec<f32>, Vec<f32>) = (p.to_vec1()?, q.to_vec1()?);
                for (p, q) in p.iter().zip(&q) {
                    assert!(
                        (p - q).abs() <= 2e-6 * q.abs().max(1.0),
                        "fused {fused}: {p} vs {q}"
                    );
                }
            }
        }
        // By hand: d/db of Σ w ⊙ (x + b) is the column sums of w.
        let g = (add_bias(x.as_tensor(), b.as_tensor())? * &w)?
            .sum_all()?
            .backward()?;
        let db: Vec<f32> = g.get(b.as_tensor()).expect("db").to_vec1()?;
        let want = [
            -1.5 - 0.9 - 0.3 + 0.3 + 0.9,
            -1.3 - 0.7 - 0.1 + 0.5 + 1.1,
            -1.1 - 0.5 + 0.1 + 0.7 + 1.3,
        ];
        for (p, q) in db.iter().zip(want) {
            assert!((p - q).abs() < 1e-5, "{db:?} vs {want:?}");
        }
        // A bias of the wrong length is refused with the op's name.
        let bad = Tensor::zeros(4, candle_core::DType::F32, &dev)?;
        let e = add_bias(x.as_tensor(), &bad).expect_err("4 biases for 3 columns");
        assert!(e.to_string().contains("4 biases for 3 columns"), "{e}");
        Ok(())
    }
}
