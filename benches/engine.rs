//! Engine benchmarks (`cargo bench --bench engine`).
//!
//! 1. End to end, per GGUF model at 1 and 2 threads: prompt processing of a 300-token prompt
//!    and decoding of 128 tokens, via `retask bench` (one process per thread count, since the
//!    thread pools are sized once per process; set LLAMA_BENCH to compare with llama.cpp).
//! 2. Internals on one thread: our matrix kernels vs candle's QMatMul on the same matrices
//!    (decode m=1, batched decode m=8, prompt m=64), the sampler over each vocabulary.
//! 3. Activation quantization on one thread (`Activations::set`): the Q8 and Q8K forms every
//!    product's input is converted to, at the widths of both models' hidden and FFN rows.

use candle_core::quantized::{GgmlDType, QMatMul, QTensor};
use candle_core::{Device, Module, Tensor};
use retask::engine::quant::{Activations, Format, Isa, Matrix};
use retask::engine::sampler::{Sampler, SamplingOptions};
use std::time::Instant;

/// The formats [`kernels`] times: candle's block type and ours, named by `Format`'s `Debug`.
const KERNEL_FORMATS: [(GgmlDType, Format); 7] = [
    (GgmlDType::Q4_0, Format::Q4_0),
    (GgmlDType::Q4_1, Format::Q4_1),
    (GgmlDType::Q5_0, Format::Q5_0),
    (GgmlDType::Q8_0, Format::Q8_0),
    (GgmlDType::Q4K, Format::Q4K),
    (GgmlDType::Q6K, Format::Q6K),
    (GgmlDType::F16, Format::F16),
];

fn time_us(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    let started = Instant::now();
    for _ in 0..reps {
        f();
    }
    started.elapsed().as_secs_f64() * 1e6 / reps as f64
}

/// `formats`: the formats to time (all when empty), e.g. `cargo bench --bench engine --
/// kernels q4_1`.
fn kernels(formats: &[String]) {
    // candle sizes its pool from RAYON_NUM_THREADS when it first multiplies. Without this its
    // column ran on every core while ours ran on one (until 2026-12-18 this table compared
    // candle at two threads with our kernels at one).
    std::env::set_var("RAYON_NUM_THREADS", "1");
    println!(
        "\n## Matrix kernels ({}) vs candle QMatMul, one thread, 1536 x 768 weights",
        Isa::detect().name()
    );
    println!(
        "{:<6} {:>4} {:>12} {:>12} {:>8}",
        "format", "m", "ours µs", "candle µs", "speedup"
    );
    let (n, k) = (1536, 768);
    let w: Vec<f32> = (0..n * k)
        .map(|i| ((i * 7919 % 2003) as f32 / 1001.0) - 1.0)
        .collect();
    let wt = Tensor::from_vec(w, (n, k), &Device::Cpu).unwrap();
    for (dtype, format) in KERNEL_FORMATS {
        let name = format!("{format:?}");
        if !formats.is_empty() && !formats.iter().any(|f| f.eq_ignore_ascii_case(&name)) {
            continue;
        }
        let q = QTensor::quantize(&wt, dtype).unwrap();
        let ours = Matrix::new(format, n, k, &q.data().unwrap(), Isa::detect()).unwrap();
        let theirs = QMatMul::from_qtensor(q).unwrap();
        for m in [1usize, 8, 64] {
            let x: Vec<f32> = (0..m * k)
                .map(|i| ((i * 31 % 97) as f32 / 48.0) - 1.0)
                .collect();
            let xt = Tensor::from_vec(x.clone(), (m, k), &Device::Cpu).unwrap();
            let reps = if m == 1 { 400 } else { 20 };
            let mut xq = Activations::default();
            let mut out = vec![0f32; m * n];
            let t_ours = time_us(reps, || {
                xq.set(&x, m, k, &[format.act_kind()]).unwrap();
                ours.matmul(&xq, &mut out).unwrap();
            });
            let t_candle = time_us(reps, || {
                let _ = theirs.forward(&xt).unwrap();
            });
            println!(
                "{:<6} {:>4} {:>12.1} {:>12.1} {:>7.2}x",
                name,
                m,
                t_ours,
                t_candle,
                t_candle / t_ours
            );
        }
    }
}

fn activations() {
    use retask::engine::quant::ActKind;
    println!("\n## Activation quantization (µs per call, one thread)");
    println!("{:<5} {:>4} {:>6} {:>10}", "form", "m", "cols", "µs");
    for (name, kind) in [("Q8", ActKind::Q8), ("Q8K", ActKind::Q8K)] {
        // 576 / 1536: SmolLM2's hidden and FFN widths; 640 / 2048: Gemma 3's. Q8K needs
        // 256-wide rows, so 576 and 640 have no Q8K form.
        for cols in [576usize, 1536, 640, 2048] {
            if kind == ActKind::Q8K && !cols.is_multiple_of(256) {
                continue;
            }
            for m in [1usize, 8, 64] {
                let x: Vec<f32> = (0..m * cols)
                    .map(|i| ((i * 7919 % 2003) as f32 / 1001.0) - 1.0)
                    .collect();
                let mut a = Activations::default();
                let reps = 20_000 / m;
                let us = time_us(reps, || {
                    a.set(&x, m, cols, &[kind]).unwrap();
                    std::hint::black_box(&a);
                });
                println!("{name:<5} {m:>4} {cols:>6} {us:>10.2}");
            }
        }
    }
}

fn sampler() {
    println!("\n## Sampler (µs per token)");
    for vocab in [49_152usize, 262_144] {
        let logits: Vec<f32> = (0..vocab)
            .map(|i| ((i * 7919 % 10007) as f32) / 1000.0)
            .collect();
        for (name, options) in [
            ("greedy", SamplingOptions::greedy()),
            ("top-k 40 + top-p 0.95", SamplingOptions::default()),
            (
                "top-p 0.9 only",
                SamplingOptions {
                    top_k: 0,
                    top_p: 0.9,
                    ..SamplingOptions::default()
                },
            ),
        ] {
            let mut s = Sampler::new(options);
            let us = time_us(200, || {
                std::hint::black_box(s.sample(&logits));
            });
            println!("vocab {vocab:>7}  {name:<24} {us:>8.1}");
        }
        // The baseline of greedy's two-pass argmax, in the same run: one `>` scan.
        let scan = |logits: &[f32]| {
            let (mut best, mut best_val) = (0, f32::NEG_INFINITY);
            for (i, &l) in logits.iter().enumerate() {
                if l > best_val {
                    (best, best_val) = (i, l);
                }
            }
            best
        };
        let us = time_us(200, || {
            std::hint::black_box(scan(std::hint::black_box(&logits)));
        });
        println!(
            "vocab {vocab:>7}  {:<24} {us:>8.1}",
            "greedy, one scan (before)"
        );
        // Greedy's worst case: the largest logit last, so its second pass reads them all.
        let mut last = logits.clone();
        last[vocab - 1] = 1e6;
        let mut s = Sampler::new(SamplingOptions::greedy());
        let us = time_us(200, || {
            std::hint::black_box(s.sample(&last));
        });
        println!("vocab {vocab:>7}  {:<24} {us:>8.1}", "greedy, largest last");
        let us = time_us(200, || {
            std::hint::black_box(scan(std::hint::black_box(&last)));
        });
        println!("vocab {vocab:>7}  {:<24} {us:>8.1}", "  one scan (before)");
    }
}

/// `rayon_threads`: RAYON_NUM_THREADS as the bench was started with ([`kernels`] overrides it
/// for candle), passed on unchanged to the `retask bench` child.
fn end_to_end(rayon_threads: Option<std::ffi::OsString>) {
    println!("\n## End to end (retask bench: pp300 and tg128, 3 repetitions)");
    let mut command = std::process::Command::new(env!("CARGO_BIN_EXE_retask"));
    match rayon_threads {
        Some(v) => command.env("RAYON_NUM_THREADS", v),
        None => command.env_remove("RAYON_NUM_THREADS"),
    };
    let status = command
        .args([
            "bench",
            "--model",
            "smollm2-135m-instruct,gemma3-270m",
            "--threads",
            "1,2",
        ])
        .status()
        .expect("run retask bench");
    assert!(status.success(), "retask bench failed");
}

fn main() {
    // `cargo bench` passes `--bench`; any other argument selects sections by name, and a
    // format name (`q4k`) times that format's kernels only.
    let rayon_threads = std::env::var_os("RAYON_NUM_THREADS");
    let wanted: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    let run = |name: &str| wanted.is_empty() || wanted.iter().any(|w| name.contains(w.as_str()));
    let formats: Vec<String> = wanted
        .iter()
        .filter(|w| {
            KERNEL_FORMATS
                .iter()
                .any(|(_, f)| format!("{f:?}").eq_ignore_ascii_case(w))
        })
        .cloned()
        .collect();
    if run("kernels") || !formats.is_empty() {
        kernels(&formats);
    }
    if run("activations") {
        activations();
    }
    if run("sampler") {
        sampler();
    }
    if run("end_to_end") {
        end_to_end(rayon_threads);
    }
}
