//! The actor's forward pass on plain `f32`, in a fixed order, and the network sizes a
//! checkpoint records.
//!
//! The actor is oᵢ → 64 → 64 (tanh) → μ (3; linear, or tanh-squashed when
//! [`NetConfig::mean_output`] is [`MeanOutput::Tanh`]); `policy::net` trains it with
//! candle, this module evaluates it. Every evaluation of a policy — `trainer eval`,
//! `trainer report`, the end-of-training evaluation, the sim-server and the agent —
//! goes through [`ActorWeights::mean`], so a lockstep distributed run and an
//! in-process evaluation decide the same bits.
//!
//! **Bit-reproducible across x86-64 CPUs.** Each output is
//! `s = ((w₀x₀ + w₁x₁) + w₂x₂) + … + b`: products and sums in `f32`, inputs in
//! ascending order, separate multiply and add (Rust never contracts them into an FMA),
//! no SIMD kernels and no dispatch on CPU features. The activation is [`tanh`], computed
//! here from IEEE-754 additions, multiplications and divisions only (no libm, whose
//! `tanhf`/`expf` differ between C libraries and, for `expf`, between code paths picked
//! by CPU feature), so the forward pass gives the same bits on every machine. Candle's
//! forward pass (its matmul kernels sum in another order) agrees with it to about 1e-6
//! relative, not bit for bit.
//!
//! ```
//! use policy_infer::actor::{ActorWeights, Dense, MeanOutput};
//! // 1 input → 1 hidden unit (tanh) → 1 output: μ = 2 · tanh(0.5 · x) + 0.1.
//! let net = ActorWeights {
//!     layers: vec![
//!         Dense { inputs: 1, outputs: 1, weight: vec![0.5], bias: vec![0.0] },
//!         Dense { inputs: 1, outputs: 1, weight: vec![2.0], bias: vec![0.1] },
//!     ],
//!     log_std: vec![0.0],
//!     mean_output: MeanOutput::Linear,
//! };
//! let mut mu = [0.0f32];
//! net.mean(&[0.0], &mut [Vec::new(), Vec::new()], &mut mu);
//! assert_eq!(mu[0], 0.1);
//! ```

use serde::{Deserialize, Serialize};

/// What the actor's mean layer ends with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MeanOutput {
    /// μ = W h + b (MAPPO's Gaussian mean; the default, and what checkpoints
    /// written before this field existed mean).
    #[default]
    Linear,
    /// μ = tanh(W h + b), in (−1, 1) (MADDPG's deterministic actor).
    Tanh,
}

/// Sizes of the networks (recorded in every checkpoint's metadata).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetConfig {
    /// Flat observation length.
    pub obs_dim: usize,
    /// Action dimension (3: a velocity).
    pub action_dim: usize,
    /// Hidden width of the actor and critic.
    pub hidden: usize,
    /// Width of the critic's per-drone embedding φ.
    pub embed: usize,
    /// Initial log-std of the horizontal action components.
    pub log_std_init: f32,
    /// Initial log-std of the vertical component (smaller: random climbs and
    /// descents put drones into the ground long before they learn anything).
    pub log_std_init_z: f32,
    /// The actor's output: linear (default) or tanh-squashed.
    #[serde(default)]
    pub mean_output: MeanOutput,
}

impl NetConfig {
    /// The default sizes for an observation length (MAPPO: hidden 64).
    pub fn new(obs_dim: usize) -> Self {
        Self {
            obs_dim,
            action_dim: 3,
            hidden: 64,
            embed: 64,
            log_std_init: -1.0,
            log_std_init_z: -1.7,
            mean_output: MeanOutput::Linear,
        }
    }

    /// Name → shape of the actor's parameters, in forward order (what inference reads).
    pub fn actor_shapes(&self) -> Vec<(String, Vec<usize>)> {
        let (d, h, a) = (self.obs_dim, self.hidden, self.action_dim);
        let mut v = Vec::new();
        v.extend(linear_shapes("actor.l0", d, h));
        v.extend(linear_shapes("actor.l1", h, h));
        v.extend(linear_shapes("actor.mu", h, a));
        v.push(("actor.log_std".to_string(), vec![a]));
        v
    }

    /// Name → shape of every parameter, actor first, then the critic.
    pub fn shapes(&self) -> Vec<(String, Vec<usize>)> {
        let (d, h, e) = (self.obs_dim, self.hidden, self.embed);
        let mut v = self.actor_shapes();
        v.extend(linear_shapes("critic.phi", d, e));
        v.extend(linear_shapes("critic.l0", d + e, h));
        v.extend(linear_shapes("critic.l1", h, h));
        v.extend(linear_shapes("critic.v", h, 1));
        v
    }
}

fn linear_shapes(n: &str, i: usize, o: usize) -> [(String, Vec<usize>); 2] {
    [
        (format!("{n}.weight"), vec![o, i]),
        (format!("{n}.bias"), vec![o]),
    ]
}

/// The names of the actor's dense layers, in forward order.
pub const ACTOR_LAYERS: [&str; 3] = ["actor.l0", "actor.l1", "actor.mu"];

/// One dense layer on plain numbers (weight row-major, outputs × inputs).
#[derive(Debug, Clone, PartialEq)]
pub struct Dense {
    /// Input width.
    pub inputs: usize,
    /// Output width.
    pub outputs: usize,
    /// Weights, row-major (outputs × inputs).
    pub weight: Vec<f32>,
    /// Biases.
    pub bias: Vec<f32>,
}

/// The actor on plain numbers: what every evaluation of a policy runs (see the module
/// docs for the fixed order that makes it bit-reproducible).
#[derive(Debug, Clone, PartialEq)]
pub struct ActorWeights {
    /// Hidden layers (tanh) then the mean layer (linear or tanh, see `mean_output`).
    pub layers: Vec<Dense>,
    /// Log-std (the Gaussian's spread; inference flies the mean).
    pub log_std: Vec<f32>,
    /// What the mean layer ends with.
    pub mean_output: MeanOutput,
}

impl ActorWeights {
    /// Action mean of one normalised observation into `out` (the first `out.len()`
    /// outputs of the last layer); `scratch` is reused between calls. `obs` has the
    /// first layer's input width (checked by the loaders; a shorter `obs` panics).
    pub fn mean(&self, obs: &[f32], scratch: &mut [Vec<f32>; 2], out: &mut [f32]) {
        let [a, b] = scratch;
        a.clear();
        a.extend_from_slice(obs);
        let n = self.layers.len();
        let squash = self.mean_output == MeanOutput::Tanh;
        for (k, l) in self.layers.iter().enumerate() {
            assert!(
                a.len() >= l.inputs,
                "layer {k}: {} inputs, got {}",
                l.inputs,
                a.len()
            );
            b.clear();
            for o in 0..l.outputs {
                let row = &l.weight[o * l.inputs..(o + 1) * l.inputs];
                let mut s = 0.0f32;
                for (w, x) in row.iter().zip(a.iter()) {
                    s += w * x;
                }
                s += l.bias[o];
                b.push(if k + 1 < n || squash { tanh(s) } else { s });
            }
            std::mem::swap(a, b);
        }
        out.copy_from_slice(&a[..out.len()]);
    }
}

/// 1/k! for k = 0..=13 (computed at compile time, IEEE-754 double).
const INV_FACT: [f64; 14] = {
    let mut c = [1.0f64; 14];
    let mut k = 1;
    while k < 14 {
        c[k] = c[k - 1] / k as f64;
        k += 1;
    }
    c
};
/// ln 2 split for Cody–Waite range reduction (fdlibm's constants: `LN2_HI` has its
/// low 21 bits zero, so `k · LN2_HI` is exact for |k| < 2²¹).
const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000); // 6.93147180369123816490e-01
const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76); // 1.90821492927058770002e-10

/// eʸ for 0 ≤ y ≤ 42 from basic IEEE operations only: y = k ln 2 + r with
/// |r| ≤ ½ ln 2 + ε, eʳ by its Taylor series to degree 13 (truncation < 5e-18
/// relative) in Horner form, then an exact scaling by 2ᵏ.
fn exp_small(y: f64) -> f64 {
    // k = round(y / ln 2); the cast truncates a positive number, i.e. floors it.
    let k = (y * std::f64::consts::LOG2_E + 0.5) as i64;
    let kf = k as f64;
    let r = (y - kf * LN2_HI) - kf * LN2_LO;
    let mut p = INV_FACT[13];
    for c in INV_FACT[..13].iter().rev() {
        p = p * r + c;
    }
    // 2^k for 0 ≤ k ≤ 61, built from its bits (exact).
    p * f64::from_bits(((k + 1023) as u64) << 52)
}

/// tanh on `f32`, bit-reproducible on every machine: evaluated in `f64` from basic
/// IEEE-754 operations only (see the module docs), then rounded once to `f32`. The
/// `f64` value is within a few 1e-16 relative of the true tanh, so the result is the
/// correctly rounded `f32` except where the true value lies that close to a rounding
/// midpoint. Odd; NaN stays NaN; ±∞ gives ±1.
pub fn tanh(x: f32) -> f32 {
    let a = f64::from(x).abs();
    let t = if a.is_nan() {
        return x;
    } else if a < 1e-4 {
        // tanh a = a − a³/3 + 2a⁵/15 − …: the third term is < 2e-17 relative here.
        a - a * a * a / 3.0
    } else if a > 20.0 {
        // 1 − tanh 20 < 1e-17: 1 in f32 (and in f64).
        1.0
    } else {
        1.0 - 2.0 / (exp_small(2.0 * a) + 1.0)
    };
    (t as f32).copysign(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ulps(a: f32, b: f32) -> i64 {
        // Distance in representable f32 values (same sign here).
        (i64::from(a.to_bits() as i32) - i64::from(b.to_bits() as i32)).abs()
    }

    #[test]
    fn tanh_is_the_rounded_double_tanh_within_one_ulp() {
        // Independent truth: the C library's double tanh (< 1 ulp of f64), rounded to
        // f32. Both are near-exact values rounded once, so they can differ only next to
        // a rounding midpoint, by one ulp.
        let (mut n, mut off) = (0u32, 0u32);
        let mut x = -12.0f32;
        while x <= 12.0 {
            for v in [x, x * 1e-3, x * 1e-6, x * 1e-30] {
                let want = f64::from(v).tanh() as f32;
                let got = tanh(v);
                assert!(ulps(got, want) <= 1, "tanh({v}) = {got}, libm {want}");
                off += u32::from(got != want);
                n += 1;
            }
            x += 1.3e-4;
        }
        assert!(n > 700_000, "{n}");
        assert!(off * 10_000 < n, "{off} of {n} differ by one ulp");
        // Exact points, oddness, limits.
        assert_eq!(tanh(0.0).to_bits(), 0.0f32.to_bits());
        assert_eq!(tanh(-0.0).to_bits(), (-0.0f32).to_bits());
        assert_eq!(tanh(1e-4), -tanh(-1e-4));
        assert_eq!(tanh(30.0), 1.0);
        assert_eq!(tanh(f32::NEG_INFINITY), -1.0);
        assert!(tanh(f32::NAN).is_nan());
        // tanh(ln 3 / 2) = (3 − 1)/(3 + 1) = 0.5 (by hand), to f32 rounding of the input.
        assert!((tanh(0.549_306_15) - 0.5).abs() < 1e-7);
    }

    #[test]
    fn exp_small_matches_libm_to_double_precision() {
        for k in 0..4200 {
            let y = f64::from(k) * 0.01;
            let (got, want) = (exp_small(y), y.exp());
            assert!(
                ((got - want) / want).abs() < 4e-16,
                "exp({y}) = {got}, libm {want}"
            );
        }
    }

    /// A hand-computed network: 2 inputs → 2 → 2 (tanh) → 3.
    fn tiny(mean_output: MeanOutput) -> ActorWeights {
        let d = |inputs, outputs, weight: Vec<f32>, bias: Vec<f32>| Dense {
            inputs,
            outputs,
            weight,
            bias,
        };
        ActorWeights {
            layers: vec![
                d(2, 2, vec![1.0, -0.5, 0.549_306_15, 0.0], vec![0.0, 0.0]),
                d(2, 2, vec![2.0, 4.0, 0.0, -2.0], vec![-2.0, 0.0]),
                d(
                    2,
                    3,
                    vec![1.0, 0.0, 0.0, 1.0, 1.0, 1.0],
                    vec![0.1, 0.0, 0.0],
                ),
            ],
            log_std: vec![0.0; 3],
            mean_output,
        }
    }

    #[test]
    fn tiny_network_gives_the_hand_computed_output() {
        // By hand, x = (1, 2):
        //   layer 0: tanh(1·1 − 0.5·2) = tanh 0 = 0;  tanh(0.5493061·1) = tanh(ln 3 / 2) = 0.5
        //   layer 1: tanh(2·0 + 4·0.5 − 2) = tanh 0 = 0;  tanh(−2·0.5) = −tanh 1 = −0.7615941559557649
        //   mean:    (0 + 0.1, −0.7615942, 0 − 0.7615942) = (0.1, −0.7615942, −0.7615942)
        //   tanh-squashed: (tanh 0.1, tanh −0.7615942, …) = (0.0996679946, −0.6420149920, −0.6420149920)
        let mut scratch = [Vec::new(), Vec::new()];
        let mut mu = [0.0f32; 3];
        tiny(MeanOutput::Linear).mean(&[1.0, 2.0], &mut scratch, &mut mu);
        let want = [0.1, -0.761_594_155_955_764_9, -0.761_594_155_955_764_9];
        for (g, w) in mu.iter().zip(want) {
            assert!((f64::from(*g) - w).abs() < 1e-6, "{mu:?}");
        }
        tiny(MeanOutput::Tanh).mean(&[1.0, 2.0], &mut scratch, &mut mu);
        let want = [
            0.099_667_994_624_955_82,
            -0.642_014_992_011_999_7,
            -0.642_014_992_011_999_7,
        ];
        for (g, w) in mu.iter().zip(want) {
            assert!((f64::from(*g) - w).abs() < 1e-6, "{mu:?}");
        }
        // The first outputs only, if `out` is shorter.
        let mut two = [0.0f32; 2];
        tiny(MeanOutput::Tanh).mean(&[1.0, 2.0], &mut scratch, &mut two);
        assert_eq!(two, [mu[0], mu[1]]);
    }

    #[test]
    fn forward_sums_in_input_order() {
        // w = (1, 1, −1), x = (1, 1e8, 1e8), b = 0.25, in f32 (1e8 + 1 rounds to 1e8):
        //   documented ((1 + 1e8) − 1e8) + 0.25 = 0.25;
        //   reversed   ((−1e8 + 1e8) + 1) + 0.25 = 1.25;
        //   bias first (((0.25 + 1) + 1e8) − 1e8) = 0.
        let net = ActorWeights {
            layers: vec![Dense {
                inputs: 3,
                outputs: 1,
                weight: vec![1.0, 1.0, -1.0],
                bias: vec![0.25],
            }],
            log_std: vec![0.0],
            mean_output: MeanOutput::Linear,
        };
        let mut mu = [0.0f32];
        net.mean(&[1.0, 1e8, 1e8], &mut [Vec::new(), Vec::new()], &mut mu);
        assert_eq!(mu[0], 0.25);
    }

    #[test]
    fn old_metadata_without_mean_output_reads_as_linear() {
        let cfg = NetConfig::new(7);
        let mut v = serde_json::to_value(cfg).expect("json");
        v.as_object_mut().expect("object").remove("mean_output");
        let old: NetConfig = serde_json::from_value(v).expect("old");
        assert_eq!(old.mean_output, MeanOutput::Linear);
        let mut cfg = cfg;
        cfg.mean_output = MeanOutput::Tanh;
        let text = serde_json::to_string(&cfg).expect("json");
        assert!(text.contains("\"mean_output\":\"tanh\""), "{text}");
        let e = serde_json::from_str::<NetConfig>(&text.replace("\"hidden\"", "\"hiden\""));
        assert!(e.is_err_and(|e| e.to_string().contains("hiden")));
    }
}
