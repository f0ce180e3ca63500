//! The repacked layout of each format: GGUF blocks in, 16-row tiles out.
//!
//! A matrix is a sequence of groups of [`GROUP`] = 16 output rows (the last one padded with
//! zero rows). A group is a *scale section* followed by a *value section*, each holding one
//! entry per block of the format, in block order; the scale section is padded to 64 bytes so
//! that every value vector is 64-byte aligned. Lane `r` below is row `16g + r`.
//!
//! A "vector" is 64 bytes: 16 lanes × 4 bytes, lane `r` at bytes `4r..4r+4`. `V[k]` holds
//! the block's values `4k..4k+4` (or the nibbles that encode them) of every row, so one
//! `vpdpbusd` against four activation bytes broadcast to all lanes adds four products to each
//! row's sum.
//!
//! | format | scale entry per block | value entry per block |
//! |---|---|---|
//! | F32, F16 | — | per column: 16 floats (one per row) |
//! | Q4_0 | `d[16]` f16 | `V[0..4]`: GGUF bytes `qs[4k..4k+4]`; low nibbles are values `4k+i`, high nibbles `16+4k+i` |
//! | Q4_1 | `d[16]`, `m[16]` f16 | as Q4_0 |
//! | Q5_0 | `d[16]` | 16 × u32 high-bit plane `H`, then as Q4_0 |
//! | Q5_1 | `d[16]`, `m[16]` | as Q5_0 |
//! | Q8_0 | `d[16]` | `V[0..8]`: the signed bytes `4k..4k+4` |
//! | Q4_K | `d[16]`, `dmin[16]` f16, `sc[8][16]`, `m[8][16]` u8 | `V[p][0..8]` for sub-block pairs `p`: GGUF bytes `qs[32p+4k..]` (low nibble: sub-block `2p`, value `4k+i`; high: sub-block `2p+1`) |
//! | Q5_K | as Q4_K | `Hk[0..8]`: GGUF bytes `qh[4k..4k+4]`, then as Q4_K |
//! | Q6_K | `d[16]` f16, `sc[16][16]` i8 | `V[s][0..4]` for each 16 values `s`: the unsigned 6-bit values `16s+4k+i` in bytes |
//!
//! In the Q5_0 high-bit plane, byte `i` of lane `r` has bit `2k + h` set when value
//! `16h + 4k + i` has its fifth bit set, so a shift and a mask put the bit for the nibbles of
//! `V[k]` (low half `h = 0`, high half `h = 1`) at bit 4 of every byte.
//!
//! Q6_K is stored at eight bits per value (1.3× its GGUF size): its 2-bit high parts would
//! cost more instructions to merge than the extra bytes cost to read; it is a minority format
//! (some `ffn_down` matrices of Q4_K_M files).

use super::{Format, GROUP};
use half::f16;

/// (scale bytes per block, value bytes per block).
fn entry_bytes(format: Format) -> (usize, usize) {
    match format {
        Format::F32 => (0, 64),
        Format::F16 => (0, 32),
        Format::Q4_0 => (32, 256),
        Format::Q4_1 => (64, 256),
        Format::Q5_0 => (32, 320),
        Format::Q5_1 => (64, 320),
        Format::Q8_0 => (32, 512),
        Format::Q4K => (320, 2048),
        Format::Q5K => (320, 2560),
        Format::Q6K => (288, 4096),
    }
}

/// (scale-section bytes, group bytes) for a matrix of `cols` columns.
pub fn group_bytes(format: Format, cols: usize) -> (usize, usize) {
    let nb = cols / format.block_len();
    let (meta, values) = entry_bytes(format);
    let meta = (nb * meta).div_ceil(64) * 64;
    (meta, meta + nb * values)
}

/// Offset of block `b`'s scale entry and value entry inside a group.
#[inline(always)]
pub fn entry_offsets(format: Format, meta_bytes: usize, b: usize) -> (usize, usize) {
    let (meta, values) = entry_bytes(format);
    (b * meta, meta_bytes + b * values)
}

fn put_f16(out: &mut [u8], at: usize, v: [u8; 2]) {
    out[at..at + 2].copy_from_slice(&v);
}

/// The 6-bit scale and min of sub-block `j` of a Q4_K/Q5_K block (ggml's get_scale_min_k4).
pub fn scale_min_k4(j: usize, q: &[u8]) -> (u8, u8) {
    if j < 4 {
        (q[j] & 63, q[j + 4] & 63)
    } else {
        (
            (q[j + 4] & 0xF) | ((q[j - 4] >> 6) << 4),
            (q[j + 4] >> 4) | ((q[j] >> 6) << 4),
        )
    }
}

/// The 6-bit value `v` (0..256) of a GGUF Q6_K block, 0..64.
pub fn q6k_value(block: &[u8], v: usize) -> u8 {
    let (ql, qh) = (&block[..128], &block[128..192]);
    let (half, rest) = (v / 128, v % 128);
    let (t, l) = (rest / 32, rest % 32);
    let ql = &ql[64 * half..];
    let qh = qh[32 * half + l];
    let low = match t {
        0 => ql[l] & 0xF,
        1 => ql[l + 32] & 0xF,
        2 => ql[l] >> 4,
        _ => ql[l + 32] >> 4,
    };
    low | (((qh >> (2 * t)) & 3) << 4)
}

/// Writes the repacked form of GGUF data `src` into `dst` (zeroed, `groups × group_bytes`).
pub fn repack(
    format: Format,
    rows: usize,
    cols: usize,
    src: &[u8],
    dst: &mut [u8],
    meta_bytes: usize,
    group_bytes: usize,
) {
    let nb = cols / format.block_len();
    let bb = format.gguf_block_bytes();
    for row in 0..rows {
        let (g, r) = (row / GROUP, row % GROUP);
        let group = &mut dst[g * group_bytes..(g + 1) * group_bytes];
        for b in 0..nb {
            let blk = &src[(row * nb + b) * bb..(row * nb + b + 1) * bb];
            let (mo, vo) = entry_offsets(format, meta_bytes, b);
            match format {
                Format::F32 => group[vo + 4 * r..vo + 4 * r + 4].copy_from_slice(blk),
                Format::F16 => group[vo + 2 * r..vo + 2 * r + 2].copy_from_slice(blk),
                Format::Q4_0 | Format::Q4_1 | Format::Q5_0 | Format::Q5_1 => {
                    put_f16(group, mo + 2 * r, [blk[0], blk[1]]);
                    let (qs, qh) = match format {
                        Format::Q4_0 => (&blk[2..18], None),
                        Format::Q4_1 => {
                            put_f16(group, mo + 32 + 2 * r, [blk[2], blk[3]]);
                            (&blk[4..20], None)
                        }
                        Format::Q5_0 => (&blk[6..22], Some(&blk[2..6])),
                        _ => {
                            put_f16(group, mo + 32 + 2 * r, [blk[2], blk[3]]);
                            (&blk[8..24], Some(&blk[4..8]))
                        }
                    };
                    let mut vo = vo;
                    if let Some(qh) = qh {
                        let qh = u32::from_le_bytes([qh[0], qh[1], qh[2], qh[3]]);
                        for i in 0..4 {
                            let mut byte = 0u8;
                            for t in 0..8 {
                                let (k, h) = (t / 2, t % 2);
                                if (qh >> (16 * h + 4 * k + i)) & 1 == 1 {
                                    byte |= 1 << t;
                                }
                            }
                            group[vo + 4 * r + i] = byte;
                        }
                        vo += 64;
                    }
                    for k in 0..4 {
                        group[vo + 64 * k + 4 * r..vo + 64 * k + 4 * r + 4]
                            .copy_from_slice(&qs[4 * k..4 * k + 4]);
                    }
                }
                Format::Q8_0 => {
                    put_f16(group, mo + 2 * r, [blk[0], blk[1]]);
                    for k in 0..8 {
                        group[vo + 64 * k + 4 * r..vo + 64 * k + 4 * r + 4]
                            .copy_from_slice(&blk[2 + 4 * k..2 + 4 * k + 4]);
                    }
                }
                Format::Q4K | Format::Q5K => {
                    put_f16(group, mo + 2 * r, [blk[0], blk[1]]);
                    put_f16(group, mo + 32 + 2 * r, [blk[2], blk[3]]);
                    let scales = &blk[4..16];
                    for j in 0..8 {
                        let (sc, m) = scale_min_k4(j, scales);
                        group[mo + 64 + 16 * j + r] = sc;
                        group[mo + 192 + 16 * j + r] = m;
                    }
                    let (qs, vo) = if format == Format::Q5K {
                        let qh = &blk[16..48];
                        for k in 0..8 {
                            group[vo + 64 * k + 4 * r..vo + 64 * k + 4 * r + 4]
                                .copy_from_slice(&qh[4 * k..4 * k + 4]);
                        }
                        (&blk[48..176], vo + 512)
                    } else {
                        (&blk[16..144], vo)
                    };
                    for p in 0..4 {
                        for k in 0..8 {
                            let at = vo + 64 * (8 * p + k) + 4 * r;
                            group[at..at + 4]
                                .copy_from_slice(&qs[32 * p + 4 * k..32 * p + 4 * k + 4]);
                        }
                    }
                }
                Format::Q6K => {
                    put_f16(group, mo + 2 * r, [blk[208], blk[209]]);
                    for s in 0..16 {
                        group[mo + 32 + 16 * s + r] = blk[192 + s];
                    }
                    for s in 0..16 {
                        for k in 0..4 {
                            for i in 0..4 {
                                group[vo + 64 * (4 * s + k) + 4 * r + i] =
                                    q6k_value(blk, 16 * s + 4 * k + i);
                            }
                        }
                    }
                }
            }
        }
    }
}

fn f16_at(b: &[u8], at: usize) -> f32 {
    f16::from_le_bytes([b[at], b[at + 1]]).to_f32()
}

/// The unsigned quantized value `v` (within its block) of lane `r`, read back from a value
/// entry of the 32-value formats: nibble plus, for Q5, the fifth bit.
pub fn legacy_value(format: Format, entry: &[u8], r: usize, v: usize) -> u8 {
    let (h, k, i) = (v / 16, (v % 16) / 4, v % 4);
    let (qh, qs) = match format {
        Format::Q5_0 | Format::Q5_1 => (Some(entry[4 * r + i]), &entry[64..]),
        _ => (None, entry),
    };
    let byte = qs[64 * k + 4 * r + i];
    let nib = if h == 0 { byte & 0xF } else { byte >> 4 };
    match qh {
        Some(bits) => nib | (((bits >> (2 * k + h)) & 1) << 4),
        None => nib,
    }
}

/// The unsigned 4- or 5-bit value `v` (0..256) of lane `r` in a Q4_K/Q5_K value entry.
pub fn k_value(format: Format, entry: &[u8], r: usize, v: usize) -> u8 {
    let (j, w) = (v / 32, v % 32);
    let (p, hi) = (j / 2, j % 2);
    let (k, i) = (w / 4, w % 4);
    let (qh, qs) = if format == Format::Q5K {
        (Some(entry[64 * k + 4 * r + i]), &entry[512..])
    } else {
        (None, entry)
    };
    let byte = qs[64 * (8 * p + k) + 4 * r + i];
    let nib = if hi == 0 { byte & 0xF } else { byte >> 4 };
    match qh {
        Some(bits) => nib | (((bits >> j) & 1) << 4),
        None => nib,
    }
}

/// Lane `r` of a group as f32 values (`cols` of them), computed as candle and ggml
/// dequantize.
pub fn dequantize_row(
    format: Format,
    group: &[u8],
    meta_bytes: usize,
    r: usize,
    cols: usize,
    out: &mut [f32],
) {
    let nb = cols / format.block_len();
    for b in 0..nb {
        let (mo, vo) = entry_offsets(format, meta_bytes, b);
        let meta = &group[mo..];
        let entry = &group[vo..];
        match format {
            Format::F32 => {
                out[b] = f32::from_le_bytes([
                    entry[4 * r],
                    entry[4 * r + 1],
                    entry[4 * r + 2],
                    entry[4 * r + 3],
                ])
            }
            Format::F16 => out[b] = f16_at(entry, 2 * r),
            Format::Q4_0 | Format::Q4_1 | Format::Q5_0 | Format::Q5_1 => {
                let d = f16_at(meta, 2 * r);
                for v in 0..32 {
                    let u = legacy_value(format, entry, r, v) as f32;
                    out[32 * b + v] = match format {
                        Format::Q4_0 => (u - 8.0) * d,
                        Format::Q5_0 => (u - 16.0) * d,
                        _ => d * u + f16_at(meta, 32 + 2 * r),
                    };
                }
            }
            Format::Q8_0 => {
                let d = f16_at(meta, 2 * r);
                for v in 0..32 {
                    let w = entry[64 * (v / 4) + 4 * r + v % 4] as i8;
                    out[32 * b + v] = w as f32 * d;
                }
            }
            Format::Q4K | Format::Q5K => {
                let (d, dmin) = (f16_at(meta, 2 * r), f16_at(meta, 32 + 2 * r));
                for v in 0..256 {
                    let j = v / 32;
                    let (sc, m) = (meta[64 + 16 * j + r], meta[192 + 16 * j + r]);
                    let u = k_value(format, entry, r, v) as f32;
                    out[256 * b + v] = d * sc as f32 * u - dmin * m as f32;
                }
            }
            Format::Q6K => {
                let d = f16_at(meta, 2 * r);
                for v in 0..256 {
                    let s = v / 16;
                    let sc = meta[32 + 16 * s + r] as i8;
                    let u = entry[64 * (v / 4) + 4 * r + v % 4] as i32 - 32;
                    out[256 * b + v] = d * sc as f32 * u as f32;
                }
            }
        }
    }
}
