//! The vector operations attention does on one head: scores of queries against a tile of
//! keys, and a weighted value added to an output row, read straight from the cache (f32 or
//! f16).
//!
//! Scores: the cache stores keys dimension-major in tiles of [`KEY_TILE`] positions
//! (`crate::engine::kv_cache`), so a query is scored against a whole tile with one
//! multiply-add per dimension across the tile's keys, with no horizontal sums, and a tile
//! converted from f16 once is scored for every query of the heads that share it. Each score is
//! `Σ_d q[d]·k[d]` summed in order of `d` with one fused multiply-add each, in its own lane:
//! it does not depend on the vector width, on which queries it is computed with, or on how a
//! prompt is split into passes (tested).
//!
//! Weighted values: a query alone converts f16 rows in registers; several queries that weigh
//! the same tile of rows (the query heads of one KV head, the rows of a prefill block) share
//! one conversion of the tile and one load of each row ([`weighted_rows_many`]). Every
//! variant does one fused multiply-add per element in order of the row, and converting f16
//! to f32 is exact, so the f16 and f32 paths, the AVX2, AVX-512 and scalar code and any
//! grouping of queries give bit-identical results (tested).

use crate::engine::kv_cache::{KvRow, KEY_TILE};
use half::f16;

/// `out[q][j] = Σ_d qs[q][d] · tile[d · KEY_TILE + j]`, in order of `d`, one fused
/// multiply-add each: the scores of `Q` queries against a tile of keys (`tile` is
/// dimension-major, `qs[q].len()` dimensions). `out` is overwritten.
#[inline]
pub fn tile_scores<const Q: usize>(qs: &[&[f32]; Q], tile: &[f32], out: &mut [[f32; KEY_TILE]; Q]) {
    let dims = qs.first().map_or(0, |q| q.len());
    assert!(qs.iter().all(|q| q.len() == dims) && tile.len() >= dims * KEY_TILE);
    #[cfg(target_arch = "x86_64")]
    if avx512() {
        // SAFETY: the CPU has AVX-512 F; the lengths were checked above.
        unsafe { x86_512::tile_scores::<f32, Q>(qs, tile, out) };
        return;
    }
    #[cfg(all(target_arch = "x86_64", target_feature = "fma"))]
    {
        // SAFETY: the feature is enabled at compile time; the lengths were checked above.
        unsafe { x86::tile_scores::<f32, Q>(qs, tile, out) }
    }
    #[cfg(not(all(target_arch = "x86_64", target_feature = "fma")))]
    {
        tile_scores_scalar(qs, tile, out)
    }
}

/// Whether the kernels read f16 cache tiles as they are (AVX-512, or AVX2 with F16C:
/// converted in registers as loaded) rather than from an f32 copy the caller makes once per
/// tile ([`f16_to_f32`]). The conversion is exact, so either way gives the same bits.
pub fn reads_f16() -> bool {
    #[cfg(all(
        target_arch = "x86_64",
        target_feature = "fma",
        target_feature = "f16c"
    ))]
    {
        true
    }
    #[cfg(all(
        target_arch = "x86_64",
        not(all(target_feature = "fma", target_feature = "f16c"))
    ))]
    {
        use crate::engine::quant::Isa;
        Isa::detect() >= Isa::Avx512
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Whether the AVX-512 kernels run (the CPU has AVX-512 F).
#[cfg(target_arch = "x86_64")]
fn avx512() -> bool {
    use crate::engine::quant::Isa;
    Isa::detect() >= Isa::Avx512
}

/// [`tile_scores`] of a tile as the cache holds it. An f16 tile where [`reads_f16`] is false
/// is converted here, once per call: callers scoring several groups of queries convert it
/// once themselves.
pub fn tile_scores_of<const Q: usize>(
    qs: &[&[f32]; Q],
    tile: KvRow<'_>,
    out: &mut [[f32; KEY_TILE]; Q],
) {
    match tile {
        KvRow::F32(t) => tile_scores(qs, t, out),
        KvRow::F16(t) => {
            let dims = qs.first().map_or(0, |q| q.len());
            assert!(qs.iter().all(|q| q.len() == dims) && t.len() >= dims * KEY_TILE);
            #[cfg(target_arch = "x86_64")]
            if avx512() {
                // SAFETY: the CPU has AVX-512 F; the lengths were checked above.
                unsafe { x86_512::tile_scores::<f16, Q>(qs, t, out) };
                return;
            }
            #[cfg(all(
                target_arch = "x86_64",
                target_feature = "fma",
                target_feature = "f16c"
            ))]
            // SAFETY: the features are enabled at compile time; the lengths were checked above.
            unsafe {
                x86::tile_scores::<f16, Q>(qs, t, out)
            }
            #[cfg(not(all(
                target_arch = "x86_64",
                target_feature = "fma",
                target_feature = "f16c"
            )))]
            {
                let mut f = vec![0f32; t.len()];
                f16_to_f32(t, &mut f);
                tile_scores(qs, &f, out)
            }
        }
    }
}

/// [`weighted_rows_many`] of rows as the cache holds them (f16 rows converted in registers).
pub fn weighted_rows_of<const Q: usize>(
    outs: &mut [&mut [f32]; Q],
    probs: &[&[f32]; Q],
    rows: KvRow<'_>,
) {
    match rows {
        KvRow::F32(r) => weighted_rows_many(outs, probs, r),
        KvRow::F16(r) => {
            let d = outs.first().map_or(0, |o| o.len());
            let n = probs.first().map_or(0, |p| p.len());
            assert!(outs.iter().all(|o| o.len() == d) && probs.iter().all(|p| p.len() == n));
            assert!(r.len() >= n * d);
            #[cfg(target_arch = "x86_64")]
            if avx512() {
                // SAFETY: the CPU has AVX-512 F; the lengths were checked above.
                unsafe { x86_512::weighted_rows_many::<f16, Q>(outs, probs, r) };
                return;
            }
            #[cfg(all(
                target_arch = "x86_64",
                target_feature = "fma",
                target_feature = "f16c"
            ))]
            // SAFETY: the features are enabled at compile time; the lengths were checked above.
            unsafe {
                x86::weighted_rows_many::<f16, Q>(outs, probs, r)
            }
            #[cfg(not(all(
                target_arch = "x86_64",
                target_feature = "fma",
                target_feature = "f16c"
            )))]
            for (out, p) in outs.iter_mut().zip(probs) {
                weighted_rows_f16(out, p, r);
            }
        }
    }
}

#[allow(dead_code)] // the reference of the SIMD path, and its fallback elsewhere
fn tile_scores_scalar<const Q: usize>(
    qs: &[&[f32]; Q],
    tile: &[f32],
    out: &mut [[f32; KEY_TILE]; Q],
) {
    for (q, row) in qs.iter().zip(out.iter_mut()) {
        *row = [0.0; KEY_TILE];
        for (d, &x) in q.iter().enumerate() {
            let keys = &tile[d * KEY_TILE..(d + 1) * KEY_TILE];
            for (o, &k) in row.iter_mut().zip(keys) {
                *o = x.mul_add(k, *o);
            }
        }
    }
}

/// Softmax of `row` in place: `e^(v - max) / Σ e^(v - max)`, the exponential [`exp`] and the
/// sum in f64 over eight lanes (element `i` into lane `i % 8`, the lanes combined pairwise),
/// so that it vectorizes and gives the same bits at any vector width.
pub fn softmax_in_place(row: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        use crate::engine::quant::Isa;
        if Isa::detect() >= Isa::Avx512 {
            // SAFETY: the CPU has AVX-512 F.
            unsafe { softmax_avx512(row) };
            return;
        }
    }
    softmax_body(row)
}

/// [`softmax_body`] compiled for AVX-512: the same operations in the same order on wider
/// registers, so the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn softmax_avx512(row: &mut [f32]) {
    softmax_body(row)
}

#[inline(always)]
fn softmax_body(row: &mut [f32]) {
    // The maximum over 16 lanes (it does not depend on the order; NaN never wins, as with
    // `f32::max`), the exponentials element by element, then the sum.
    let keep = |m: f32, v: f32| if v > m { v } else { m };
    let mut lanes = [f32::NEG_INFINITY; 16];
    let mut chunks = row.chunks_exact(16);
    for c in &mut chunks {
        for (m, &v) in lanes.iter_mut().zip(c) {
            *m = keep(*m, v);
        }
    }
    let rest = chunks
        .remainder()
        .iter()
        .fold(f32::NEG_INFINITY, |m, &v| keep(m, v));
    let max = lanes.iter().fold(rest, |m, &v| keep(m, v));
    for v in row.iter_mut() {
        *v = exp(*v - max);
    }
    let mut sums = [0f64; 8];
    let mut chunks = row.chunks_exact(8);
    for c in &mut chunks {
        for (s, &v) in sums.iter_mut().zip(c) {
            *s += v as f64;
        }
    }
    for (s, &v) in sums.iter_mut().zip(chunks.remainder()) {
        *s += v as f64;
    }
    let sum =
        ((sums[0] + sums[4]) + (sums[2] + sums[6])) + ((sums[1] + sums[5]) + (sums[3] + sums[7]));
    let inv = (1.0 / sum) as f32;
    row.iter_mut().for_each(|v| *v *= inv);
}

/// `e^x` for `x ≤ 88`, within 2 ulp (Cephes' `expf`: `x = n·ln 2 + r`, a degree-7 polynomial
/// in `r`, scaled by `2^n`), 0 below -87.3. Our own rather than libm's so that it
/// vectorizes and gives the same bits on every machine and C library.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const LOG2_E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    const LOW: f32 = -87.336_55;
    // Comparisons rather than `max`, so that NaN stays NaN.
    let clamped = if x < LOW { LOW } else { x };
    let n = (clamped * LOG2_E).round_ties_even();
    let r = n.mul_add(-LN2_HI, clamped);
    let r = n.mul_add(-LN2_LO, r);
    let mut p = 1.987_569_1e-4f32;
    p = p.mul_add(r, 1.398_199_9e-3);
    p = p.mul_add(r, 8.333_452e-3);
    p = p.mul_add(r, 4.166_579_6e-2);
    p = p.mul_add(r, 1.666_666_5e-1);
    p = p.mul_add(r, 0.5);
    let e = p.mul_add(r * r, r) + 1.0;
    // `n as i32` by the float's bits (n + 1.5·2^23 holds n in its low bits): a cast that
    // vectorizes without the saturation checks `as` adds, exact for the |n| ≤ 127 reached.
    let ni = (n + 12_582_912.0).to_bits() as i32 - 0x4B40_0000;
    let scale = f32::from_bits(((ni + 127) as u32) << 23);
    let y = e * scale;
    if x < LOW {
        0.0
    } else {
        y
    }
}

/// `out += Σ_k probs[k] · rows[k]` over `probs.len()` consecutive rows of `out.len()` values,
/// in order of `k` with one fused multiply-add per element: the same bits as
/// [`add_scaled`] once per row, with the output held in registers across the rows.
#[allow(dead_code)] // the reference of the tests, and the fallback without FMA
pub fn weighted_rows(out: &mut [f32], probs: &[f32], rows: &[f32]) {
    let d = out.len();
    assert!(rows.len() >= probs.len() * d);
    for (k, &p) in probs.iter().enumerate() {
        add_scaled(out, p, &rows[k * d..(k + 1) * d]);
    }
}

/// [`weighted_rows`] of f16 rows: where F16C is missing, [`weighted_rows_of`]'s f16 path; the
/// tests check the others against it.
#[cfg_attr(
    all(
        target_arch = "x86_64",
        target_feature = "f16c",
        target_feature = "fma"
    ),
    allow(dead_code)
)]
pub fn weighted_rows_f16(out: &mut [f32], probs: &[f32], rows: &[f16]) {
    let d = out.len();
    assert!(rows.len() >= probs.len() * d);
    #[cfg(all(
        target_arch = "x86_64",
        target_feature = "f16c",
        target_feature = "fma"
    ))]
    {
        // SAFETY: the features are enabled at compile time; the length was checked above.
        unsafe { x86::weighted_rows_many::<f16, 1>(&mut [out], &[probs], rows) }
    }
    #[cfg(not(all(
        target_arch = "x86_64",
        target_feature = "f16c",
        target_feature = "fma"
    )))]
    {
        for (k, &p) in probs.iter().enumerate() {
            add_scaled_f16_scalar(out, p, &rows[k * d..(k + 1) * d]);
        }
    }
}

/// `out += p · v`, element by element (one fused multiply-add each).
#[inline]
#[allow(dead_code)] // see `weighted_rows`
pub fn add_scaled(out: &mut [f32], p: f32, v: &[f32]) {
    for (o, &v) in out.iter_mut().zip(v) {
        *o = p.mul_add(v, *o);
    }
}

#[allow(dead_code)] // the fallback of `weighted_rows_f16` elsewhere
fn add_scaled_f16_scalar(out: &mut [f32], p: f32, v: &[f16]) {
    for (o, v) in out.iter_mut().zip(v) {
        *o = p.mul_add(v.to_f32(), *o);
    }
}

/// [`weighted_rows`] for `Q` queries over the same f32 rows (each query with its own
/// probabilities, all of one length): each row is loaded once for all of them. The same bits
/// as [`weighted_rows`] per query, with AVX-512 where the CPU has it.
pub fn weighted_rows_many<const Q: usize>(
    outs: &mut [&mut [f32]; Q],
    probs: &[&[f32]; Q],
    rows: &[f32],
) {
    let d = outs.first().map_or(0, |o| o.len());
    let n = probs.first().map_or(0, |p| p.len());
    assert!(outs.iter().all(|o| o.len() == d) && probs.iter().all(|p| p.len() == n));
    assert!(rows.len() >= n * d);
    #[cfg(target_arch = "x86_64")]
    {
        use crate::engine::quant::Isa;
        if Isa::detect() >= Isa::Avx512 {
            // SAFETY: the CPU has AVX-512 F; the lengths were checked above.
            unsafe { x86_512::weighted_rows_many::<f32, Q>(outs, probs, rows) };
            return;
        }
    }
    #[cfg(all(target_arch = "x86_64", target_feature = "fma"))]
    {
        // SAFETY: the feature is enabled at compile time; the lengths were checked above.
        unsafe { x86::weighted_rows_many::<f32, Q>(outs, probs, rows) }
    }
    #[cfg(not(all(target_arch = "x86_64", target_feature = "fma")))]
    {
        for (out, p) in outs.iter_mut().zip(probs) {
            weighted_rows(out, p, rows);
        }
    }
}

/// `dst = src` as f32 (exact), 16 or 8 values per instruction.
pub fn f16_to_f32(src: &[f16], dst: &mut [f32]) {
    assert_eq!(src.len(), dst.len());
    #[cfg(target_arch = "x86_64")]
    {
        use crate::engine::quant::Isa;
        if Isa::detect() >= Isa::Avx512 {
            // SAFETY: the CPU has AVX-512 F; the lengths are equal.
            unsafe { x86_512::f16_to_f32(src, dst) };
            return;
        }
    }
    #[cfg(all(target_arch = "x86_64", target_feature = "f16c"))]
    {
        // SAFETY: the feature is enabled at compile time; the lengths are equal.
        unsafe { x86::f16_to_f32(src, dst) }
    }
    #[cfg(not(all(target_arch = "x86_64", target_feature = "f16c")))]
    for (d, s) in dst.iter_mut().zip(src) {
        *d = s.to_f32();
    }
}

/// The columns `from..d` of [`weighted_rows_many`] one element at a time, after the SIMD
/// slabs: `n` rows of `d` values at `rows`.
///
/// Safety: every `outs[q]` holds `d` values, every `probs[q]` `n`, `rows` `n · d`.
#[allow(dead_code)] // only the SIMD paths have a tail
unsafe fn weighted_tail<T: Copy + Into<f32>, const Q: usize>(
    outs: &[*mut f32; Q],
    probs: &[*const f32; Q],
    rows: *const T,
    (n, d): (usize, usize),
    from: usize,
) {
    for i in from..d {
        for q in 0..Q {
            let mut o = *outs[q].add(i);
            for k in 0..n {
                o = (*probs[q].add(k)).mul_add((*rows.add(k * d + i)).into(), o);
            }
            *outs[q].add(i) = o;
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86_512 {
    use super::{f16, KEY_TILE};
    use std::arch::x86_64::*;

    /// An element of cache rows: f32, or f16 converted as it is loaded.
    pub trait Elem: Copy + Into<f32> {
        const HALF: bool;
    }
    impl Elem for f32 {
        const HALF: bool = false;
    }
    impl Elem for f16 {
        const HALF: bool = true;
    }

    /// Sixteen elements at `p` as f32 (exact).
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn load16<T: Elem>(p: *const T) -> __m512 {
        if T::HALF {
            _mm512_cvtph_ps(_mm256_loadu_si256(p as *const __m256i))
        } else {
            _mm512_loadu_ps(p as *const f32)
        }
    }

    /// The AVX2 kernel's scores with a tile row in one register, read as f32 or f16.
    ///
    /// Safety: the CPU has AVX-512 F; every query has the same length `n` and `tile` holds
    /// `n * KEY_TILE` values.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn tile_scores<T: Elem, const Q: usize>(
        qs: &[&[f32]; Q],
        tile: &[T],
        out: &mut [[f32; KEY_TILE]; Q],
    ) {
        const { assert!(KEY_TILE == 16, "one 16-lane register per tile row") };
        let dims = qs.first().map_or(0, |q| q.len());
        let mut acc = [_mm512_setzero_ps(); Q];
        let t = tile.as_ptr();
        for d in 0..dims {
            let k = load16(t.add(d * KEY_TILE));
            for q in 0..Q {
                acc[q] = _mm512_fmadd_ps(_mm512_set1_ps(*qs[q].get_unchecked(d)), k, acc[q]);
            }
        }
        for q in 0..Q {
            _mm512_storeu_ps(out[q].as_mut_ptr(), acc[q]);
        }
    }

    /// Safety: the CPU has AVX-512 F; `src` and `dst` have the same length.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn f16_to_f32(src: &[super::f16], dst: &mut [f32]) {
        let n = src.len();
        let (s, d) = (src.as_ptr(), dst.as_mut_ptr());
        let mut i = 0;
        while i + 16 <= n {
            let h = _mm256_loadu_si256(s.add(i) as *const __m256i);
            _mm512_storeu_ps(d.add(i), _mm512_cvtph_ps(h));
            i += 16;
        }
        for j in i..n {
            *d.add(j) = (*s.add(j)).to_f32();
        }
    }

    /// Slabs of 64 outputs per query (four registers each, sixteen for four queries) held
    /// across the rows, then slabs of 16, then single elements.
    ///
    /// Safety: the CPU has AVX-512 F; every output has `d` values, every probability slice
    /// `n`, `rows` at least `n · d` values.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn weighted_rows_many<T: Elem, const Q: usize>(
        outs: &mut [&mut [f32]; Q],
        probs: &[&[f32]; Q],
        rows: &[T],
    ) {
        let d = outs[0].len();
        let n = probs[0].len();
        let pr = rows.as_ptr();
        let po: [*mut f32; Q] = std::array::from_fn(|q| outs[q].as_mut_ptr());
        let pp: [*const f32; Q] = std::array::from_fn(|q| probs[q].as_ptr());
        let mut at = 0;
        while at + 64 <= d {
            let mut acc = [[_mm512_setzero_ps(); 4]; Q];
            for q in 0..Q {
                for (j, a) in acc[q].iter_mut().enumerate() {
                    *a = _mm512_loadu_ps(po[q].add(at + 16 * j));
                }
            }
            for k in 0..n {
                let row = pr.add(k * d + at);
                let v = [
                    load16(row),
                    load16(row.add(16)),
                    load16(row.add(32)),
                    load16(row.add(48)),
                ];
                for q in 0..Q {
                    let p = _mm512_set1_ps(*pp[q].add(k));
                    for j in 0..4 {
                        acc[q][j] = _mm512_fmadd_ps(p, v[j], acc[q][j]);
                    }
                }
            }
            for q in 0..Q {
                for (j, a) in acc[q].iter().enumerate() {
                    _mm512_storeu_ps(po[q].add(at + 16 * j), *a);
                }
            }
            at += 64;
        }
        while at + 16 <= d {
            let mut acc = [_mm512_setzero_ps(); Q];
            for q in 0..Q {
                acc[q] = _mm512_loadu_ps(po[q].add(at));
            }
            for k in 0..n {
                let v = load16(pr.add(k * d + at));
                for q in 0..Q {
                    acc[q] = _mm512_fmadd_ps(_mm512_set1_ps(*pp[q].add(k)), v, acc[q]);
                }
            }
            for q in 0..Q {
                _mm512_storeu_ps(po[q].add(at), acc[q]);
            }
            at += 16;
        }
        super::weighted_tail(&po, &pp, pr, (n, d), at);
    }
}

#[cfg(all(target_arch = "x86_64", target_feature = "fma"))]
mod x86 {
    use super::x86_512::Elem;
    use super::{f16, KEY_TILE};
    use std::arch::x86_64::*;

    /// Eight elements at `p` as f32 (exact): f32 as they are, f16 converted as loaded.
    #[inline]
    unsafe fn load8e<T: Elem>(p: *const T) -> __m256 {
        #[cfg(target_feature = "f16c")]
        if T::HALF {
            return _mm256_cvtph_ps(_mm_loadu_si128(p as *const __m128i));
        }
        debug_assert!(!T::HALF, "f16 rows need F16C");
        _mm256_loadu_ps(p as *const f32)
    }

    const _: () = assert!(KEY_TILE == 16, "two 8-lane registers per tile row");

    /// Eight halves at `p` as f32.
    #[cfg(target_feature = "f16c")]
    #[inline]
    unsafe fn load8(p: *const f16) -> __m256 {
        _mm256_cvtph_ps(_mm_loadu_si128(p as *const __m128i))
    }

    /// Safety: `src` and `dst` have the same length.
    #[cfg(target_feature = "f16c")]
    pub unsafe fn f16_to_f32(src: &[f16], dst: &mut [f32]) {
        let n = src.len();
        let d = dst.as_mut_ptr();
        let mut i = 0;
        while i + 8 <= n {
            _mm256_storeu_ps(d.add(i), load8(src.as_ptr().add(i)));
            i += 8;
        }
        for (j, h) in src.iter().enumerate().skip(i) {
            *d.add(j) = h.to_f32();
        }
    }

    /// Safety: every query has the same length `n` and `tile` holds `n * KEY_TILE` values;
    /// f16 tiles need F16C.
    #[inline]
    pub unsafe fn tile_scores<T: Elem, const Q: usize>(
        qs: &[&[f32]; Q],
        tile: &[T],
        out: &mut [[f32; KEY_TILE]; Q],
    ) {
        let dims = qs.first().map_or(0, |q| q.len());
        let mut lo = [_mm256_setzero_ps(); Q];
        let mut hi = [_mm256_setzero_ps(); Q];
        let t = tile.as_ptr();
        for d in 0..dims {
            let k_lo = load8e(t.add(d * KEY_TILE));
            let k_hi = load8e(t.add(d * KEY_TILE + 8));
            for q in 0..Q {
                let x = _mm256_set1_ps(*qs[q].get_unchecked(d));
                lo[q] = _mm256_fmadd_ps(x, k_lo, lo[q]);
                hi[q] = _mm256_fmadd_ps(x, k_hi, hi[q]);
            }
        }
        for q in 0..Q {
            _mm256_storeu_ps(out[q].as_mut_ptr(), lo[q]);
            _mm256_storeu_ps(out[q].as_mut_ptr().add(8), hi[q]);
        }
    }

    /// Slabs of 16 outputs per query (two registers each, eight for four queries) held across
    /// the rows, then slabs of 8, then single elements.
    ///
    /// Safety: every output has `d` values, every probability slice `n`, `rows` at least
    /// `n · d` values; f16 rows need F16C.
    pub unsafe fn weighted_rows_many<T: Elem, const Q: usize>(
        outs: &mut [&mut [f32]; Q],
        probs: &[&[f32]; Q],
        rows: &[T],
    ) {
        let d = outs[0].len();
        let n = probs[0].len();
        let pr = rows.as_ptr();
        let po: [*mut f32; Q] = std::array::from_fn(|q| outs[q].as_mut_ptr());
        let pp: [*const f32; Q] = std::array::from_fn(|q| probs[q].as_ptr());
        let mut at = 0;
        while at + 16 <= d {
            let mut acc = [[_mm256_setzero_ps(); 2]; Q];
            for q in 0..Q {
                acc[q][0] = _mm256_loadu_ps(po[q].add(at));
                acc[q][1] = _mm256_loadu_ps(po[q].add(at + 8));
            }
            for k in 0..n {
                let row = pr.add(k * d + at);
                let (v0, v1) = (load8e(row), load8e(row.add(8)));
                for q in 0..Q {
                    let p = _mm256_set1_ps(*pp[q].add(k));
                    acc[q][0] = _mm256_fmadd_ps(p, v0, acc[q][0]);
                    acc[q][1] = _mm256_fmadd_ps(p, v1, acc[q][1]);
                }
            }
            for q in 0..Q {
                _mm256_storeu_ps(po[q].add(at), acc[q][0]);
                _mm256_storeu_ps(po[q].add(at + 8), acc[q][1]);
            }
            at += 16;
        }
        while at + 8 <= d {
            let mut acc = [_mm256_setzero_ps(); Q];
            for q in 0..Q {
                acc[q] = _mm256_loadu_ps(po[q].add(at));
            }
            for k in 0..n {
                let v = load8e(pr.add(k * d + at));
                for q in 0..Q {
                    acc[q] = _mm256_fmadd_ps(_mm256_set1_ps(*pp[q].add(k)), v, acc[q]);
                }
            }
            for q in 0..Q {
                _mm256_storeu_ps(po[q].add(at), acc[q]);
            }
            at += 8;
        }
        super::weighted_tail(&po, &pp, pr, (n, d), at);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(n: usize, seed: u32) -> Vec<f32> {
        let mut x = seed.wrapping_mul(2654435761).max(1);
        (0..n)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                (x as f32 / u32::MAX as f32 - 0.5) * 8.0
            })
            .collect()
    }

    /// One score the slow way: in order of the dimension, one fused multiply-add each.
    fn score(q: &[f32], tile: &[f32], j: usize) -> f32 {
        q.iter()
            .enumerate()
            .fold(0f32, |acc, (d, &x)| x.mul_add(tile[d * KEY_TILE + j], acc))
    }

    /// A score is the same whether computed alone, four at a time, by the SIMD or the scalar
    /// code: what makes batched, chunked and grouped attention agree bit for bit.
    #[test]
    fn tile_scores_do_not_depend_on_how_queries_are_grouped() {
        for dims in [1, 4, 7, 64, 80, 256] {
            let tile = values(dims * KEY_TILE, dims as u32);
            let qs: Vec<Vec<f32>> = (0..4).map(|i| values(dims, 100 + i)).collect();
            let four = [&qs[0][..], &qs[1][..], &qs[2][..], &qs[3][..]];
            let mut together = [[0f32; KEY_TILE]; 4];
            tile_scores(&four, &tile, &mut together);
            let mut scalar = [[0f32; KEY_TILE]; 4];
            tile_scores_scalar(&four, &tile, &mut scalar);
            for (i, q) in qs.iter().enumerate() {
                let mut alone = [[0f32; KEY_TILE]; 1];
                tile_scores(&[&q[..]], &tile, &mut alone);
                for j in 0..KEY_TILE {
                    let want = score(q, &tile, j).to_bits();
                    assert_eq!(together[i][j].to_bits(), want, "dims {dims}, query {i}");
                    assert_eq!(alone[0][j].to_bits(), want, "dims {dims}, query {i}");
                    assert_eq!(scalar[i][j].to_bits(), want, "dims {dims}, query {i}");
                }
            }
        }
    }

    /// Weighted rows equal one weighted value per row, bit for bit, f16 or f32, at head
    /// sizes with and without slabs and tails.
    #[test]
    fn weighted_rows_equal_one_weighted_value_per_row() {
        for d in [1, 7, 8, 16, 64, 80, 100, 128, 256] {
            for n in [0, 1, 5, 16] {
                let start = values(d, d as u32 + 3);
                let probs: Vec<f32> = values(n, 11 + n as u32)
                    .iter()
                    .map(|v| v.abs() / 4.0)
                    .collect();
                let r16: Vec<f16> = values(n * d, 5).iter().map(|&v| f16::from_f32(v)).collect();
                let r32: Vec<f32> = r16.iter().map(|v| v.to_f32()).collect();
                let mut want = start.clone();
                for k in 0..n {
                    add_scaled(&mut want, probs[k], &r32[k * d..(k + 1) * d]);
                }
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                let mut got = start.clone();
                weighted_rows_f16(&mut got, &probs, &r16);
                assert_eq!(bits(&got), bits(&want), "f16, d {d}, n {n}");
                let mut got = start.clone();
                weighted_rows(&mut got, &probs, &r32);
                assert_eq!(bits(&got), bits(&want), "f32, d {d}, n {n}");
            }
        }
    }

    /// Our exponential is within 2 ulp of the correctly rounded one over the range softmax
    /// uses, exact at 0, 0 far below, and keeps NaN.
    #[test]
    fn exp_is_within_two_ulp() {
        let mut x = -87.0f32;
        let mut worst = 0u32;
        while x < 88.0 {
            let want = (x as f64).exp() as f32;
            let got = exp(x);
            worst = worst.max(got.to_bits().abs_diff(want.to_bits()));
            x += 0.0137;
        }
        assert!(worst <= 2, "{worst} ulp");
        assert_eq!(exp(0.0), 1.0);
        assert_eq!(exp(-100.0), 0.0);
        assert_eq!(exp(f32::NEG_INFINITY), 0.0);
        assert!(exp(f32::NAN).is_nan());
    }

    #[test]
    fn softmax_sums_to_one_and_keeps_the_order() {
        for n in [1, 3, 8, 9, 100, 1500] {
            let mut row = values(n, n as u32 + 40);
            let before = row.clone();
            softmax_in_place(&mut row);
            let sum: f64 = row.iter().map(|&v| v as f64).sum();
            assert!((sum - 1.0).abs() < 1e-5, "n {n}: {sum}");
            let max = before.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
            for (p, b) in row.iter().zip(&before) {
                let want = ((*b - max) as f64).exp()
                    / before
                        .iter()
                        .map(|&v| ((v - max) as f64).exp())
                        .sum::<f64>();
                assert!((*p as f64 - want).abs() < 1e-6 * want.max(1e-3), "n {n}");
            }
        }
    }

    /// The AVX-512 build of softmax gives the bits of the AVX2 one, and the exponential's
    /// bit-trick cast equals `as i32`, NaN and infinities included.
    #[test]
    fn softmax_is_the_same_on_every_path() {
        for n in [1, 5, 16, 17, 100, 1503] {
            let mut row = values(n, n as u32 + 7);
            if n > 3 {
                row[2] = f32::NEG_INFINITY;
            }
            let mut a = row.clone();
            let mut b = row.clone();
            softmax_in_place(&mut a);
            softmax_body(&mut b);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&a), bits(&b), "n {n}");
        }
        let mut x = -87.4f32;
        while x <= 88.0 {
            let n = (x * std::f32::consts::LOG2_E).round_ties_even();
            let ni = (n + 12_582_912.0).to_bits() as i32 - 0x4B40_0000;
            assert_eq!(ni, n as i32, "x {x}");
            x += 0.01;
        }
    }

    /// Several queries weighing the same rows get the bits of one [`weighted_rows`] each, on
    /// every instruction set this CPU has.
    #[test]
    fn weighted_rows_many_equal_weighted_rows_per_query() {
        fn check<const Q: usize>(d: usize, n: usize) {
            let rows = values(n * d, 17 + d as u32);
            let probs: Vec<Vec<f32>> = (0..Q)
                .map(|q| values(n, 30 + q as u32).iter().map(|v| v.abs()).collect())
                .collect();
            let starts: Vec<Vec<f32>> = (0..Q).map(|q| values(d, 50 + q as u32)).collect();
            let mut want = starts.clone();
            for (w, p) in want.iter_mut().zip(&probs) {
                weighted_rows(w, p, &rows);
            }
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            type Kernel<'a, const Q: usize> = &'a dyn Fn(&mut [&mut [f32]; Q], &[&[f32]; Q]);
            let run = |f: Kernel<'_, Q>| {
                let mut got = starts.clone();
                let mut it = got.iter_mut();
                let mut outs: [&mut [f32]; Q] =
                    std::array::from_fn(|_| it.next().unwrap().as_mut_slice());
                let ps: [&[f32]; Q] = std::array::from_fn(|q| probs[q].as_slice());
                f(&mut outs, &ps);
                for (g, w) in got.iter().zip(&want) {
                    assert_eq!(bits(g), bits(w), "Q {Q}, d {d}, n {n}");
                }
            };
            run(&|o, p| weighted_rows_many(o, p, &rows));
            #[cfg(all(target_arch = "x86_64", target_feature = "fma"))]
            run(&|o, p| unsafe { x86::weighted_rows_many(o, p, &rows) });
            #[cfg(target_arch = "x86_64")]
            if crate::engine::quant::Isa::detect() >= crate::engine::quant::Isa::Avx512 {
                run(&|o, p| unsafe { x86_512::weighted_rows_many(o, p, &rows) });
            }
        }
        for d in [1, 8, 16, 24, 64, 80, 128, 256] {
            for n in [0, 1, 7, 16] {
                check::<1>(d, n);
                check::<2>(d, n);
                check::<3>(d, n);
                check::<4>(d, n);
            }
        }
    }

    #[test]
    fn f16_to_f32_is_exact_at_every_length() {
        for n in [0, 1, 7, 8, 15, 16, 17, 33, 1024] {
            let src: Vec<f16> = values(n, n as u32 + 1)
                .iter()
                .map(|&v| f16::from_f32(v))
                .collect();
            let mut dst = vec![f32::NAN; n];
            f16_to_f32(&src, &mut dst);
            for (d, s) in dst.iter().zip(&src) {
                assert_eq!(d.to_bits(), s.to_f32().to_bits(), "n {n}");
            }
        }
    }

    /// Tiles and rows read as the cache holds them (f16 converted in registers, or from an
    /// f32 copy) give the bits of the f32 kernels on the converted values.
    #[test]
    fn f16_tiles_and_rows_score_and_weigh_as_their_f32_copies() {
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        for dims in [1, 16, 64, 80, 256] {
            let t16: Vec<f16> = values(dims * KEY_TILE, dims as u32 + 2)
                .iter()
                .map(|&v| f16::from_f32(v))
                .collect();
            let t32: Vec<f32> = t16.iter().map(|v| v.to_f32()).collect();
            let qs: Vec<Vec<f32>> = (0..3).map(|i| values(dims, 70 + i)).collect();
            let three = [&qs[0][..], &qs[1][..], &qs[2][..]];
            let (mut a, mut b) = ([[0f32; KEY_TILE]; 3], [[0f32; KEY_TILE]; 3]);
            tile_scores_of(&three, KvRow::F16(&t16), &mut a);
            tile_scores(&three, &t32, &mut b);
            assert_eq!(a.concat(), b.concat(), "dims {dims}");
            for n in [1, 5, 16] {
                let rows16 = &t16[..n * dims];
                let probs: Vec<Vec<f32>> = (0..3)
                    .map(|q| values(n, 90 + q).iter().map(|v| v.abs()).collect())
                    .collect();
                let ps = [&probs[0][..], &probs[1][..], &probs[2][..]];
                let starts: Vec<Vec<f32>> = (0..3).map(|q| values(dims, 110 + q)).collect();
                let (mut x, mut y) = (starts.clone(), starts.clone());
                {
                    let [x0, x1, x2] = &mut x[..] else {
                        unreachable!()
                    };
                    weighted_rows_of(&mut [x0, x1, x2], &ps, KvRow::F16(rows16));
                    let [y0, y1, y2] = &mut y[..] else {
                        unreachable!()
                    };
                    weighted_rows_many(&mut [y0, y1, y2], &ps, &t32[..n * dims]);
                }
                for (g, w) in x.iter().zip(&y) {
                    assert_eq!(bits(g), bits(w), "dims {dims}, n {n}");
                }
            }
        }
    }
}
