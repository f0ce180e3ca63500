use super::*;
use candle_core::quantized::{GgmlDType, QTensor};
use candle_core::{Device, Tensor};

fn values(n: usize, seed: usize) -> Vec<f32> {
    (0..n)
        .map(|i| {
            let h = (i * 2654435761 + seed * 40503) % 10007;
            (h as f32 / 10007.0 - 0.5) * 3.0
        })
        .collect()
}

const ALL: [(GgmlDType, Format); 10] = [
    (GgmlDType::F32, Format::F32),
    (GgmlDType::F16, Format::F16),
    (GgmlDType::Q4_0, Format::Q4_0),
    (GgmlDType::Q4_1, Format::Q4_1),
    (GgmlDType::Q5_0, Format::Q5_0),
    (GgmlDType::Q5_1, Format::Q5_1),
    (GgmlDType::Q8_0, Format::Q8_0),
    (GgmlDType::Q4K, Format::Q4K),
    (GgmlDType::Q5K, Format::Q5K),
    (GgmlDType::Q6K, Format::Q6K),
];

/// (repacked matrix, candle's dequantized weights) for a 40 × 512 matrix.
fn matrix(dtype: GgmlDType, format: Format, isa: Isa) -> (Matrix, Vec<Vec<f32>>) {
    let (n, k) = (40, 512);
    let w = Tensor::from_vec(values(n * k, 1), (n, k), &Device::Cpu).unwrap();
    let q = QTensor::quantize(&w, dtype).unwrap();
    let m = Matrix::new(format, n, k, &q.data().unwrap(), isa).unwrap();
    let deq = q
        .dequantize(&Device::Cpu)
        .unwrap()
        .to_vec2::<f32>()
        .unwrap();
    (m, deq)
}

fn acts(m: usize, k: usize) -> (Vec<f32>, Activations) {
    let x = values(m * k, 7);
    let mut a = Activations::default();
    a.set(&x, m, k, &[ActKind::F32, ActKind::Q8, ActKind::Q8K])
        .unwrap();
    (x, a)
}

#[test]
fn repacked_rows_dequantize_as_candle_does() {
    for (dtype, format) in ALL {
        let (m, deq) = matrix(dtype, format, Isa::Scalar);
        let mut row = vec![0f32; m.cols()];
        for (j, want) in deq.iter().enumerate() {
            m.dequantize_row(j, &mut row).unwrap();
            assert_eq!(&row, want, "{format:?} row {j}");
        }
    }
}

/// The quantized activation values as f32 (value × scale), per kind.
fn dequantized_acts(a: &Activations, kind: ActKind) -> Vec<f32> {
    let n = a.rows() * a.cols();
    unsafe {
        match kind {
            ActKind::F32 => a.f32s.slice(0..n).to_vec(),
            ActKind::Q8 => (0..n)
                .map(|i| a.q8.slice(i..i + 1)[0] as f32 * a.q8_d.slice(i / 32..i / 32 + 1)[0])
                .collect(),
            ActKind::Q8K => (0..n)
                .map(|i| a.k8.slice(i..i + 1)[0] as f32 * a.k8_d.slice(i / 256..i / 256 + 1)[0])
                .collect(),
        }
    }
}

#[test]
fn scalar_kernels_compute_the_product_of_the_quantized_values() {
    let (rows, k) = (5, 512);
    let (_, a) = acts(rows, k);
    for (dtype, format) in ALL {
        let (m, deq) = matrix(dtype, format, Isa::Scalar);
        let xq = dequantized_acts(&a, format.act_kind());
        let mut out = vec![0f32; rows * m.rows()];
        m.matmul(&a, &mut out).unwrap();
        for r in 0..rows {
            for (j, w) in deq.iter().enumerate() {
                let exact: f64 = (0..k).map(|c| w[c] as f64 * xq[r * k + c] as f64).sum();
                let got = out[r * m.rows() + j] as f64;
                // Q4_1/Q5_1's offset term uses the f16-rounded d·Σq, as llama.cpp's block_q8_1.
                let tol = match format {
                    Format::Q4_1 | Format::Q5_1 => 2e-2,
                    _ => 1e-3,
                } * exact.abs().max(1.0);
                assert!(
                    (got - exact).abs() <= tol,
                    "{format:?} ({r},{j}): {got} vs {exact}"
                );
            }
        }
    }
}

#[test]
fn simd_kernels_match_the_scalar_kernels_bit_for_bit() {
    let (rows, k) = (6, 512);
    let (_, a) = acts(rows, k);
    for (dtype, format) in ALL {
        let (reference, _) = matrix(dtype, format, Isa::Scalar);
        let mut want = vec![0f32; rows * reference.rows()];
        reference.matmul(&a, &mut want).unwrap();
        for isa in Isa::available() {
            let (m, _) = matrix(dtype, format, isa);
            let mut got = vec![0f32; rows * m.rows()];
            m.matmul(&a, &mut got).unwrap();
            assert_eq!(got, want, "{format:?} on {}", isa.name());
        }
    }
}

#[test]
fn a_row_gives_the_same_result_alone_and_in_a_batch() {
    // Past two row blocks and not a multiple of four: every block boundary and the tail.
    let (rows, k) = (2 * ROW_BLOCK + 7, 512);
    let (x, a) = acts(rows, k);
    let isa = Isa::detect();
    for (dtype, format) in ALL {
        let (m, _) = matrix(dtype, format, isa);
        let mut batched = vec![0f32; rows * m.rows()];
        m.matmul(&a, &mut batched).unwrap();
        for r in 0..rows {
            let mut one = Activations::default();
            one.set(&x[r * k..(r + 1) * k], 1, k, &[format.act_kind()])
                .unwrap();
            let mut single = vec![0f32; m.rows()];
            m.matmul(&one, &mut single).unwrap();
            assert_eq!(
                &batched[r * m.rows()..(r + 1) * m.rows()],
                &single[..],
                "{format:?} row {r}"
            );
        }
    }
}

#[test]
fn some_rows_and_groups_give_the_bits_of_the_whole_product() {
    // Runs of rows of every length mod 4 (the four-row kernel and the one-row tail), and
    // single groups taken one at a time, as the output head computes a sparse row.
    let (rows, k) = (11, 512);
    let (_, a) = acts(rows, k);
    let isa = Isa::detect();
    let runs = [0..3, 4..5, 6..11];
    for (dtype, format) in ALL {
        let (m, _) = matrix(dtype, format, isa);
        let n = m.rows();
        let mut whole = vec![0f32; rows * n];
        m.matmul(&a, &mut whole).unwrap();
        let mut part = vec![f32::NAN; rows * n];
        unsafe {
            m.matmul_groups_of_rows(&a, 0..m.groups(), &runs, part.as_mut_ptr(), n, 0, false);
            let row = 3..4;
            for g in (0..m.groups()).rev() {
                let rows = std::slice::from_ref(&row);
                m.matmul_groups_of_rows(&a, g..g + 1, rows, part.as_mut_ptr(), n, 0, false);
            }
        }
        for r in 0..rows {
            let (w, p) = (&whole[r * n..(r + 1) * n], &part[r * n..(r + 1) * n]);
            if r == 5 {
                assert!(
                    p.iter().all(|v| v.is_nan()),
                    "{format:?}: row 5 was written"
                );
            } else {
                assert_eq!(w, p, "{format:?} row {r}");
            }
        }
    }
}

#[test]
fn activations_are_quantized_as_ggml_does() {
    let k = 512;
    let x = values(k, 3);
    let mut a = Activations::default();
    a.set(&x, 1, k, &[ActKind::Q8, ActKind::Q8K]).unwrap();
    let t = Tensor::from_vec(x.clone(), (1, k), &Device::Cpu).unwrap();
    // Q8_0: per 32 values an f16 scale and 32 int8.
    let q = QTensor::quantize(&t, GgmlDType::Q8_0).unwrap();
    let bytes = q.data().unwrap();
    for b in 0..k / 32 {
        let blk = &bytes[b * 34..(b + 1) * 34];
        let d = f16::from_le_bytes([blk[0], blk[1]]).to_f32();
        unsafe {
            assert_eq!(a.q8_d.slice(b..b + 1)[0], d, "scale of block {b}");
            let ours: Vec<u8> =
                a.q8.slice(b * 32..(b + 1) * 32)
                    .iter()
                    .map(|&v| v as u8)
                    .collect();
            assert_eq!(&ours[..], &blk[2..34], "values of block {b}");
        }
    }
    // Q8_K: per 256 values an f32 scale, 256 int8 and 16 sums.
    let q = QTensor::quantize(&t, GgmlDType::Q8K).unwrap();
    let bytes = q.data().unwrap();
    for b in 0..k / 256 {
        let blk = &bytes[b * 292..(b + 1) * 292];
        let d = f32::from_le_bytes([blk[0], blk[1], blk[2], blk[3]]);
        unsafe {
            assert_eq!(a.k8_d.slice(b..b + 1)[0], d);
            let ours: Vec<u8> =
                a.k8.slice(b * 256..(b + 1) * 256)
                    .iter()
                    .map(|&v| v as u8)
                    .collect();
            assert_eq!(&ours[..], &blk[4..260]);
            for j in 0..16 {
                let s = i16::from_le_bytes([blk[260 + 2 * j], blk[261 + 2 * j]]) as i32;
                assert_eq!(a.k8_sum16.slice(b * 16 + j..b * 16 + j + 1)[0], s);
            }
        }
    }
}

#[test]
fn bad_shapes_are_errors() {
    assert!(matches!(
        Matrix::new(Format::Q4_0, 4, 40, &[0; 4 * 40 / 32 * 18], Isa::Scalar),
        Err(MatrixError::Width { .. })
    ));
    assert!(matches!(
        Matrix::new(Format::Q8_0, 4, 64, &[0; 10], Isa::Scalar),
        Err(MatrixError::Size { .. })
    ));
    assert!(matches!(
        Matrix::new(Format::Q8_0, 4, 0, &[], Isa::Scalar),
        Err(MatrixError::Width { .. })
    ));
    let m = Matrix::from_f32(2, 2, &[1.0, 2.0, 3.0, 4.0], Isa::Scalar).unwrap();
    assert!(matches!(
        m.with_bias(vec![1.0]),
        Err(MatrixError::Bias { .. })
    ));
}

/// The lane-parallel largest magnitude is the fold of `f32::max` from 0, NaN and signed
/// zeros included, at every length (chunks and remainders).
#[test]
fn abs_max_is_the_fold_of_max() {
    let specials = [0.0, -0.0, f32::NAN, f32::INFINITY, -3.5, 3.5, 1e-30];
    for n in [0, 1, 7, 8, 9, 32, 33, 256] {
        for seed in 0..8 {
            let mut x = values(n, seed);
            for (i, v) in x.iter_mut().enumerate() {
                if (i * 7 + seed) % 5 == 0 {
                    *v = specials[(i + seed) % specials.len()];
                }
            }
            let want = x.iter().fold(0f32, |m, v| m.max(v.abs()));
            assert_eq!(abs_max(&x).to_bits(), want.to_bits(), "n {n}, seed {seed}");
        }
    }
}

/// Where two values of a Q8_K block have the largest magnitude with opposite signs, the
/// first one sets the scale's sign, as in ggml.
#[test]
fn q8k_takes_the_sign_of_the_first_largest_magnitude() {
    for first in [3.0f32, -3.0] {
        let mut x: Vec<f32> = values(256, 9).iter().map(|v| v.clamp(-1.0, 1.0)).collect();
        x[10] = first;
        x[200] = -first;
        let mut a = Activations::default();
        a.set(&x, 1, 256, &[ActKind::Q8K]).unwrap();
        let t = Tensor::from_vec(x.clone(), (1, 256), &Device::Cpu).unwrap();
        let q = QTensor::quantize(&t, GgmlDType::Q8K).unwrap();
        let bytes = q.data().unwrap();
        let d = f32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]);
        unsafe {
            assert_eq!(a.k8_d.slice(0..1)[0], d, "first {first}");
            assert_eq!(a.k8.slice(10..11)[0], -127, "first {first}");
        }
    }
}

/// The vectorized block quantizers give the bits of the value-by-value formulas, halves,
/// NaN, infinities, signed zeros and subnormal scales included.
#[test]
fn fast_block_quantizers_give_the_exact_formulas_bits() {
    let specials = [
        0.0,
        -0.0,
        f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        1e-40,
        -1e-38,
        1e-31,
        0.5,
        -0.5,
        2.5,
        -126.5,
    ];
    for seed in 0..400 {
        // Scales from 1e-36 to 1e4 and blocks of every sign, with specials sprinkled in.
        let scale = 10f32.powi((seed % 41) as i32 - 36);
        let mut x: Vec<f32> = values(256, seed).iter().map(|v| v * scale).collect();
        if seed % 3 == 0 {
            for (i, v) in x.iter_mut().enumerate() {
                if (i * 13 + seed) % 37 == 0 {
                    *v = specials[(i + seed) % specials.len()];
                }
            }
        }
        if seed % 7 == 0 {
            // Values exactly halfway between two quantization steps: with a largest
            // magnitude of 127 · 2^p the step (and its reciprocal) is a power of two.
            let step = 2f32.powi((seed % 20) as i32 - 10);
            x[0] = 127.0 * step;
            for (i, v) in x[..32].iter_mut().enumerate().skip(1) {
                *v = (i as f32 - 16.5) * step;
            }
            x[256 - 32] = -127.0 * step;
            for (i, v) in x[256 - 31..].iter_mut().enumerate() {
                *v = (i as f32 - 15.5) * step;
            }
        }
        for b in 0..8 {
            let xs = &x[b * 32..(b + 1) * 32];
            let (mut fast, mut exact) = ([0i8; 32], [0i8; 32]);
            let (d, s) = quantize_q8(xs, &mut fast);
            let (d2, s2) = quantize_q8_exact(xs, abs_max(xs), &mut exact);
            assert_eq!(
                (d.to_bits(), s, fast),
                (d2.to_bits(), s2, exact),
                "Q8 seed {seed} block {b}"
            );
        }
        let (mut fast, mut exact) = ([0i8; 256], [0i8; 256]);
        let d = quantize_q8k(&x, &mut fast);
        let d2 = quantize_q8k_exact(&x, abs_max(&x), &mut exact);
        assert_eq!(
            (d.to_bits(), fast),
            (d2.to_bits(), exact),
            "Q8K seed {seed}"
        );
    }
}
