//! Dot products of one weight row (GGUF blocks) with one quantized activation row.
//!
//! `select` picks the AVX2 kernel when the CPU has AVX2 and FMA (checked once), else the
//! portable scalar one, which is also the reference the SIMD kernels are tested against.

use super::{BlockFormat, QuantizedRows, BLOCK};
use half::f16;

/// A row-dot kernel: `(weight row bytes, activations, activation row) -> Σ w·x`.
pub type RowDot = fn(&[u8], &QuantizedRows, usize) -> f32;

pub fn select(format: BlockFormat) -> RowDot {
    #[cfg(target_arch = "x86_64")]
    {
        static AVX2: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        let avx2 = *AVX2.get_or_init(|| {
            std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        });
        if avx2 {
            return match format {
                // SAFETY (all four): only selected when the CPU has AVX2 and FMA.
                BlockFormat::Q4_0 => |w, x, r| unsafe { avx2::dot_q4_0(w, x, r) },
                BlockFormat::Q4_1 => |w, x, r| unsafe { avx2::dot_q4_1(w, x, r) },
                BlockFormat::Q5_0 => |w, x, r| unsafe { avx2::dot_q5_0(w, x, r) },
                BlockFormat::Q8_0 => |w, x, r| unsafe { avx2::dot_q8_0(w, x, r) },
            };
        }
    }
    match format {
        BlockFormat::Q4_0 => |w, x, r| scalar(BlockFormat::Q4_0, w, x, r),
        BlockFormat::Q4_1 => |w, x, r| scalar(BlockFormat::Q4_1, w, x, r),
        BlockFormat::Q5_0 => |w, x, r| scalar(BlockFormat::Q5_0, w, x, r),
        BlockFormat::Q8_0 => |w, x, r| scalar(BlockFormat::Q8_0, w, x, r),
    }
}

fn half_at(b: &[u8], at: usize) -> f32 {
    f16::from_le_bytes([b[at], b[at + 1]]).to_f32()
}

/// Portable reference kernel.
pub fn scalar(format: BlockFormat, w: &[u8], x: &QuantizedRows, r: usize) -> f32 {
    let nb = x.blocks_per_row;
    let bb = format.block_bytes();
    let mut total = 0f32;
    for b in 0..nb {
        let blk = &w[b * bb..(b + 1) * bb];
        let q = &x.values[(r * nb + b) * BLOCK..(r * nb + b + 1) * BLOCK];
        let (dx, sx, sq) = (x.scale[r * nb + b], x.scaled_sum[r * nb + b], x.sum[r * nb + b]);
        let d = half_at(blk, 0);
        let unsigned_dot = |qs: &[u8], qh: u32| -> i32 {
            (0..BLOCK)
                .map(|i| {
                    let nib = if i < 16 { qs[i] & 0x0F } else { qs[i - 16] >> 4 };
                    let u = nib | ((((qh >> i) & 1) as u8) << 4);
                    u as i32 * q[i] as i32
                })
                .sum()
        };
        total += match format {
            BlockFormat::Q4_0 => d * dx * (unsigned_dot(&blk[2..18], 0) - 8 * sq) as f32,
            BlockFormat::Q4_1 => d * dx * unsigned_dot(&blk[4..20], 0) as f32 + half_at(blk, 2) * sx,
            BlockFormat::Q5_0 => {
                let qh = u32::from_le_bytes([blk[2], blk[3], blk[4], blk[5]]);
                d * dx * (unsigned_dot(&blk[6..22], qh) - 16 * sq) as f32
            }
            BlockFormat::Q8_0 => {
                let s: i32 = blk[2..34].iter().zip(q).map(|(&w, &q)| (w as i8) as i32 * q as i32).sum();
                d * dx * s as f32
            }
        };
    }
    total
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{half_at, QuantizedRows, BLOCK};
    use std::arch::x86_64::*;

    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn hsum(v: __m256) -> f32 {
        let s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
        let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
        let s = _mm_add_ss(s, _mm_movehdup_ps(s));
        _mm_cvtss_f32(s)
    }

    /// 16 bytes of nibbles → 32 bytes 0..15: low nibbles (values 0..16) then high nibbles.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn nibbles(p: *const u8) -> __m256i {
        let qs = _mm_loadu_si128(p as *const __m128i);
        _mm256_and_si256(_mm256_set_m128i(_mm_srli_epi16(qs, 4), qs), _mm256_set1_epi8(0x0F))
    }

    /// 32 bits → 32 bytes, 0xFF where the bit is set (ggml's bytes_from_bits_32).
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn bits_to_bytes(bits: u32) -> __m256i {
        let shuf = _mm256_set_epi64x(
            0x0303030303030303,
            0x0202020202020202,
            0x0101010101010101,
            0x0000000000000000,
        );
        let bytes = _mm256_shuffle_epi8(_mm256_set1_epi32(bits as i32), shuf);
        let bytes = _mm256_or_si256(bytes, _mm256_set1_epi64x(0x7fbfdfeff7fbfdfe));
        _mm256_cmpeq_epi8(bytes, _mm256_set1_epi64x(-1))
    }

    /// Σ u·q over 32 bytes as 8 float lanes.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn unsigned_dot(u: __m256i, q: __m256i) -> __m256 {
        let p16 = _mm256_maddubs_epi16(u, q);
        _mm256_cvtepi32_ps(_mm256_madd_epi16(p16, _mm256_set1_epi16(1)))
    }

    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn load_q(x: &QuantizedRows, block: usize) -> __m256i {
        _mm256_loadu_si256(x.values.as_ptr().add(block * BLOCK) as *const __m256i)
    }

    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn dot_q4_1(w: &[u8], x: &QuantizedRows, r: usize) -> f32 {
        let nb = x.blocks_per_row;
        debug_assert!(w.len() >= nb * 20);
        let mut acc = _mm256_setzero_ps();
        let mut offset = 0f32;
        for b in 0..nb {
            let blk = w.as_ptr().add(b * 20);
            let xb = r * nb + b;
            let blk_s = std::slice::from_raw_parts(blk, 4);
            let (d, m) = (half_at(blk_s, 0), half_at(blk_s, 2));
            let p = unsigned_dot(nibbles(blk.add(4)), load_q(x, xb));
            acc = _mm256_fmadd_ps(_mm256_set1_ps(d * *x.scale.get_unchecked(xb)), p, acc);
            offset += m * *x.scaled_sum.get_unchecked(xb);
        }
        hsum(acc) + offset
    }

    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn dot_q4_0(w: &[u8], x: &QuantizedRows, r: usize) -> f32 {
        let nb = x.blocks_per_row;
        debug_assert!(w.len() >= nb * 18);
        let mut acc = _mm256_setzero_ps();
        let mut offset = 0f32;
        for b in 0..nb {
            let blk = w.as_ptr().add(b * 18);
            let xb = r * nb + b;
            let d = half_at(std::slice::from_raw_parts(blk, 2), 0);
            let p = unsigned_dot(nibbles(blk.add(2)), load_q(x, xb));
            let dd = d * *x.scale.get_unchecked(xb);
            acc = _mm256_fmadd_ps(_mm256_set1_ps(dd), p, acc);
            offset -= dd * (8 * *x.sum.get_unchecked(xb)) as f32;
        }
        hsum(acc) + offset
    }

    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn dot_q5_0(w: &[u8], x: &QuantizedRows, r: usize) -> f32 {
        let nb = x.blocks_per_row;
        debug_assert!(w.len() >= nb * 22);
        let mut acc = _mm256_setzero_ps();
        let mut offset = 0f32;
        let high = _mm256_set1_epi8(0x10);
        for b in 0..nb {
            let blk = w.as_ptr().add(b * 22);
            let xb = r * nb + b;
            let head = std::slice::from_raw_parts(blk, 6);
            let d = half_at(head, 0);
            let qh = u32::from_le_bytes([head[2], head[3], head[4], head[5]]);
            let u = _mm256_or_si256(nibbles(blk.add(6)), _mm256_and_si256(bits_to_bytes(qh), high));
            let p = unsigned_dot(u, load_q(x, xb));
            let dd = d * *x.scale.get_unchecked(xb);
            acc = _mm256_fmadd_ps(_mm256_set1_ps(dd), p, acc);
            offset -= dd * (16 * *x.sum.get_unchecked(xb)) as f32;
        }
        hsum(acc) + offset
    }

    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn dot_q8_0(w: &[u8], x: &QuantizedRows, r: usize) -> f32 {
        let nb = x.blocks_per_row;
        debug_assert!(w.len() >= nb * 34);
        let mut acc = _mm256_setzero_ps();
        let ones = _mm256_set1_epi16(1);
        for b in 0..nb {
            let blk = w.as_ptr().add(b * 34);
            let xb = r * nb + b;
            let d = half_at(std::slice::from_raw_parts(blk, 2), 0);
            let wv = _mm256_loadu_si256(blk.add(2) as *const __m256i);
            let q = load_q(x, xb);
            let p16 = _mm256_maddubs_epi16(_mm256_sign_epi8(wv, wv), _mm256_sign_epi8(q, wv));
            let p = _mm256_cvtepi32_ps(_mm256_madd_epi16(p16, ones));
            acc = _mm256_fmadd_ps(_mm256_set1_ps(d * *x.scale.get_unchecked(xb)), p, acc);
        }
        hsum(acc)
    }
}
