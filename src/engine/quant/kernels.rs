//! Dot products of one weight row (GGUF blocks) with one quantized activation row.
//!
//! `select` picks the AVX2 kernel when the CPU has AVX2 and FMA (checked once), else the
//! portable scalar one, which is also the reference the SIMD kernels are tested against.

use super::{BlockFormat, QuantizedRows, BLOCK};
use half::f16;

/// Row-dot kernels for one format: `(weight row bytes, activations, first activation row)` →
/// `Σ w·x` for that row, or for it and the next three.
#[derive(Clone, Copy)]
pub struct RowDots {
    pub one: fn(&[u8], &QuantizedRows, usize) -> f32,
    pub four: fn(&[u8], &QuantizedRows, usize) -> [f32; 4],
}

pub fn select(format: BlockFormat) -> RowDots {
    #[cfg(target_arch = "x86_64")]
    {
        static AVX2: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        let avx2 = *AVX2.get_or_init(|| {
            std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
        });
        if avx2 {
            use avx2::{dot_rows, Q4_0, Q4_1, Q5_0, Q8_0};
            return match format {
                // SAFETY (all four): only selected when the CPU has AVX2 and FMA.
                BlockFormat::Q4_0 => RowDots {
                    one: |w, x, r| unsafe { dot_rows::<Q4_0, 1>(w, x, r)[0] },
                    four: |w, x, r| unsafe { dot_rows::<Q4_0, 4>(w, x, r) },
                },
                BlockFormat::Q4_1 => RowDots {
                    one: |w, x, r| unsafe { dot_rows::<Q4_1, 1>(w, x, r)[0] },
                    four: |w, x, r| unsafe { dot_rows::<Q4_1, 4>(w, x, r) },
                },
                BlockFormat::Q5_0 => RowDots {
                    one: |w, x, r| unsafe { dot_rows::<Q5_0, 1>(w, x, r)[0] },
                    four: |w, x, r| unsafe { dot_rows::<Q5_0, 4>(w, x, r) },
                },
                BlockFormat::Q8_0 => RowDots {
                    one: |w, x, r| unsafe { dot_rows::<Q8_0, 1>(w, x, r)[0] },
                    four: |w, x, r| unsafe { dot_rows::<Q8_0, 4>(w, x, r) },
                },
            };
        }
    }
    macro_rules! portable {
        ($f:expr) => {
            RowDots {
                one: |w, x, r| scalar($f, w, x, r),
                four: |w, x, r| std::array::from_fn(|i| scalar($f, w, x, r + i)),
            }
        };
    }
    match format {
        BlockFormat::Q4_0 => portable!(BlockFormat::Q4_0),
        BlockFormat::Q4_1 => portable!(BlockFormat::Q4_1),
        BlockFormat::Q5_0 => portable!(BlockFormat::Q5_0),
        BlockFormat::Q8_0 => portable!(BlockFormat::Q8_0),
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
        let (dx, sx, sq) = (
            x.scale[r * nb + b],
            x.scaled_sum[r * nb + b],
            x.sum[r * nb + b],
        );
        let d = half_at(blk, 0);
        let unsigned_dot = |qs: &[u8], qh: u32| -> i32 {
            (0..BLOCK)
                .map(|i| {
                    let nib = if i < 16 {
                        qs[i] & 0x0F
                    } else {
                        qs[i - 16] >> 4
                    };
                    let u = nib | ((((qh >> i) & 1) as u8) << 4);
                    u as i32 * q[i] as i32
                })
                .sum()
        };
        total += match format {
            BlockFormat::Q4_0 => d * dx * (unsigned_dot(&blk[2..18], 0) - 8 * sq) as f32,
            BlockFormat::Q4_1 => {
                d * dx * unsigned_dot(&blk[4..20], 0) as f32 + half_at(blk, 2) * sx
            }
            BlockFormat::Q5_0 => {
                let qh = u32::from_le_bytes([blk[2], blk[3], blk[4], blk[5]]);
                d * dx * (unsigned_dot(&blk[6..22], qh) - 16 * sq) as f32
            }
            BlockFormat::Q8_0 => {
                let s: i32 = blk[2..34]
                    .iter()
                    .zip(q)
                    .map(|(&w, &q)| (w as i8) as i32 * q as i32)
                    .sum();
                d * dx * s as f32
            }
        };
    }
    total
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    //! One generic kernel: a block format says how to expand a block to 32 bytes and how its
    //! offset enters; the kernel dots one weight row with `R` activation rows, so a block is
    //! expanded once per `R` rows (R = 1 for decode, 4 for prompt processing).

    use super::{QuantizedRows, BLOCK};
    use half::f16;
    use std::arch::x86_64::*;

    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn hsum(v: __m256) -> f32 {
        let s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
        let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
        let s = _mm_add_ss(s, _mm_movehdup_ps(s));
        _mm_cvtss_f32(s)
    }

    #[inline]
    unsafe fn half(p: *const u8) -> f32 {
        f16::from_bits(u16::from_le_bytes([*p, *p.add(1)])).to_f32()
    }

    /// 16 bytes of nibbles → 32 bytes 0..15: low nibbles (values 0..16) then high nibbles.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn nibbles(p: *const u8) -> __m256i {
        let qs = _mm_loadu_si128(p as *const __m128i);
        _mm256_and_si256(
            _mm256_set_m128i(_mm_srli_epi16(qs, 4), qs),
            _mm256_set1_epi8(0x0F),
        )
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

    /// How a block's 32 weights are expanded and corrected.
    pub enum Offset {
        /// `w = d·u + m`: add `m · (dx·Σq)`.
        Min(f32),
        /// `w = d·(u − c)`: subtract `c·Σq` before scaling.
        Centre(i32),
        /// Signed weights (`u` holds them as i8): multiply with the sign trick.
        Signed,
    }

    pub trait Format {
        const BYTES: usize;
        /// Expands the block at `p`: (weights as bytes, scale d, offset).
        unsafe fn expand(p: *const u8) -> (__m256i, f32, Offset);
    }

    pub struct Q4_0;
    pub struct Q4_1;
    pub struct Q5_0;
    pub struct Q8_0;

    impl Format for Q4_0 {
        const BYTES: usize = 18;
        #[inline(always)]
        unsafe fn expand(p: *const u8) -> (__m256i, f32, Offset) {
            (nibbles(p.add(2)), half(p), Offset::Centre(8))
        }
    }
    impl Format for Q4_1 {
        const BYTES: usize = 20;
        #[inline(always)]
        unsafe fn expand(p: *const u8) -> (__m256i, f32, Offset) {
            (nibbles(p.add(4)), half(p), Offset::Min(half(p.add(2))))
        }
    }
    impl Format for Q5_0 {
        const BYTES: usize = 22;
        #[inline(always)]
        unsafe fn expand(p: *const u8) -> (__m256i, f32, Offset) {
            let qh = u32::from_le_bytes([*p.add(2), *p.add(3), *p.add(4), *p.add(5)]);
            let high = _mm256_and_si256(bits_to_bytes(qh), _mm256_set1_epi8(0x10));
            (
                _mm256_or_si256(nibbles(p.add(6)), high),
                half(p),
                Offset::Centre(16),
            )
        }
    }
    impl Format for Q8_0 {
        const BYTES: usize = 34;
        #[inline(always)]
        unsafe fn expand(p: *const u8) -> (__m256i, f32, Offset) {
            (
                _mm256_loadu_si256(p.add(2) as *const __m256i),
                half(p),
                Offset::Signed,
            )
        }
    }

    /// `Σ w·x` of weight row `w` with activation rows `r0..r0 + R`.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn dot_rows<F: Format, const R: usize>(
        w: &[u8],
        x: &QuantizedRows,
        r0: usize,
    ) -> [f32; R] {
        let nb = x.blocks_per_row;
        debug_assert!(w.len() >= nb * F::BYTES && r0 + R <= x.rows);
        let ones = _mm256_set1_epi16(1);
        let mut acc = [_mm256_setzero_ps(); R];
        let mut offset = [0f32; R];
        for b in 0..nb {
            let (u, d, off) = F::expand(w.as_ptr().add(b * F::BYTES));
            let abs_w = match off {
                Offset::Signed => _mm256_sign_epi8(u, u),
                _ => u,
            };
            for r in 0..R {
                let xb = (r0 + r) * nb + b;
                let q = _mm256_loadu_si256(x.values.as_ptr().add(xb * BLOCK) as *const __m256i);
                let q = match off {
                    Offset::Signed => _mm256_sign_epi8(q, u),
                    _ => q,
                };
                let p = _mm256_cvtepi32_ps(_mm256_madd_epi16(_mm256_maddubs_epi16(abs_w, q), ones));
                let dd = d * *x.scale.get_unchecked(xb);
                acc[r] = _mm256_fmadd_ps(_mm256_set1_ps(dd), p, acc[r]);
                match off {
                    Offset::Min(m) => offset[r] += m * *x.scaled_sum.get_unchecked(xb),
                    Offset::Centre(c) => offset[r] -= dd * (c * *x.sum.get_unchecked(xb)) as f32,
                    Offset::Signed => {}
                }
            }
        }
        let mut out = [0f32; R];
        for r in 0..R {
            out[r] = hsum(acc[r]) + offset[r];
        }
        out
    }
}
