//! The vector operations attention does on one head: the dot product of a query with a key,
//! and a weighted value added to an output row, with keys and values read straight from the
//! cache, f32 or f16.
//!
//! Why a module: a decode step at a long context reads the whole KV cache once per query head,
//! as many bytes as the weights at a thousand positions for SmolLM2. Converting each f16 row
//! into a scratch row first and then reading it again doubled that traffic; here the
//! conversion happens in registers.
//!
//! Every variant sums in the same order — sixteen lanes, element `i` into lane `i % 16`, the
//! lanes combined pairwise, then the tail — and converting f16 to f32 is exact, so the f16
//! and f32 paths and the SIMD and scalar code give bit-identical results (tested).

use half::f16;

/// `Σ a·b` in sixteen lanes (vectorizable without reassociation), then combined pairwise.
#[inline]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut lanes = [0f32; 16];
    let chunks = a.len() / 16;
    for c in 0..chunks {
        let (x, y) = (&a[16 * c..16 * c + 16], &b[16 * c..16 * c + 16]);
        for i in 0..16 {
            lanes[i] = x[i].mul_add(y[i], lanes[i]);
        }
    }
    let mut tail = 0f32;
    for i in 16 * chunks..a.len() {
        tail = a[i].mul_add(b[i], tail);
    }
    combine(lanes) + tail
}

fn combine(mut lanes: [f32; 16]) -> f32 {
    let mut width = 16;
    while width > 1 {
        width /= 2;
        for i in 0..width {
            lanes[i] += lanes[i + width];
        }
    }
    lanes[0]
}

/// [`dot`] of `a` with the f16 row `b`, in the same order.
#[inline]
pub fn dot_f16(a: &[f32], b: &[f16]) -> f32 {
    debug_assert_eq!(a.len(), b.len());
    #[cfg(all(
        target_arch = "x86_64",
        target_feature = "f16c",
        target_feature = "fma"
    ))]
    {
        // SAFETY: the features are enabled at compile time; loads stay inside the slices.
        unsafe { x86::dot_f16(a, b) }
    }
    #[cfg(not(all(
        target_arch = "x86_64",
        target_feature = "f16c",
        target_feature = "fma"
    )))]
    {
        dot_f16_scalar(a, b)
    }
}

#[allow(dead_code)] // the reference of the SIMD path, and its fallback elsewhere
fn dot_f16_scalar(a: &[f32], b: &[f16]) -> f32 {
    let mut lanes = [0f32; 16];
    let chunks = a.len() / 16;
    for c in 0..chunks {
        for (i, lane) in lanes.iter_mut().enumerate() {
            let j = 16 * c + i;
            *lane = a[j].mul_add(b[j].to_f32(), *lane);
        }
    }
    let mut tail = 0f32;
    for i in 16 * chunks..a.len() {
        tail = a[i].mul_add(b[i].to_f32(), tail);
    }
    combine(lanes) + tail
}

/// `out += p · v`, element by element (one fused multiply-add each).
#[inline]
pub fn add_scaled(out: &mut [f32], p: f32, v: &[f32]) {
    for (o, &v) in out.iter_mut().zip(v) {
        *o = p.mul_add(v, *o);
    }
}

/// [`add_scaled`] of the f16 row `v`.
#[inline]
pub fn add_scaled_f16(out: &mut [f32], p: f32, v: &[f16]) {
    debug_assert_eq!(out.len(), v.len());
    #[cfg(all(
        target_arch = "x86_64",
        target_feature = "f16c",
        target_feature = "fma"
    ))]
    {
        // SAFETY: as in `dot_f16`.
        unsafe { x86::add_scaled_f16(out, p, v) }
    }
    #[cfg(not(all(
        target_arch = "x86_64",
        target_feature = "f16c",
        target_feature = "fma"
    )))]
    {
        add_scaled_f16_scalar(out, p, v)
    }
}

#[allow(dead_code)]
fn add_scaled_f16_scalar(out: &mut [f32], p: f32, v: &[f16]) {
    for (o, v) in out.iter_mut().zip(v) {
        *o = p.mul_add(v.to_f32(), *o);
    }
}

#[cfg(all(
    target_arch = "x86_64",
    target_feature = "f16c",
    target_feature = "fma"
))]
mod x86 {
    use super::{combine, f16};
    use std::arch::x86_64::*;

    /// Eight halves at `p` as f32.
    #[inline]
    unsafe fn load8(p: *const f16) -> __m256 {
        _mm256_cvtph_ps(_mm_loadu_si128(p as *const __m128i))
    }

    pub unsafe fn dot_f16(a: &[f32], b: &[f16]) -> f32 {
        let n = a.len().min(b.len());
        let chunks = n / 16;
        // Lanes 0..8 and 8..16 of the scalar code.
        let (mut lo, mut hi) = (_mm256_setzero_ps(), _mm256_setzero_ps());
        let (pa, pb) = (a.as_ptr(), b.as_ptr());
        for c in 0..chunks {
            let j = 16 * c;
            lo = _mm256_fmadd_ps(_mm256_loadu_ps(pa.add(j)), load8(pb.add(j)), lo);
            hi = _mm256_fmadd_ps(_mm256_loadu_ps(pa.add(j + 8)), load8(pb.add(j + 8)), hi);
        }
        let mut lanes = [0f32; 16];
        _mm256_storeu_ps(lanes.as_mut_ptr(), lo);
        _mm256_storeu_ps(lanes.as_mut_ptr().add(8), hi);
        let mut tail = 0f32;
        for i in 16 * chunks..n {
            tail = a[i].mul_add(b[i].to_f32(), tail);
        }
        combine(lanes) + tail
    }

    pub unsafe fn add_scaled_f16(out: &mut [f32], p: f32, v: &[f16]) {
        let n = out.len().min(v.len());
        let chunks = n / 8;
        let pv = _mm256_set1_ps(p);
        let (po, pw) = (out.as_mut_ptr(), v.as_ptr());
        for c in 0..chunks {
            let j = 8 * c;
            let o = _mm256_loadu_ps(po.add(j));
            _mm256_storeu_ps(po.add(j), _mm256_fmadd_ps(pv, load8(pw.add(j)), o));
        }
        for i in 8 * chunks..n {
            out[i] = p.mul_add(v[i].to_f32(), out[i]);
        }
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

    /// The f16 paths equal the f32 path on the same (exactly converted) values, bit for bit,
    /// at head sizes with and without a tail.
    #[test]
    fn the_f16_paths_equal_the_f32_path_bit_for_bit() {
        for n in [1, 7, 16, 31, 64, 80, 128, 256, 257] {
            let a = values(n, n as u32);
            let b16: Vec<f16> = values(n, 7 + n as u32)
                .iter()
                .map(|&v| f16::from_f32(v))
                .collect();
            let b32: Vec<f32> = b16.iter().map(|v| v.to_f32()).collect();
            let want = dot(&a, &b32);
            assert_eq!(dot_f16(&a, &b16).to_bits(), want.to_bits(), "dot, n = {n}");
            assert_eq!(
                dot_f16_scalar(&a, &b16).to_bits(),
                want.to_bits(),
                "n = {n}"
            );

            let p = 0.37f32;
            let mut want = a.clone();
            add_scaled(&mut want, p, &b32);
            let mut got = a.clone();
            add_scaled_f16(&mut got, p, &b16);
            let mut scalar = a.clone();
            add_scaled_f16_scalar(&mut scalar, p, &b16);
            assert_eq!(
                got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                want.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                "add_scaled, n = {n}"
            );
            assert_eq!(scalar, want);
        }
    }
}
