//! Matrix × activations for GGUF's 32-value block formats (Q4_0, Q4_1, Q5_0, Q8_0), with our
//! own SIMD kernels.
//!
//! candle's CPU dot products for Q4_1 and Q5_0 are scalar, and those are exactly the formats of
//! the default model (SmolLM2 Q4_1) and of most of Gemma 3's Q4_K_M file. The K-quants keep
//! using candle's kernels (see `models::transformer::Linear`).
//!
//! Method (as ggml does it): each activation row is quantized once per call to blocks of 32
//! int8 values with an f32 scale and the scale × sum of the block; a weight block is expanded
//! to 32 unsigned bytes `u` so that one `vpmaddubsw` multiplies them with the int8 activations:
//!
//! - Q4_1: `w = d·u + m`,        `Σ w·x = d·dx·Σ u·q + m·(dx·Σ q)`
//! - Q4_0: `w = d·(u − 8)`,      `Σ w·x = d·dx·(Σ u·q − 8·Σ q)`
//! - Q5_0: `w = d·(u − 16)`,     `Σ w·x = d·dx·(Σ u·q − 16·Σ q)`
//! - Q8_0: signed weights, multiplied with the sign trick (`|w|` × `sign(w)·q`).
//!
//! Output rows are split across the thread pool; for a batch of activation rows every weight
//! block is loaded once and used for all of them.

mod kernels;

use half::f16;
use rayon::prelude::*;

pub const BLOCK: usize = 32;

/// Which kernels multiply the 32-value block formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Kernels {
    /// Ours (this module): SIMD for Q4_0, Q4_1, Q5_0, Q8_0.
    #[default]
    Native,
    /// candle's `QMatMul` for every weight: slower (scalar Q4_1/Q5_0), but bit-identical to
    /// candle-transformers, which makes it the reference the tests compare against.
    Candle,
}

/// The block formats this module computes with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BlockFormat {
    Q4_0,
    Q4_1,
    Q5_0,
    Q8_0,
}

impl BlockFormat {
    /// Bytes per 32-value block in GGUF.
    pub fn block_bytes(self) -> usize {
        match self {
            BlockFormat::Q4_0 => 18,
            BlockFormat::Q4_1 => 20,
            BlockFormat::Q5_0 => 22,
            BlockFormat::Q8_0 => 34,
        }
    }

    pub fn from_ggml(dtype: candle_core::quantized::GgmlDType) -> Option<BlockFormat> {
        use candle_core::quantized::GgmlDType as G;
        Some(match dtype {
            G::Q4_0 => BlockFormat::Q4_0,
            G::Q4_1 => BlockFormat::Q4_1,
            G::Q5_0 => BlockFormat::Q5_0,
            G::Q8_0 => BlockFormat::Q8_0,
            _ => return None,
        })
    }
}

/// Activations quantized to int8 blocks: per block a scale `d`, `d × Σq`, and 32 values.
#[derive(Default)]
pub struct QuantizedRows {
    pub(crate) rows: usize,
    pub(crate) blocks_per_row: usize,
    pub(crate) scale: Vec<f32>,
    pub(crate) scaled_sum: Vec<f32>,
    /// `Σq` per block, exact: the Q4_0/Q5_0 offsets are applied in integers, as ggml does.
    pub(crate) sum: Vec<i32>,
    pub(crate) values: Vec<i8>,
}

impl QuantizedRows {
    /// Quantizes `rows × cols` activations (`cols` a multiple of 32).
    pub fn quantize(&mut self, x: &[f32], rows: usize, cols: usize) {
        let nb = cols / BLOCK;
        self.rows = rows;
        self.blocks_per_row = nb;
        self.scale.resize(rows * nb, 0.0);
        self.scaled_sum.resize(rows * nb, 0.0);
        self.sum.resize(rows * nb, 0);
        self.values.resize(rows * cols, 0);
        for (b, chunk) in x.chunks_exact(BLOCK).enumerate() {
            let amax = chunk.iter().fold(0f32, |m, v| m.max(v.abs()));
            let d = amax / 127.0;
            let inv = if d > 0.0 { 1.0 / d } else { 0.0 };
            let mut sum = 0i32;
            let out = &mut self.values[b * BLOCK..(b + 1) * BLOCK];
            for (o, &v) in out.iter_mut().zip(chunk) {
                let q = (v * inv).round() as i32;
                *o = q as i8;
                sum += q;
            }
            // Rounded to f16 exactly as candle's block_q8_0/q8_1 store them (candle forms the
            // sum term in f16 arithmetic, `f16(Σq)·f16(d)`; ggml rounds `d·Σq` once), so the
            // logits match candle's kernels and differ from llama.cpp's only by that rounding.
            let d16 = f16::from_f32(d);
            self.scale[b] = d16.to_f32();
            self.scaled_sum[b] = (f16::from_f32(sum as f32) * d16).to_f32();
            self.sum[b] = sum;
        }
    }
}

/// A weight matrix of `rows` output features × `cols` inputs in one block format.
pub struct BlockMatrix {
    format: BlockFormat,
    rows: usize,
    cols: usize,
    data: Vec<u8>,
}

impl BlockMatrix {
    /// Wraps GGUF block data; `None` if the shape does not fit the format.
    pub fn new(
        format: BlockFormat,
        rows: usize,
        cols: usize,
        data: Vec<u8>,
    ) -> Option<BlockMatrix> {
        if !cols.is_multiple_of(BLOCK) || data.len() != rows * cols / BLOCK * format.block_bytes() {
            return None;
        }
        Some(BlockMatrix {
            format,
            rows,
            cols,
            data,
        })
    }

    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn cols(&self) -> usize {
        self.cols
    }

    fn row_bytes(&self) -> usize {
        self.cols / BLOCK * self.format.block_bytes()
    }

    /// `out[r][j] = Σ_k x[r][k] · W[j][k]` for all activation rows `r` (already quantized).
    /// `out` is `x.rows × self.rows`, row-major.
    pub fn matmul(&self, x: &QuantizedRows, out: &mut [f32]) {
        assert_eq!(x.blocks_per_row * BLOCK, self.cols, "activation width");
        assert_eq!(out.len(), x.rows * self.rows, "output size");
        let m = x.rows;
        let n = self.rows;
        let rb = self.row_bytes();
        // Enough rows per task to amortise scheduling; at least one task per thread.
        let threads = rayon::current_num_threads().max(1);
        let chunk = (n / (threads * 4)).clamp(8, 256);
        let out_ptr = SyncPtr(out.as_mut_ptr());
        let kernel = kernels::select(self.format);
        let task = |c: usize| {
            let start = c * chunk;
            let end = (start + chunk).min(n);
            let out_ptr = &out_ptr;
            for j in start..end {
                let w = &self.data[j * rb..(j + 1) * rb];
                // SAFETY (the writes): every (r, j) is written by exactly one task.
                let mut r = 0;
                while r + 4 <= m {
                    let v = (kernel.four)(w, x, r);
                    for (i, v) in v.into_iter().enumerate() {
                        unsafe { *out_ptr.0.add((r + i) * n + j) = v };
                    }
                    r += 4;
                }
                for r in r..m {
                    let v = (kernel.one)(w, x, r);
                    unsafe { *out_ptr.0.add(r * n + j) = v };
                }
            }
        };
        let tasks = n.div_ceil(chunk);
        if threads == 1 {
            (0..tasks).for_each(task);
        } else {
            (0..tasks).into_par_iter().for_each(task);
        }
    }

    /// Dequantizes row `j` (for tests and reference checks).
    pub fn dequantize_row(&self, j: usize) -> Vec<f32> {
        let rb = self.row_bytes();
        let w = &self.data[j * rb..(j + 1) * rb];
        let bb = self.format.block_bytes();
        let mut out = Vec::with_capacity(self.cols);
        for block in w.chunks_exact(bb) {
            let d = f16::from_le_bytes([block[0], block[1]]).to_f32();
            match self.format {
                BlockFormat::Q4_0 | BlockFormat::Q4_1 | BlockFormat::Q5_0 => {
                    let (offset, qs, qh) = match self.format {
                        BlockFormat::Q4_0 => (-8.0 * d, &block[2..18], 0u32),
                        BlockFormat::Q4_1 => (
                            f16::from_le_bytes([block[2], block[3]]).to_f32(),
                            &block[4..20],
                            0u32,
                        ),
                        _ => (
                            -16.0 * d,
                            &block[6..22],
                            u32::from_le_bytes([block[2], block[3], block[4], block[5]]),
                        ),
                    };
                    for half in 0..2 {
                        for (i, &q) in qs.iter().enumerate() {
                            let nib = if half == 0 { q & 0x0F } else { q >> 4 };
                            let hi = ((qh >> (half * 16 + i)) & 1) as u8;
                            out.push(d * (nib | (hi << 4)) as f32 + offset);
                        }
                    }
                }
                BlockFormat::Q8_0 => out.extend(block[2..34].iter().map(|&q| d * (q as i8) as f32)),
            }
        }
        out
    }
}

struct SyncPtr(*mut f32);
// SAFETY: tasks write disjoint elements (see `matmul`).
unsafe impl Sync for SyncPtr {}
unsafe impl Send for SyncPtr {}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::quantized::{GgmlDType, QTensor};
    use candle_core::{Device, Tensor};

    fn check(dtype: GgmlDType, format: BlockFormat) {
        let (n, k, m) = (40, 96, 3);
        let w: Vec<f32> = (0..n * k)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) / 31.0)
            .collect();
        let x: Vec<f32> = (0..m * k)
            .map(|i| ((i * 53 % 97) as f32 - 48.0) / 17.0)
            .collect();
        let wt = Tensor::from_vec(w, (n, k), &Device::Cpu).unwrap();
        let q = QTensor::quantize(&wt, dtype).unwrap();
        let matrix = BlockMatrix::new(format, n, k, q.data().unwrap().to_vec()).unwrap();
        let mut xq = QuantizedRows::default();
        xq.quantize(&x, m, k);
        let mut out = vec![0f32; m * n];
        matrix.matmul(&xq, &mut out);
        // Reference: dequantized weights against the exact activations.
        let deq = q
            .dequantize(&Device::Cpu)
            .unwrap()
            .to_vec2::<f32>()
            .unwrap();
        for r in 0..m {
            for j in 0..n {
                assert_eq!(
                    matrix.dequantize_row(j),
                    deq[j],
                    "{format:?} dequantization of row {j}"
                );
                // Against the quantized activations the kernels are exact up to float rounding.
                let exact: f32 = (0..k)
                    .map(|c| {
                        deq[j][c]
                            * xq.values[r * k + c] as f32
                            * xq.scale[r * k / BLOCK + c / BLOCK]
                    })
                    .sum();
                let got = out[r * n + j];
                // Q4_1's offset uses `dx·Σq` stored as f16 (as block_q8_1 does): up to ~0.5% per row.
                let rel = if format == BlockFormat::Q4_1 {
                    1e-2
                } else {
                    1e-4
                };
                let tol = rel * exact.abs().max(1.0);
                assert!(
                    (got - exact).abs() <= tol,
                    "{format:?} ({r},{j}): {got} vs {exact}"
                );
            }
        }
    }

    #[test]
    fn kernels_match_dequantized_reference() {
        check(GgmlDType::Q4_0, BlockFormat::Q4_0);
        check(GgmlDType::Q4_1, BlockFormat::Q4_1);
        check(GgmlDType::Q5_0, BlockFormat::Q5_0);
        check(GgmlDType::Q8_0, BlockFormat::Q8_0);
    }

    #[test]
    fn simd_and_scalar_kernels_agree() {
        for (dtype, format) in [
            (GgmlDType::Q4_0, BlockFormat::Q4_0),
            (GgmlDType::Q4_1, BlockFormat::Q4_1),
            (GgmlDType::Q5_0, BlockFormat::Q5_0),
            (GgmlDType::Q8_0, BlockFormat::Q8_0),
        ] {
            let (n, k) = (8, 256);
            let w: Vec<f32> = (0..n * k)
                .map(|i| ((i * 29 % 89) as f32 - 44.0) / 13.0)
                .collect();
            let x: Vec<f32> = (0..k)
                .map(|i| ((i * 71 % 83) as f32 - 41.0) / 7.0)
                .collect();
            let q = QTensor::quantize(&Tensor::from_vec(w, (n, k), &Device::Cpu).unwrap(), dtype)
                .unwrap();
            let data = q.data().unwrap().to_vec();
            let mut xq = QuantizedRows::default();
            xq.quantize(&x, 1, k);
            let rb = k / BLOCK * format.block_bytes();
            for j in 0..n {
                let row = &data[j * rb..(j + 1) * rb];
                let fast = (kernels::select(format).one)(row, &xq, 0);
                let slow = kernels::scalar(format, row, &xq, 0);
                assert!(
                    (fast - slow).abs() <= 1e-3 * slow.abs().max(1.0),
                    "{format:?}: {fast} vs {slow}"
                );
            }
        }
    }
}
