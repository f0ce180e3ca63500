//! x86 kernels on the repacked layout: AVX-512 with and without VNNI (one body, two
//! instantiations that differ only in the 4-byte dot product) and AVX2.
//!
//! Every kernel performs, per lane, the same operations in the same order as the scalar
//! specification (`scalar.rs`): exact integer sums per block, then `fma(sum, d·dx, acc)` in
//! block order. The results are therefore identical across instruction sets and across the
//! number of activation rows processed together, which keeps batched and single-sequence
//! decoding bit-identical.

use super::{Format, GroupKernel, Isa};

pub(super) fn kernel(format: Format, isa: Isa) -> Option<GroupKernel> {
    match isa {
        Isa::Scalar => None,
        Isa::Avx2 => Some(avx2::kernel(format)),
        Isa::Avx512 => Some(avx512bw::kernel(format)),
        Isa::Avx512Vnni => Some(avx512vnni::kernel(format)),
    }
}

/// How far ahead of the block being read a single-row product asks for its cache lines (the
/// next group's follow contiguously, so the distance runs on into it). Only for the 4- and
/// 5-bit formats: prefetching Q8_0 rows (the output heads) measured slower on the AMD EPYC,
/// and prefetching K-quant blocks (Gemma 3) no faster on the Intel Xeon. A prefetch is only a
/// hint: the result is unchanged.
///
/// Why: a single-row product streams its matrix from DRAM once, and the hardware prefetcher
/// alone left decode short of the read ceiling. AMD EPYC (Zen 2), AVX2: asking 6 KiB ahead
/// made SmolLM2's 1-thread decode 15–30 % faster (4–8 KiB all did; 16 KiB less so). Intel
/// Xeon (Sapphire Rapids class), AVX-512 VNNI: SmolLM2 decode 1.25× at 2 threads (151.6 →
/// 188.9 tok/s, 7 alternating pairs) and 1.17× at 1 (3–12 KiB all gained at 2 threads).
const PREFETCH_AHEAD: usize = 6144;

/// Asks for the `bytes` of weights `PREFETCH_AHEAD` past `at`, a cache line at a time.
#[inline(always)]
fn prefetch_ahead(at: *const u8, bytes: usize) {
    use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
    let ahead = at.wrapping_add(PREFETCH_AHEAD);
    let mut l = 0;
    while l < bytes {
        // SAFETY: a prefetch never faults, whatever the address (SSE, always present on
        // x86-64).
        unsafe { _mm_prefetch::<_MM_HINT_T0>(ahead.wrapping_add(l) as *const i8) };
        l += 64;
    }
}

/// Kernel selectors shared by the instantiations: format as a const parameter.
mod f {
    pub const F32: u8 = 0;
    pub const F16: u8 = 1;
    pub const Q4_0: u8 = 2;
    pub const Q4_1: u8 = 3;
    pub const Q5_0: u8 = 4;
    pub const Q5_1: u8 = 5;
    pub const Q8_0: u8 = 6;
    pub const Q4K: u8 = 7;
    pub const Q5K: u8 = 8;
    pub const Q6K: u8 = 9;
}

macro_rules! kernel_table {
    ($legacy:ident, $kq:ident, $float:ident) => {
        pub(in super::super) fn kernel(format: super::Format) -> super::GroupKernel {
            use super::f;
            use super::Format as F;
            macro_rules! k {
                ($fun:ident, $id:expr) => {
                    super::GroupKernel {
                        one: |g, mb, x, r| unsafe { $fun::<{ $id }, 1>(g, mb, x, r) },
                        four: |g, mb, x, r| unsafe { $fun::<{ $id }, 4>(g, mb, x, r) },
                    }
                };
            }
            match format {
                F::F32 => k!($float, f::F32),
                F::F16 => k!($float, f::F16),
                F::Q4_0 => k!($legacy, f::Q4_0),
                F::Q4_1 => k!($legacy, f::Q4_1),
                F::Q5_0 => k!($legacy, f::Q5_0),
                F::Q5_1 => k!($legacy, f::Q5_1),
                F::Q8_0 => k!($legacy, f::Q8_0),
                F::Q4K => k!($kq, f::Q4K),
                F::Q5K => k!($kq, f::Q5K),
                F::Q6K => k!($kq, f::Q6K),
            }
        }
    };
}

macro_rules! avx512_module {
    ($module:ident, $features:literal, $vnni:tt) => {
        mod $module {
            use super::super::{Activations, GROUP};
            use super::f;
            use super::prefetch_ahead;
            use std::arch::x86_64::*;

            const VNNI: bool = $vnni;

            kernel_table!(legacy, kquant, float);

            /// Four activation bytes at `p`, broadcast to all lanes.
            #[inline]
            #[target_feature(enable = $features)]
            unsafe fn bcast(p: *const i8) -> __m512i {
                _mm512_set1_epi32((p as *const i32).read_unaligned())
            }

            /// `Σ_k dot4(w[k], x[4k..4k+4])` per lane, for unsigned weights of at most
            /// `MAXW`: without VNNI, up to `32767 / (254 · MAXW)` `vpmaddubsw` results are
            /// summed in 16 bits before widening.
            #[inline]
            #[target_feature(enable = $features)]
            unsafe fn dot_run<const N: usize, const MAXW: i32>(
                w: &[__m512i; N],
                x: *const i8,
            ) -> __m512i {
                if VNNI {
                    let mut acc = _mm512_setzero_si512();
                    for (k, w) in w.iter().enumerate() {
                        acc = dpbusd(acc, *w, bcast(x.add(4 * k)));
                    }
                    acc
                } else {
                    let pairs = ((32767 / (254 * MAXW)) as usize).max(1);
                    let ones = _mm512_set1_epi16(1);
                    let mut acc = _mm512_setzero_si512();
                    let mut k = 0;
                    while k < N {
                        let mut s16 = _mm512_maddubs_epi16(w[k], bcast(x.add(4 * k)));
                        let end = (k + pairs).min(N);
                        for (j, w) in w.iter().enumerate().take(end).skip(k + 1) {
                            s16 = _mm512_add_epi16(
                                s16,
                                _mm512_maddubs_epi16(*w, bcast(x.add(4 * j))),
                            );
                        }
                        acc = _mm512_add_epi32(acc, _mm512_madd_epi16(s16, ones));
                        k = end;
                    }
                    acc
                }
            }

            #[inline]
            #[target_feature(enable = $features)]
            unsafe fn dpbusd(acc: __m512i, w: __m512i, x: __m512i) -> __m512i {
                avx512_dot!($vnni, acc, w, x)
            }

            /// The fifth bit of each byte's value, taken from bit `t` of the plane `h`, at 0x10.
            #[inline]
            #[target_feature(enable = $features)]
            unsafe fn high_bit(h: __m512i, t: u32) -> __m512i {
                let shifted = if t < 4 {
                    _mm512_sll_epi16(h, _mm_cvtsi32_si128(4 - t as i32))
                } else {
                    _mm512_srl_epi16(h, _mm_cvtsi32_si128(t as i32 - 4))
                };
                _mm512_and_si512(shifted, _mm512_set1_epi8(0x10))
            }

            #[inline]
            #[target_feature(enable = $features)]
            unsafe fn load(p: *const u8) -> __m512i {
                _mm512_loadu_si512(p as *const _)
            }

            #[inline]
            #[target_feature(enable = $features)]
            unsafe fn halfs(p: *const u8) -> __m512 {
                _mm512_cvtph_ps(_mm256_loadu_si256(p as *const __m256i))
            }

            #[inline]
            #[target_feature(enable = $features)]
            unsafe fn store<const R: usize>(acc: [__m512; R]) -> [[f32; GROUP]; R] {
                let mut out = [[0f32; GROUP]; R];
                for (o, a) in out.iter_mut().zip(acc) {
                    _mm512_storeu_ps(o.as_mut_ptr(), a);
                }
                out
            }

            /// The 32-value formats.
            #[target_feature(enable = $features)]
            pub(super) unsafe fn legacy<const F: u8, const R: usize>(
                group: &[u8],
                meta_bytes: usize,
                x: &Activations,
                r0: usize,
            ) -> [[f32; GROUP]; R] {
                let nb = x.cols / 32;
                let (mb, vb) = match F {
                    f::Q4_0 => (32, 256),
                    f::Q4_1 => (64, 256),
                    f::Q5_0 => (32, 320),
                    f::Q5_1 => (64, 320),
                    _ => (32, 512),
                };
                let has_min = F == f::Q4_1 || F == f::Q5_1;
                let g = group.as_ptr();
                let (q8, xd, xs, xsum) = (x.q8.ptr(), x.q8_d.ptr(), x.q8_s.ptr(), x.q8_sum.ptr());
                let low = _mm512_set1_epi8(0x0F);
                let mut acc = [_mm512_setzero_ps(); R];
                for b in 0..nb {
                    let meta = g.add(b * mb);
                    let vals = g.add(meta_bytes + b * vb);
                    // A decode step's product streams its matrix from memory once: ask for
                    // the lines ahead (`PREFETCH_AHEAD`). With more rows the block's work
                    // hides the latency anyway.
                    if R == 1 && F != f::Q8_0 {
                        prefetch_ahead(vals, vb);
                    }
                    let dw = halfs(meta);
                    let mw = if has_min {
                        halfs(meta.add(32))
                    } else {
                        _mm512_setzero_ps()
                    };
                    let mut w = [_mm512_setzero_si512(); 8];
                    // Q8_0: magnitudes and signs (BW) or offset-binary bytes (VNNI).
                    let mut signs = [0u64; 8];
                    if F == f::Q8_0 {
                        for (k, w) in w.iter_mut().enumerate() {
                            let v = load(vals.add(64 * k));
                            if VNNI {
                                *w = _mm512_xor_si512(v, _mm512_set1_epi8(-128));
                            } else {
                                *w = _mm512_abs_epi8(v);
                                signs[k] = _mm512_movepi8_mask(v);
                            }
                        }
                    } else {
                        let qs = if F == f::Q5_0 || F == f::Q5_1 {
                            vals.add(64)
                        } else {
                            vals
                        };
                        for j in 0..4 {
                            let v = load(qs.add(64 * j));
                            w[j] = _mm512_and_si512(v, low);
                            w[4 + j] = _mm512_and_si512(_mm512_srli_epi16(v, 4), low);
                        }
                        if F == f::Q5_0 || F == f::Q5_1 {
                            let h = load(vals);
                            for j in 0..4 {
                                w[j] = _mm512_or_si512(w[j], high_bit(h, 2 * j as u32));
                                w[4 + j] = _mm512_or_si512(w[4 + j], high_bit(h, 2 * j as u32 + 1));
                            }
                        }
                    }
                    for (r, acc) in acc.iter_mut().enumerate() {
                        let xb = (r0 + r) * nb + b;
                        let xq = q8.add(xb * 32);
                        let mut isum = if F == f::Q8_0 && !VNNI {
                            let ones = _mm512_set1_epi16(1);
                            let mut s = _mm512_setzero_si512();
                            for k in 0..8 {
                                let xv = bcast(xq.add(4 * k));
                                let xv =
                                    _mm512_mask_sub_epi8(xv, signs[k], _mm512_setzero_si512(), xv);
                                s = _mm512_add_epi32(
                                    s,
                                    _mm512_madd_epi16(_mm512_maddubs_epi16(w[k], xv), ones),
                                );
                            }
                            s
                        } else if F == f::Q5_0 || F == f::Q5_1 {
                            dot_run::<8, 31>(&w, xq)
                        } else if F == f::Q8_0 {
                            dot_run::<8, 255>(&w, xq)
                        } else {
                            dot_run::<8, 15>(&w, xq)
                        };
                        let offset = match F {
                            f::Q4_0 => 8,
                            f::Q5_0 => 16,
                            f::Q8_0 if VNNI => 128,
                            _ => 0,
                        };
                        if offset != 0 {
                            isum =
                                _mm512_sub_epi32(isum, _mm512_set1_epi32(offset * *xsum.add(xb)));
                        }
                        let dd = _mm512_mul_ps(dw, _mm512_set1_ps(*xd.add(xb)));
                        *acc = _mm512_fmadd_ps(_mm512_cvtepi32_ps(isum), dd, *acc);
                        if has_min {
                            *acc = _mm512_fmadd_ps(mw, _mm512_set1_ps(*xs.add(xb)), *acc);
                        }
                    }
                }
                store(acc)
            }

            /// Q4_K, Q5_K, Q6_K.
            #[target_feature(enable = $features)]
            pub(super) unsafe fn kquant<const F: u8, const R: usize>(
                group: &[u8],
                meta_bytes: usize,
                x: &Activations,
                r0: usize,
            ) -> [[f32; GROUP]; R] {
                let nb = x.cols / 256;
                let (mb, vb) = match F {
                    f::Q4K => (320, 2048),
                    f::Q5K => (320, 2560),
                    _ => (288, 4096),
                };
                let g = group.as_ptr();
                let (k8, kd, s16, s32) =
                    (x.k8.ptr(), x.k8_d.ptr(), x.k8_sum16.ptr(), x.k8_sum32.ptr());
                let low = _mm512_set1_epi8(0x0F);
                let mut acc = [_mm512_setzero_ps(); R];
                for b in 0..nb {
                    let meta = g.add(b * mb);
                    let vals = g.add(meta_bytes + b * vb);
                    let dw = halfs(meta);
                    let mut sums = [_mm512_setzero_si512(); R];
                    if F == f::Q6K {
                        for s in 0..16 {
                            let mut w = [_mm512_setzero_si512(); 4];
                            for (k, w) in w.iter_mut().enumerate() {
                                *w = load(vals.add(64 * (4 * s + k)));
                            }
                            let sc = _mm512_cvtepi8_epi32(_mm_loadu_si128(
                                meta.add(32 + 16 * s) as *const __m128i
                            ));
                            for (r, sum) in sums.iter_mut().enumerate() {
                                let xb = (r0 + r) * nb + b;
                                let i = dot_run::<4, 63>(&w, k8.add(xb * 256 + 16 * s));
                                let i = _mm512_sub_epi32(
                                    i,
                                    _mm512_set1_epi32(32 * *s16.add(xb * 16 + s)),
                                );
                                *sum = _mm512_add_epi32(*sum, _mm512_mullo_epi32(i, sc));
                            }
                        }
                        for (r, acc) in acc.iter_mut().enumerate() {
                            let xb = (r0 + r) * nb + b;
                            let dd = _mm512_mul_ps(dw, _mm512_set1_ps(*kd.add(xb)));
                            *acc = _mm512_fmadd_ps(_mm512_cvtepi32_ps(sums[r]), dd, *acc);
                        }
                        continue;
                    }
                    let qs = if F == f::Q5K { vals.add(512) } else { vals };
                    for p in 0..4 {
                        let mut lo = [_mm512_setzero_si512(); 8];
                        let mut hi = [_mm512_setzero_si512(); 8];
                        for k in 0..8 {
                            let v = load(qs.add(64 * (8 * p + k)));
                            lo[k] = _mm512_and_si512(v, low);
                            hi[k] = _mm512_and_si512(_mm512_srli_epi16(v, 4), low);
                            if F == f::Q5K {
                                let h = load(vals.add(64 * k));
                                lo[k] = _mm512_or_si512(lo[k], high_bit(h, 2 * p as u32));
                                hi[k] = _mm512_or_si512(hi[k], high_bit(h, 2 * p as u32 + 1));
                            }
                        }
                        let sc_lo = _mm512_cvtepu8_epi32(_mm_loadu_si128(
                            meta.add(64 + 16 * (2 * p)) as *const __m128i,
                        ));
                        let sc_hi = _mm512_cvtepu8_epi32(_mm_loadu_si128(
                            meta.add(64 + 16 * (2 * p + 1)) as *const __m128i,
                        ));
                        for (r, sum) in sums.iter_mut().enumerate() {
                            let xq = k8.add(((r0 + r) * nb + b) * 256 + 64 * p);
                            let (i_lo, i_hi) = if F == f::Q5K {
                                (dot_run::<8, 31>(&lo, xq), dot_run::<8, 31>(&hi, xq.add(32)))
                            } else {
                                (dot_run::<8, 15>(&lo, xq), dot_run::<8, 15>(&hi, xq.add(32)))
                            };
                            *sum = _mm512_add_epi32(*sum, _mm512_mullo_epi32(i_lo, sc_lo));
                            *sum = _mm512_add_epi32(*sum, _mm512_mullo_epi32(i_hi, sc_hi));
                        }
                    }
                    let mut mins = [_mm512_setzero_si512(); R];
                    for j in 0..8 {
                        let m = _mm512_cvtepu8_epi32(_mm_loadu_si128(
                            meta.add(192 + 16 * j) as *const __m128i
                        ));
                        for (r, min) in mins.iter_mut().enumerate() {
                            let xb = (r0 + r) * nb + b;
                            *min = _mm512_add_epi32(
                                *min,
                                _mm512_mullo_epi32(m, _mm512_set1_epi32(*s32.add(xb * 8 + j))),
                            );
                        }
                    }
                    let dmw = halfs(meta.add(32));
                    for (r, acc) in acc.iter_mut().enumerate() {
                        let dx = _mm512_set1_ps(*kd.add((r0 + r) * nb + b));
                        *acc = _mm512_fmadd_ps(
                            _mm512_cvtepi32_ps(sums[r]),
                            _mm512_mul_ps(dw, dx),
                            *acc,
                        );
                        *acc = _mm512_fnmadd_ps(
                            _mm512_cvtepi32_ps(mins[r]),
                            _mm512_mul_ps(dmw, dx),
                            *acc,
                        );
                    }
                }
                store(acc)
            }

            /// F32 and F16: four chains over the columns.
            #[target_feature(enable = $features)]
            pub(super) unsafe fn float<const F: u8, const R: usize>(
                group: &[u8],
                _meta_bytes: usize,
                x: &Activations,
                r0: usize,
            ) -> [[f32; GROUP]; R] {
                let cols = x.cols;
                let g = group.as_ptr();
                let xf = x.f32s.ptr();
                let mut chains = [[_mm512_setzero_ps(); 4]; R];
                for k in 0..cols {
                    let w = if F == f::F32 {
                        _mm512_loadu_ps(g.add(64 * k) as *const f32)
                    } else {
                        halfs(g.add(32 * k))
                    };
                    for (r, c) in chains.iter_mut().enumerate() {
                        let xv = _mm512_set1_ps(*xf.add((r0 + r) * cols + k));
                        c[k % 4] = _mm512_fmadd_ps(w, xv, c[k % 4]);
                    }
                }
                let mut sums = [_mm512_setzero_ps(); R];
                for (s, c) in sums.iter_mut().zip(chains) {
                    *s = _mm512_add_ps(_mm512_add_ps(c[0], c[1]), _mm512_add_ps(c[2], c[3]));
                }
                store(sums)
            }
        }
    };
}

macro_rules! avx512_dot {
    (true, $acc:expr, $w:expr, $x:expr) => {
        _mm512_dpbusd_epi32($acc, $w, $x)
    };
    (false, $acc:expr, $w:expr, $x:expr) => {
        _mm512_add_epi32(
            $acc,
            _mm512_madd_epi16(_mm512_maddubs_epi16($w, $x), _mm512_set1_epi16(1)),
        )
    };
}

avx512_module!(avx512bw, "avx512f,avx512bw,avx512vl,avx2,fma,f16c", false);
avx512_module!(
    avx512vnni,
    "avx512f,avx512bw,avx512vl,avx512vnni,avx2,fma,f16c",
    true
);

mod avx2 {
    //! Eight lanes at a time: each 16-row group is processed as two halves (bytes `32h..32h+32`
    //! of every 64-byte vector, scales `8h..8h+8`), with the same per-lane operations.

    use super::super::{Activations, GROUP};
    use super::f;
    use super::prefetch_ahead;
    use std::arch::x86_64::*;

    kernel_table!(legacy, kquant, float);

    #[inline]
    #[target_feature(enable = "avx2,fma,f16c")]
    unsafe fn bcast(p: *const i8) -> __m256i {
        _mm256_set1_epi32((p as *const i32).read_unaligned())
    }

    #[inline]
    #[target_feature(enable = "avx2,fma,f16c")]
    unsafe fn dot_run<const N: usize, const MAXW: i32>(w: &[__m256i; N], x: *const i8) -> __m256i {
        let pairs = ((32767 / (254 * MAXW)) as usize).max(1);
        let ones = _mm256_set1_epi16(1);
        let mut acc = _mm256_setzero_si256();
        let mut k = 0;
        while k < N {
            let mut s16 = _mm256_maddubs_epi16(w[k], bcast(x.add(4 * k)));
            let end = (k + pairs).min(N);
            for (j, w) in w.iter().enumerate().take(end).skip(k + 1) {
                s16 = _mm256_add_epi16(s16, _mm256_maddubs_epi16(*w, bcast(x.add(4 * j))));
            }
            acc = _mm256_add_epi32(acc, _mm256_madd_epi16(s16, ones));
            k = end;
        }
        acc
    }

    #[inline]
    #[target_feature(enable = "avx2,fma,f16c")]
    unsafe fn high_bit(h: __m256i, t: u32) -> __m256i {
        let shifted = if t < 4 {
            _mm256_sll_epi16(h, _mm_cvtsi32_si128(4 - t as i32))
        } else {
            _mm256_srl_epi16(h, _mm_cvtsi32_si128(t as i32 - 4))
        };
        _mm256_and_si256(shifted, _mm256_set1_epi8(0x10))
    }

    #[inline]
    #[target_feature(enable = "avx2,fma,f16c")]
    unsafe fn load(p: *const u8) -> __m256i {
        _mm256_loadu_si256(p as *const __m256i)
    }

    #[inline]
    #[target_feature(enable = "avx2,fma,f16c")]
    unsafe fn halfs(p: *const u8) -> __m256 {
        _mm256_cvtph_ps(_mm_loadu_si128(p as *const __m128i))
    }

    #[inline]
    #[target_feature(enable = "avx2,fma,f16c")]
    unsafe fn bytes8_u(p: *const u8) -> __m256i {
        _mm256_cvtepu8_epi32(_mm_loadl_epi64(p as *const __m128i))
    }

    #[inline]
    #[target_feature(enable = "avx2,fma,f16c")]
    unsafe fn bytes8_i(p: *const u8) -> __m256i {
        _mm256_cvtepi8_epi32(_mm_loadl_epi64(p as *const __m128i))
    }

    #[target_feature(enable = "avx2,fma,f16c")]
    pub(super) unsafe fn legacy<const F: u8, const R: usize>(
        group: &[u8],
        meta_bytes: usize,
        x: &Activations,
        r0: usize,
    ) -> [[f32; GROUP]; R] {
        let nb = x.cols / 32;
        let mut acc = [[_mm256_setzero_ps(); R]; 2];
        // Why two loop orders: with one activation row (a decode step) the group's halves are
        // taken block by block, so each cache line is read once while both halves' arithmetic
        // overlaps its arrival (half by half, the first pass waited on memory with half the
        // work and the second computed with none). With four rows, both halves' accumulators
        // and weights would not fit the 16 registers, so each half runs on its own. Each lane
        // sums its blocks in the same order either way: the bits are the same.
        if R == 1 {
            for b in 0..nb {
                for (h, acc) in acc.iter_mut().enumerate() {
                    legacy_block::<F, R>(group, meta_bytes, x, r0, b, h, acc);
                }
            }
        } else {
            for (h, acc) in acc.iter_mut().enumerate() {
                for b in 0..nb {
                    legacy_block::<F, R>(group, meta_bytes, x, r0, b, h, acc);
                }
            }
        }
        let mut out = [[0f32; GROUP]; R];
        for (h, acc) in acc.iter().enumerate() {
            for (o, a) in out.iter_mut().zip(acc) {
                _mm256_storeu_ps(o.as_mut_ptr().add(8 * h), *a);
            }
        }
        out
    }

    /// One 32-column block `b` of half `h` (eight of the group's sixteen rows) of
    /// [`legacy`], added into that half's accumulators.
    #[inline]
    #[target_feature(enable = "avx2,fma,f16c")]
    unsafe fn legacy_block<const F: u8, const R: usize>(
        group: &[u8],
        meta_bytes: usize,
        x: &Activations,
        r0: usize,
        b: usize,
        h: usize,
        acc: &mut [__m256; R],
    ) {
        let nb = x.cols / 32;
        let (mb, vb) = match F {
            f::Q4_0 => (32, 256),
            f::Q4_1 => (64, 256),
            f::Q5_0 => (32, 320),
            f::Q5_1 => (64, 320),
            _ => (32, 512),
        };
        let has_min = F == f::Q4_1 || F == f::Q5_1;
        let g = group.as_ptr();
        let (q8, xd, xs, xsum) = (x.q8.ptr(), x.q8_d.ptr(), x.q8_s.ptr(), x.q8_sum.ptr());
        let low = _mm256_set1_epi8(0x0F);
        let meta = g.add(b * mb);
        let vals = g.add(meta_bytes + b * vb + 32 * h);
        if h == 0 && F != f::Q8_0 {
            prefetch_ahead(vals, vb);
        }
        let dw = halfs(meta.add(16 * h));
        let mw = if has_min {
            halfs(meta.add(32 + 16 * h))
        } else {
            _mm256_setzero_ps()
        };
        let mut w = [_mm256_setzero_si256(); 8];
        if F == f::Q8_0 {
            for (k, w) in w.iter_mut().enumerate() {
                *w = load(vals.add(64 * k));
            }
        } else {
            let qs = if F == f::Q5_0 || F == f::Q5_1 {
                vals.add(64)
            } else {
                vals
            };
            for j in 0..4 {
                let v = load(qs.add(64 * j));
                w[j] = _mm256_and_si256(v, low);
                w[4 + j] = _mm256_and_si256(_mm256_srli_epi16(v, 4), low);
            }
            if F == f::Q5_0 || F == f::Q5_1 {
                let hb = load(vals);
                for j in 0..4 {
                    w[j] = _mm256_or_si256(w[j], high_bit(hb, 2 * j as u32));
                    w[4 + j] = _mm256_or_si256(w[4 + j], high_bit(hb, 2 * j as u32 + 1));
                }
            }
        }
        for (r, acc) in acc.iter_mut().enumerate() {
            let xb = (r0 + r) * nb + b;
            let xq = q8.add(xb * 32);
            let mut isum = if F == f::Q8_0 {
                let ones = _mm256_set1_epi16(1);
                let mut s = _mm256_setzero_si256();
                for wk in w.iter().enumerate() {
                    let (k, wk) = (wk.0, *wk.1);
                    let xv = _mm256_sign_epi8(bcast(xq.add(4 * k)), wk);
                    let aw = _mm256_sign_epi8(wk, wk);
                    s = _mm256_add_epi32(s, _mm256_madd_epi16(_mm256_maddubs_epi16(aw, xv), ones));
                }
                s
            } else if F == f::Q5_0 || F == f::Q5_1 {
                dot_run::<8, 31>(&w, xq)
            } else {
                dot_run::<8, 15>(&w, xq)
            };
            let offset = match F {
                f::Q4_0 => 8,
                f::Q5_0 => 16,
                _ => 0,
            };
            if offset != 0 {
                isum = _mm256_sub_epi32(isum, _mm256_set1_epi32(offset * *xsum.add(xb)));
            }
            let dd = _mm256_mul_ps(dw, _mm256_set1_ps(*xd.add(xb)));
            *acc = _mm256_fmadd_ps(_mm256_cvtepi32_ps(isum), dd, *acc);
            if has_min {
                *acc = _mm256_fmadd_ps(mw, _mm256_set1_ps(*xs.add(xb)), *acc);
            }
        }
    }

    #[target_feature(enable = "avx2,fma,f16c")]
    pub(super) unsafe fn kquant<const F: u8, const R: usize>(
        group: &[u8],
        meta_bytes: usize,
        x: &Activations,
        r0: usize,
    ) -> [[f32; GROUP]; R] {
        let nb = x.cols / 256;
        let (mb, vb) = match F {
            f::Q4K => (320, 2048),
            f::Q5K => (320, 2560),
            _ => (288, 4096),
        };
        let g = group.as_ptr();
        let (k8, kd, s16, s32) = (x.k8.ptr(), x.k8_d.ptr(), x.k8_sum16.ptr(), x.k8_sum32.ptr());
        let low = _mm256_set1_epi8(0x0F);
        let mut out = [[0f32; GROUP]; R];
        for h in 0..2 {
            let mut acc = [_mm256_setzero_ps(); R];
            for b in 0..nb {
                let meta = g.add(b * mb);
                let vals = g.add(meta_bytes + b * vb + 32 * h);
                let dw = halfs(meta.add(16 * h));
                let mut sums = [_mm256_setzero_si256(); R];
                if F == f::Q6K {
                    for s in 0..16 {
                        let mut w = [_mm256_setzero_si256(); 4];
                        for (k, w) in w.iter_mut().enumerate() {
                            *w = load(vals.add(64 * (4 * s + k)));
                        }
                        let sc = bytes8_i(meta.add(32 + 16 * s + 8 * h));
                        for (r, sum) in sums.iter_mut().enumerate() {
                            let xb = (r0 + r) * nb + b;
                            let i = dot_run::<4, 63>(&w, k8.add(xb * 256 + 16 * s));
                            let i =
                                _mm256_sub_epi32(i, _mm256_set1_epi32(32 * *s16.add(xb * 16 + s)));
                            *sum = _mm256_add_epi32(*sum, _mm256_mullo_epi32(i, sc));
                        }
                    }
                    for (r, acc) in acc.iter_mut().enumerate() {
                        let xb = (r0 + r) * nb + b;
                        let dd = _mm256_mul_ps(dw, _mm256_set1_ps(*kd.add(xb)));
                        *acc = _mm256_fmadd_ps(_mm256_cvtepi32_ps(sums[r]), dd, *acc);
                    }
                    continue;
                }
                let qs = if F == f::Q5K { vals.add(512) } else { vals };
                for p in 0..4 {
                    let mut lo = [_mm256_setzero_si256(); 8];
                    let mut hi = [_mm256_setzero_si256(); 8];
                    for k in 0..8 {
                        let v = load(qs.add(64 * (8 * p + k)));
                        lo[k] = _mm256_and_si256(v, low);
                        hi[k] = _mm256_and_si256(_mm256_srli_epi16(v, 4), low);
                        if F == f::Q5K {
                            let hb = load(vals.add(64 * k));
                            lo[k] = _mm256_or_si256(lo[k], high_bit(hb, 2 * p as u32));
                            hi[k] = _mm256_or_si256(hi[k], high_bit(hb, 2 * p as u32 + 1));
                        }
                    }
                    let sc_lo = bytes8_u(meta.add(64 + 16 * (2 * p) + 8 * h));
                    let sc_hi = bytes8_u(meta.add(64 + 16 * (2 * p + 1) + 8 * h));
                    for (r, sum) in sums.iter_mut().enumerate() {
                        let xq = k8.add(((r0 + r) * nb + b) * 256 + 64 * p);
                        let (i_lo, i_hi) = if F == f::Q5K {
                            (dot_run::<8, 31>(&lo, xq), dot_run::<8, 31>(&hi, xq.add(32)))
                        } else {
                            (dot_run::<8, 15>(&lo, xq), dot_run::<8, 15>(&hi, xq.add(32)))
                        };
                        *sum = _mm256_add_epi32(*sum, _mm256_mullo_epi32(i_lo, sc_lo));
                        *sum = _mm256_add_epi32(*sum, _mm256_mullo_epi32(i_hi, sc_hi));
                    }
                }
                let mut mins = [_mm256_setzero_si256(); R];
                for j in 0..8 {
                    let m = bytes8_u(meta.add(192 + 16 * j + 8 * h));
                    for (r, min) in mins.iter_mut().enumerate() {
                        let xb = (r0 + r) * nb + b;
                        *min = _mm256_add_epi32(
                            *min,
                            _mm256_mullo_epi32(m, _mm256_set1_epi32(*s32.add(xb * 8 + j))),
                        );
                    }
                }
                let dmw = halfs(meta.add(32 + 16 * h));
                for (r, acc) in acc.iter_mut().enumerate() {
                    let dx = _mm256_set1_ps(*kd.add((r0 + r) * nb + b));
                    *acc =
                        _mm256_fmadd_ps(_mm256_cvtepi32_ps(sums[r]), _mm256_mul_ps(dw, dx), *acc);
                    *acc =
                        _mm256_fnmadd_ps(_mm256_cvtepi32_ps(mins[r]), _mm256_mul_ps(dmw, dx), *acc);
                }
            }
            for (o, a) in out.iter_mut().zip(acc) {
                _mm256_storeu_ps(o.as_mut_ptr().add(8 * h), a);
            }
        }
        out
    }

    #[target_feature(enable = "avx2,fma,f16c")]
    pub(super) unsafe fn float<const F: u8, const R: usize>(
        group: &[u8],
        _meta_bytes: usize,
        x: &Activations,
        r0: usize,
    ) -> [[f32; GROUP]; R] {
        let cols = x.cols;
        let g = group.as_ptr();
        let xf = x.f32s.ptr();
        let mut out = [[0f32; GROUP]; R];
        for h in 0..2 {
            let mut chains = [[_mm256_setzero_ps(); 4]; R];
            for k in 0..cols {
                let w = if F == f::F32 {
                    _mm256_loadu_ps(g.add(64 * k + 32 * h) as *const f32)
                } else {
                    halfs(g.add(32 * k + 16 * h))
                };
                for (r, c) in chains.iter_mut().enumerate() {
                    let xv = _mm256_set1_ps(*xf.add((r0 + r) * cols + k));
                    c[k % 4] = _mm256_fmadd_ps(w, xv, c[k % 4]);
                }
            }
            for (o, c) in out.iter_mut().zip(chains) {
                let s = _mm256_add_ps(_mm256_add_ps(c[0], c[1]), _mm256_add_ps(c[2], c[3]));
                _mm256_storeu_ps(o.as_mut_ptr().add(8 * h), s);
            }
        }
        out
    }
}
