//! The numeric kernels of the BERT encoder, on plain row-major `f32` slices.
//!
//! The encoder keeps its activations *packed*: the tokens of every sequence in a batch sit one
//! after another, with no padding rows, so every per-token operation (the linear layers, layer
//! norm, GELU) runs over exactly the real tokens. Only attention mixes tokens, and it does so
//! within one sequence's rows at a time ([`attention`]).
//!
//! Threading goes through the rayon pool the caller installs: `gemm`'s `Parallelism::Rayon` and
//! the `par_*` iterators here both run on the current pool, so one `ThreadPool::install` at the
//! top controls every thread the encoder uses.

use rayon::prelude::*;
use std::ops::Range;

/// Rows handed to one rayon task by the row-wise kernels: fewer would cost more in scheduling
/// than the work saves for a 384-wide row.
const MIN_ROWS_PER_TASK: usize = 16;

/// How many threads the kernels may use; `1` keeps everything on the calling thread.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Threads(pub usize);

impl Threads {
    fn gemm(self) -> gemm::Parallelism {
        if self.0 > 1 {
            gemm::Parallelism::Rayon(self.0)
        } else {
            gemm::Parallelism::None
        }
    }

    fn parallel(self) -> bool {
        self.0 > 1
    }
}

/// A dense row-major matrix of `f32`.
#[derive(Clone, Debug)]
pub(crate) struct Matrix {
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<f32>,
}

/// `out += a · b`, with `a` of shape `m × k` (row-major), `b` of shape `k × n` (row-major) and
/// `out` of shape `m × n` (row-major). The caller pre-fills `out` with what the product adds
/// to (bias, residual), which folds those additions into the gemm's own write pass.
pub(crate) fn matmul_add(out: &mut [f32], a: &[f32], b: &Matrix, threads: Threads) {
    let (k, n) = (b.rows, b.cols);
    let m = a.len() / k;
    // These are the safety conditions of the raw gemm call below, so they are checked always.
    assert_eq!(a.len(), m * k, "lhs is not a whole number of rows");
    assert_eq!(out.len(), m * n, "output has the wrong shape");
    assert_eq!(b.data.len(), k * n, "rhs has the wrong shape");
    if m == 0 {
        return;
    }
    // SAFETY: the three buffers hold exactly m×k, k×n and m×n elements, with the strides
    // given (row-major, unit column stride), and `out` does not alias `a` or `b`.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            out.as_mut_ptr(),
            1,
            n as isize,
            true,
            a.as_ptr(),
            1,
            k as isize,
            b.data.as_ptr(),
            1,
            n as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            threads.gemm(),
        );
    }
}

/// Sets each `bias.len()`-wide row of `out` to `bias`: the starting value of a linear layer's
/// output.
pub(crate) fn fill_rows(out: &mut [f32], bias: &[f32]) {
    for row in out.chunks_exact_mut(bias.len()) {
        row.copy_from_slice(bias);
    }
}

/// Adds `bias` to each `bias.len()`-wide row of `out`, for a linear layer whose output lands on
/// top of a residual already in `out`.
pub(crate) fn add_to_rows(out: &mut [f32], bias: &[f32]) {
    for row in out.chunks_exact_mut(bias.len()) {
        row.iter_mut().zip(bias).for_each(|(o, b)| *o += b);
    }
}

/// Layer normalisation of each row in place: `(x - mean) / sqrt(var + eps) * gamma + beta`.
pub(crate) fn layer_norm(x: &mut [f32], gamma: &[f32], beta: &[f32], eps: f32, threads: Threads) {
    let width = gamma.len();
    let norm_row = |row: &mut [f32]| {
        let n = width as f32;
        let mean = row.iter().sum::<f32>() / n;
        let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
        let inv_std = 1.0 / (var + eps).sqrt();
        for ((v, g), b) in row.iter_mut().zip(gamma).zip(beta) {
            *v = (*v - mean) * inv_std * g + b;
        }
    };
    if threads.parallel() {
        x.par_chunks_mut(width)
            .with_min_len(MIN_ROWS_PER_TASK)
            .for_each(norm_row);
    } else {
        x.chunks_mut(width).for_each(norm_row);
    }
}

/// The activation between a BERT layer's two feed-forward matrices.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Activation {
    /// `x · Φ(x)` with the exact Gaussian CDF (`hidden_act: "gelu"`).
    GeluErf,
    /// The tanh approximation of GELU (`"gelu_new"`, `"gelu_pytorch_tanh"`).
    GeluTanh,
    /// `max(0, x)`.
    Relu,
}

/// Applies `activation` to every element in place.
pub(crate) fn activate(x: &mut [f32], activation: Activation, threads: Threads) {
    let apply = |chunk: &mut [f32]| match activation {
        Activation::GeluErf => chunk.iter_mut().for_each(|v| *v = gelu_erf(*v)),
        Activation::GeluTanh => chunk.iter_mut().for_each(|v| *v = gelu_tanh(*v)),
        Activation::Relu => chunk.iter_mut().for_each(|v| *v = v.max(0.0)),
    };
    // Chunks of a few thousand elements: large enough to amortise a task, small enough to
    // spread a short batch over both threads.
    const CHUNK: usize = 4096;
    if threads.parallel() {
        x.par_chunks_mut(CHUNK).for_each(apply);
    } else {
        x.chunks_mut(CHUNK).for_each(apply);
    }
}

#[inline(always)]
fn gelu_erf(x: f32) -> f32 {
    0.5 * x * (1.0 + erf(x * std::f32::consts::FRAC_1_SQRT_2))
}

#[inline(always)]
fn gelu_tanh(x: f32) -> f32 {
    const SQRT_2_OVER_PI: f32 = 0.797_884_6;
    0.5 * x * (1.0 + (SQRT_2_OVER_PI * (x + 0.044_715 * x * x * x)).tanh())
}

/// The error function in single precision, as a ratio of two polynomials on `[-4, 4]` (beyond
/// which `erf` is ±1 to f32 precision). This is the rational approximation Eigen and XLA use
/// for `float`; evaluated in f32 it is within 3e-7 of the true value (a few ulps). Unlike a
/// call into libm it has no branches and no table look-ups, so the compiler vectorises the
/// loop in [`activate`], and GELU stops being a scalar bottleneck next to the matrix products
/// (candle's scalar `erf` took 13% of the stock BERT's time here).
#[inline(always)]
pub(crate) fn erf(x: f32) -> f32 {
    const ALPHA: [f32; 7] = [
        -1.609_603_3e-2,
        -2.954_6e-3,
        -7.349_906_3e-4,
        -5.692_506_4e-5,
        -2.101_024e-6,
        2.770_681_4e-8,
        -2.726_142_3e-10,
    ];
    const BETA: [f32; 5] = [
        -1.426_474e-2,
        -7.373_329e-3,
        -1.682_827e-3,
        -2.133_740_5e-4,
        -1.456_607_2e-5,
    ];
    let x = x.clamp(-4.0, 4.0);
    let x2 = x * x;
    let mut p = ALPHA[6];
    for &a in ALPHA[..6].iter().rev() {
        p = p.mul_add(x2, a);
    }
    let mut q = BETA[4];
    for &b in BETA[..4].iter().rev() {
        q = q.mul_add(x2, b);
    }
    x * p / q
}

/// Multi-head self-attention over packed sequences.
///
/// `qkv` holds, for every token row, its query, key and value projections side by side
/// (`3 × heads × head_dim` values). `sequences` are the row ranges of each sequence, in order
/// and without gaps. Each token attends to the tokens of its own sequence only, which is what
/// a padded batch with an attention mask computes, minus the padding. The per-head outputs are
/// written to `context`, `heads × head_dim` values per row.
pub(crate) fn attention(
    qkv: &[f32],
    context: &mut [f32],
    sequences: &[Range<usize>],
    heads: usize,
    head_dim: usize,
    threads: Threads,
) {
    let hidden = heads * head_dim;
    assert_eq!(
        qkv.len(),
        context.len() * 3,
        "qkv rows must match context rows"
    );
    let scale = 1.0 / (head_dim as f32).sqrt();

    let one_sequence = |(rows, context): (&Range<usize>, &mut [f32])| {
        let len = rows.len();
        let qkv = &qkv[rows.start * 3 * hidden..rows.end * 3 * hidden];
        let mut scores = vec![0.0f32; len];
        for head in 0..heads {
            let (q_at, k_at, v_at) = (
                head * head_dim,
                hidden + head * head_dim,
                2 * hidden + head * head_dim,
            );
            for i in 0..len {
                let query = &qkv[i * 3 * hidden + q_at..][..head_dim];
                let mut max = f32::NEG_INFINITY;
                for (j, score) in scores.iter_mut().enumerate() {
                    let key = &qkv[j * 3 * hidden + k_at..][..head_dim];
                    *score = dot(query, key) * scale;
                    max = max.max(*score);
                }
                let mut total = 0.0;
                for score in scores.iter_mut() {
                    *score = (*score - max).exp();
                    total += *score;
                }
                let out = &mut context[i * hidden + head * head_dim..][..head_dim];
                out.fill(0.0);
                for (j, score) in scores.iter().enumerate() {
                    let weight = score / total;
                    let value = &qkv[j * 3 * hidden + v_at..][..head_dim];
                    for (o, v) in out.iter_mut().zip(value) {
                        *o += weight * v;
                    }
                }
            }
        }
    };

    // Cut `context` into each sequence's own rows so the sequences can run in parallel.
    let mut parts = Vec::with_capacity(sequences.len());
    let mut rest = context;
    for rows in sequences {
        let (mine, tail) = rest.split_at_mut(rows.len() * hidden);
        parts.push((rows, mine));
        rest = tail;
    }
    if threads.parallel() {
        parts.into_par_iter().for_each(one_sequence);
    } else {
        parts.into_iter().for_each(one_sequence);
    }
}

#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    // Eight partial sums let the compiler keep one vector accumulator instead of a serial chain.
    let mut acc = [0.0f32; 8];
    let (a_body, a_tail) = a.split_at(a.len() / 8 * 8);
    let (b_body, b_tail) = b.split_at(a_body.len());
    for (ca, cb) in a_body.chunks_exact(8).zip(b_body.chunks_exact(8)) {
        for lane in 0..8 {
            acc[lane] = ca[lane].mul_add(cb[lane], acc[lane]);
        }
    }
    let tail: f32 = a_tail.iter().zip(b_tail).map(|(x, y)| x * y).sum();
    acc.iter().sum::<f32>() + tail
}

/// Scales `v` to unit Euclidean length in place (a zero vector stays zero).
pub(crate) fn l2_normalize(v: &mut [f32]) {
    let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    // sentence-transformers divides by max(norm, 1e-12); the same keeps zero vectors finite.
    let inv = 1.0 / norm.max(1e-12);
    v.iter_mut().for_each(|x| *x *= inv);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn erf_matches_the_series_to_f32_precision() {
        // Reference by the Taylor series in f64, which converges well on |x| <= 3.
        fn erf_series(x: f64) -> f64 {
            let mut term = x;
            let mut sum = x;
            for n in 1..200 {
                term *= -x * x / n as f64;
                sum += term / (2 * n + 1) as f64;
            }
            sum * 2.0 / std::f64::consts::PI.sqrt()
        }
        let mut worst = 0.0f64;
        for i in -3000..=3000 {
            let x = i as f64 / 1000.0;
            worst = worst.max((erf(x as f32) as f64 - erf_series(x)).abs());
        }
        assert!(worst < 4e-7, "max |erf error| = {worst}");
        assert!((erf(10.0) - 1.0).abs() < 1e-6 && erf(10.0) <= 1.0);
        assert_eq!(erf(-10.0), -erf(10.0));
    }

    #[test]
    fn layer_norm_gives_zero_mean_unit_variance() {
        let mut x = vec![1.0, 2.0, 3.0, 4.0, -1.0, 0.0, 1.0, 8.0];
        layer_norm(&mut x, &[1.0; 4], &[0.0; 4], 1e-12, Threads(1));
        for row in x.chunks(4) {
            let mean = row.iter().sum::<f32>() / 4.0;
            let var = row.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / 4.0;
            assert!(mean.abs() < 1e-6 && (var - 1.0).abs() < 1e-5, "{row:?}");
        }
    }

    #[test]
    fn matmul_adds_the_product_to_the_prefilled_output() {
        let a = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]; // 2×3
        let b = Matrix {
            rows: 3,
            cols: 2,
            data: vec![1.0, 0.0, 0.0, 1.0, 1.0, 1.0],
        };
        let mut out = vec![10.0; 4];
        matmul_add(&mut out, &a, &b, Threads(1));
        assert_eq!(out, vec![14.0, 15.0, 20.0, 21.0]);
    }

    #[test]
    fn attention_keeps_sequences_apart() {
        // One head of width 1. Sequence 0 is a single token: it can only attend to itself, so
        // its output is its own value, whatever the second sequence holds.
        let qkv = [1.0, 1.0, 5.0, 1.0, 1.0, 7.0, 1.0, 1.0, 9.0];
        let mut context = vec![0.0; 3];
        attention(&qkv, &mut context, &[0..1, 1..3], 1, 1, Threads(1));
        assert_eq!(context[0], 5.0);
        // Equal scores in sequence 1: both tokens average its two values.
        assert!((context[1] - 8.0).abs() < 1e-6 && (context[2] - 8.0).abs() < 1e-6);
    }
}
