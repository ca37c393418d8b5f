//! The actor-critic's networks over one flat parameter buffer, for [`super`]'s losses: dense
//! layers (ELU between them, a linear output) whose forward keeps every activated output and
//! whose backward runs a dense layer's three matrix products on gemm, and the element-wise
//! kernels they share (ELU read off its output, a branch-free `e^x`, row loops split over the
//! pool for large buffers, Σ x² in f64).

use crate::optimizer::Segment;
use keyest_policy::networks::Mlp;
use keyest_policy::{ActorCritic, Estimate};
use rayon::prelude::*;

/// One dense layer's place in the flat parameter buffer.
#[derive(Debug, Clone)]
pub(super) struct Dense {
    weight: usize,
    bias: usize,
    inp: usize,
    out: usize,
}

/// An MLP (ELU between layers, linear output) over the flat buffer.
#[derive(Debug, Clone)]
pub(super) struct DenseMlp {
    layers: Vec<Dense>,
}

/// The actor-critic's networks as offsets into the flat parameter buffer of
/// [`ActorCritic::named_parameters`] order.
#[derive(Debug, Clone)]
pub struct FlatNetworks {
    pub(super) encoder: DenseMlp,
    pub(super) decoder: Option<DenseMlp>,
    pub(super) backbone: DenseMlp,
    pub(super) critic: DenseMlp,
    pub(super) log_std: usize,
    pub(super) estimates: Vec<Estimate>,
    pub(super) estimate_dim: usize,
    pub(super) latent_dim: usize,
    pub num_parameters: usize,
}

impl FlatNetworks {
    pub fn new(model: &ActorCritic, segments: &[Segment]) -> Self {
        let offset = |name: String| {
            segments
                .iter()
                .find(|s| s.name == name)
                .map(|s| s.offset)
                .expect("the segments are the model's own parameters")
        };
        let mlp = |prefix: &str, m: &Mlp| DenseMlp {
            layers: m
                .layers
                .iter()
                .enumerate()
                .map(|(i, l)| {
                    let d = l.weight.as_tensor().dims();
                    Dense {
                        weight: offset(format!("{prefix}.{i}.weight")),
                        bias: offset(format!("{prefix}.{i}.bias")),
                        inp: d[1],
                        out: d[0],
                    }
                })
                .collect(),
        };
        use keyest_policy::networks::{
            BACKBONE_PREFIX, CRITIC_PREFIX, DECODER_PREFIX, ENCODER_PREFIX,
        };
        Self {
            encoder: mlp(ENCODER_PREFIX, &model.encoder),
            decoder: model.decoder.as_ref().map(|d| mlp(DECODER_PREFIX, d)),
            backbone: mlp(BACKBONE_PREFIX, &model.backbone),
            critic: mlp(CRITIC_PREFIX, &model.critic),
            log_std: offset("log_std".to_string()),
            estimates: model.variant.estimates().to_vec(),
            estimate_dim: model.variant.estimate_dim(),
            latent_dim: if model.variant.has_latent() {
                model.config.latent_dim
            } else {
                0
            },
            num_parameters: segments.iter().map(|s| s.len()).sum(),
        }
    }
}

/// `dst (m×n) = a (m×k) · b (k×n)`, each operand given by its row and column strides;
/// `accumulate` adds to `dst` instead of overwriting it.
#[allow(clippy::too_many_arguments)]
fn matmul(
    (m, n, k): (usize, usize, usize),
    dst: &mut [f32],
    a: &[f32],
    (a_rs, a_cs): (usize, usize),
    b: &[f32],
    (b_rs, b_cs): (usize, usize),
    accumulate: bool,
) {
    if m == 0 || n == 0 || k == 0 {
        return;
    }
    // Bounds: the last element each operand is read or written at.
    assert!(dst.len() >= m * n, "matmul destination too small");
    assert!(
        (m - 1) * a_rs + (k - 1) * a_cs < a.len(),
        "matmul lhs too small"
    );
    assert!(
        (k - 1) * b_rs + (n - 1) * b_cs < b.len(),
        "matmul rhs too small"
    );
    // SAFETY: every index gemm touches is within the slices (checked above); `dst` does not
    // alias `a` or `b` (it is borrowed mutably).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.as_ptr(),
            a_cs as isize,
            a_rs as isize,
            b.as_ptr(),
            b_cs as isize,
            b_rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::Rayon(0),
        );
    }
}

impl DenseMlp {
    pub(super) fn out_dim(&self) -> usize {
        self.layers.last().map(|l| l.out).unwrap_or(0)
    }

    /// Forward over `b` rows of `x`; returns every layer's output (ELU applied but the last).
    pub(super) fn forward(&self, p: &[f32], x: &[f32], b: usize) -> Vec<Vec<f32>> {
        let mut acts: Vec<Vec<f32>> = Vec::with_capacity(self.layers.len());
        for (i, l) in self.layers.iter().enumerate() {
            let inp: &[f32] = if i == 0 { x } else { &acts[i - 1] };
            let mut y = vec![0.0f32; b * l.out];
            // y = x · Wᵀ, W row-major [out, in].
            matmul(
                (b, l.out, l.inp),
                &mut y,
                inp,
                (l.inp, 1),
                &p[l.weight..l.weight + l.out * l.inp],
                (1, l.inp),
                false,
            );
            let bias = &p[l.bias..l.bias + l.out];
            let last = i + 1 == self.layers.len();
            for_rows(&mut y, l.out, |row| {
                if last {
                    row.iter_mut().zip(bias).for_each(|(v, &bb)| *v += bb);
                } else {
                    row.iter_mut()
                        .zip(bias)
                        .for_each(|(v, &bb)| *v = elu(*v + bb));
                }
            });
            acts.push(y);
        }
        acts
    }

    /// Backward from `d_out` (the loss's gradient at the last layer's output) through the
    /// forward pass of input `x` that gave `acts`: adds every layer's weight and bias
    /// gradients into `g` and returns the input's gradient if asked.
    pub(super) fn backward(
        &self,
        p: &[f32],
        g: &mut [f32],
        (x, acts): (&[f32], &[Vec<f32>]),
        d_out: Vec<f32>,
        want_input_grad: bool,
    ) -> Option<Vec<f32>> {
        let b = d_out.len() / self.out_dim().max(1);
        let mut dy = d_out;
        for i in (0..self.layers.len()).rev() {
            let l = &self.layers[i];
            let inp: &[f32] = if i == 0 { x } else { &acts[i - 1] };
            // dW += dyᵀ · x
            matmul(
                (l.out, l.inp, b),
                &mut g[l.weight..l.weight + l.out * l.inp],
                &dy,
                (1, l.out),
                inp,
                (l.inp, 1),
                true,
            );
            let db = &mut g[l.bias..l.bias + l.out];
            for row in dy.chunks_exact(l.out) {
                for (d, &v) in db.iter_mut().zip(row) {
                    *d += v;
                }
            }
            if i == 0 && !want_input_grad {
                return None;
            }
            // dx = dy · W, then through the previous layer's ELU.
            let mut dx = vec![0.0f32; b * l.inp];
            matmul(
                (b, l.inp, l.out),
                &mut dx,
                &dy,
                (l.out, 1),
                &p[l.weight..l.weight + l.out * l.inp],
                (l.inp, 1),
                false,
            );
            if i > 0 {
                let h = &acts[i - 1];
                for_rows_with(&mut dx, h, l.inp, |d, h| {
                    for (d, &h) in d.iter_mut().zip(h) {
                        *d *= if h > 0.0 { 1.0 } else { h + 1.0 };
                    }
                });
            }
            dy = dx;
        }
        Some(dy)
    }
}

/// Below this many values an element-wise pass runs on the caller's thread (splitting costs
/// more than it saves).
const PAR_MIN_VALUES: usize = 1 << 16;

/// `f` on every row of `x` (rows of `width`), split over the pool for large buffers.
fn for_rows(x: &mut [f32], width: usize, f: impl Fn(&mut [f32]) + Sync) {
    if x.len() < PAR_MIN_VALUES || width == 0 {
        x.chunks_exact_mut(width.max(1)).for_each(f);
        return;
    }
    let rows_per_task = (PAR_MIN_VALUES / 4 / width).max(1);
    x.par_chunks_mut(rows_per_task * width)
        .for_each(|c| c.chunks_exact_mut(width).for_each(&f));
}

/// `f` on matching blocks of `x` and `y` (same length), split over the pool for large ones.
fn for_rows_with(x: &mut [f32], y: &[f32], width: usize, f: impl Fn(&mut [f32], &[f32]) + Sync) {
    if x.len() < PAR_MIN_VALUES || width == 0 {
        f(x, y);
        return;
    }
    let block = (PAR_MIN_VALUES / 4 / width).max(1) * width;
    x.par_chunks_mut(block)
        .zip(y.par_chunks(block))
        .for_each(|(a, b)| f(a, b));
}

/// ELU (α = 1) without a branch or a libm call, so a row of it vectorizes: `e^x − 1` below
/// zero from [`exp_neg`].
#[inline(always)]
fn elu(x: f32) -> f32 {
    let e = exp_neg(x.min(0.0)) - 1.0;
    if x > 0.0 {
        x
    } else {
        e
    }
}

/// `e^x` for `x ≤ 0` (to 2 ulp; flushes to 0 below −87): `x = k ln 2 + r` with |r| ≤ ln 2 / 2,
/// a degree-6 Taylor polynomial for `e^r` and `2^k` built in the exponent bits. Integer work
/// by bit operations only (a float-to-int `as` saturates, which is a scalar branch).
#[inline(always)]
fn exp_neg(x: f32) -> f32 {
    const LOG2_E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    // Adding 1.5·2²³ rounds to the nearest integer, which then sits in the low mantissa bits.
    const ROUND: f32 = 12_582_912.0;
    let x = x.max(-87.0);
    let shifted = x * LOG2_E + ROUND;
    let k = shifted - ROUND;
    let k_int = shifted.to_bits().wrapping_sub(ROUND.to_bits()) as i32;
    let r = (x - k * LN2_HI) - k * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    f32::from_bits(((k_int + 127) as u32) << 23) * p
}

/// Σ x² in f64, with eight partial sums so the loop vectorizes (float additions are not
/// reassociated by the compiler).
pub fn sum_of_squares(x: &[f32]) -> f64 {
    let chunks = x.chunks_exact(8);
    let tail: f64 = chunks
        .remainder()
        .iter()
        .map(|&v| (v as f64) * (v as f64))
        .sum();
    let mut acc = [0.0f64; 8];
    for c in chunks {
        for k in 0..8 {
            acc[k] += (c[k] as f64) * (c[k] as f64);
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// Rows `[B, a]` and `[B, b]` side by side as `[B, a + b]`.
pub(super) fn concat_rows(parts: &[(&[f32], usize, usize)], b: usize) -> Vec<f32> {
    // Each part: (data, row stride, width); the first `width` values of each row are taken.
    let width: usize = parts.iter().map(|p| p.2).sum();
    let mut out = Vec::with_capacity(b * width);
    for r in 0..b {
        for &(data, stride, w) in parts {
            out.extend_from_slice(&data[r * stride..r * stride + w]);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_neg_is_within_a_few_ulp_of_libm() {
        let mut worst = 0.0f32;
        for i in 0..=200_000 {
            let x = -90.0 * i as f32 / 200_000.0;
            let (got, want) = (exp_neg(x), x.exp());
            if x >= -87.0 {
                worst = worst.max((got - want).abs() / want);
            } else {
                assert!(got < 1e-37, "{x}: {got}");
            }
        }
        assert!(worst < 4.0 * f32::EPSILON, "relative error {worst}");
        assert_eq!(elu(2.5), 2.5);
        assert!((elu(-1.0) - (-1.0f32).exp_m1()).abs() < 1e-7);
        assert_eq!(exp_neg(0.0), 1.0);
    }

    #[test]
    fn sum_of_squares_matches_a_plain_sum() {
        let x: Vec<f32> = (0..1003).map(|i| (i as f32 * 0.37).sin()).collect();
        let plain: f64 = x.iter().map(|&v| (v as f64).powi(2)).sum();
        assert!((sum_of_squares(&x) - plain).abs() < 1e-9 * plain);
    }
}
