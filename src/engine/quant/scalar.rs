//! Portable kernels on the repacked layout: the specification the SIMD kernels are tested
//! against, and the kernels of CPUs without AVX2.
//!
//! Per block and row the integer sum `Σ u·q` is exact; it is scaled in f32 in block order,
//! as the SIMD kernels do, so they agree to float rounding.

use super::layout::{entry_offsets, k_value, legacy_value};
use super::{Activations, Format, GroupKernel, GROUP};
use half::f16;

fn f16_at(b: &[u8], at: usize) -> f32 {
    f16::from_le_bytes([b[at], b[at + 1]]).to_f32()
}

/// Outputs of the group's 16 rows for activation row `row`.
fn group_row(
    format: Format,
    group: &[u8],
    meta_bytes: usize,
    x: &Activations,
    row: usize,
) -> [f32; GROUP] {
    let cols = x.cols;
    let nb = cols / format.block_len();
    let mut out = [0f32; GROUP];
    // SAFETY (all reads of `x`): activations are not written while a product runs.
    unsafe {
        for (r, out) in out.iter_mut().enumerate() {
            let mut acc = 0f32;
            let mut chains = [0f32; 4];
            for b in 0..nb {
                let (mo, vo) = entry_offsets(format, meta_bytes, b);
                let meta = &group[mo..];
                let entry = &group[vo..];
                match format {
                    Format::F32 | Format::F16 => {
                        // Four chains over the columns (k mod 4), as the SIMD kernels run.
                        let w = if format == Format::F32 {
                            f32::from_le_bytes([
                                entry[4 * r],
                                entry[4 * r + 1],
                                entry[4 * r + 2],
                                entry[4 * r + 3],
                            ])
                        } else {
                            f16_at(entry, 2 * r)
                        };
                        let xv = x.f32s.slice(row * cols + b..row * cols + b + 1)[0];
                        chains[b % 4] = w.mul_add(xv, chains[b % 4]);
                    }
                    Format::Q4_0 | Format::Q4_1 | Format::Q5_0 | Format::Q5_1 | Format::Q8_0 => {
                        let xb = row * nb + b;
                        let q = x.q8.slice(xb * 32..xb * 32 + 32);
                        let dx = x.q8_d.slice(xb..xb + 1)[0];
                        let d = f16_at(meta, 2 * r);
                        let mut isum: i32 = (0..32)
                            .map(|v| {
                                let w = if format == Format::Q8_0 {
                                    entry[64 * (v / 4) + 4 * r + v % 4] as i8 as i32
                                } else {
                                    legacy_value(format, entry, r, v) as i32
                                };
                                w * q[v] as i32
                            })
                            .sum();
                        let sum = x.q8_sum.slice(xb..xb + 1)[0];
                        match format {
                            Format::Q4_0 => isum -= 8 * sum,
                            Format::Q5_0 => isum -= 16 * sum,
                            _ => {}
                        }
                        acc = (isum as f32).mul_add(d * dx, acc);
                        if matches!(format, Format::Q4_1 | Format::Q5_1) {
                            let m = f16_at(meta, 32 + 2 * r);
                            acc = m.mul_add(x.q8_s.slice(xb..xb + 1)[0], acc);
                        }
                    }
                    Format::Q4K | Format::Q5K => {
                        let xb = row * nb + b;
                        let q = x.k8.slice(xb * 256..xb * 256 + 256);
                        let dx = x.k8_d.slice(xb..xb + 1)[0];
                        let s32 = x.k8_sum32.slice(xb * 8..xb * 8 + 8);
                        let (mut sums, mut mins) = (0i32, 0i32);
                        for j in 0..8 {
                            let isum: i32 = (32 * j..32 * j + 32)
                                .map(|v| k_value(format, entry, r, v) as i32 * q[v] as i32)
                                .sum();
                            sums += isum * meta[64 + 16 * j + r] as i32;
                            mins += s32[j] * meta[192 + 16 * j + r] as i32;
                        }
                        let (d, dmin) = (f16_at(meta, 2 * r), f16_at(meta, 32 + 2 * r));
                        acc = (sums as f32).mul_add(d * dx, acc);
                        acc = (-(mins as f32)).mul_add(dmin * dx, acc);
                    }
                    Format::Q6K => {
                        let xb = row * nb + b;
                        let q = x.k8.slice(xb * 256..xb * 256 + 256);
                        let dx = x.k8_d.slice(xb..xb + 1)[0];
                        let s16 = x.k8_sum16.slice(xb * 16..xb * 16 + 16);
                        let mut sums = 0i32;
                        for (s, &bsum) in s16.iter().enumerate() {
                            let isum: i32 = (16 * s..16 * s + 16)
                                .map(|v| entry[64 * (v / 4) + 4 * r + v % 4] as i32 * q[v] as i32)
                                .sum();
                            sums += (isum - 32 * bsum) * (meta[32 + 16 * s + r] as i8) as i32;
                        }
                        let d = f16_at(meta, 2 * r);
                        acc = (sums as f32).mul_add(d * dx, acc);
                    }
                }
            }
            if matches!(format, Format::F32 | Format::F16) {
                acc = (chains[0] + chains[1]) + (chains[2] + chains[3]);
            }
            *out = acc;
        }
    }
    out
}

fn tile<const R: usize>(
    format: Format,
    group: &[u8],
    meta_bytes: usize,
    x: &Activations,
    r0: usize,
) -> [[f32; GROUP]; R] {
    std::array::from_fn(|i| group_row(format, group, meta_bytes, x, r0 + i))
}

macro_rules! scalar_kernel {
    ($f:expr) => {
        GroupKernel {
            one: |g, mb, x, r| tile::<1>($f, g, mb, x, r),
            four: |g, mb, x, r| tile::<4>($f, g, mb, x, r),
        }
    };
}

pub(super) fn kernel(format: Format) -> GroupKernel {
    match format {
        Format::F32 => scalar_kernel!(Format::F32),
        Format::F16 => scalar_kernel!(Format::F16),
        Format::Q4_0 => scalar_kernel!(Format::Q4_0),
        Format::Q4_1 => scalar_kernel!(Format::Q4_1),
        Format::Q5_0 => scalar_kernel!(Format::Q5_0),
        Format::Q5_1 => scalar_kernel!(Format::Q5_1),
        Format::Q8_0 => scalar_kernel!(Format::Q8_0),
        Format::Q4K => scalar_kernel!(Format::Q4K),
        Format::Q5K => scalar_kernel!(Format::Q5K),
        Format::Q6K => scalar_kernel!(Format::Q6K),
    }
}
