//! Our forward pass against candle-transformers' on the same tokens.
//!
//! Compared with weights dequantized to f32 on both sides (`CANDLE_DEQUANTIZE_ALL`, read by
//! candle whenever a matrix is created, so the test re-runs itself in a child process with the
//! variable set rather than changing the environment of the shared test process). With quantized
//! weights both sides quantize activations to int8, and the last-bit differences of a
//! different (equally valid) summation order flip an activation across a rounding boundary
//! now and then, which moves logits by up to ~1; with f32 weights the model is a smooth
//! function and the comparison is meaningful to 1e-4.

use candle_core::{Device, Tensor};
use retask::engine::llm::LoadOptions;
use retask::engine::{Llm, Prompt};
use retask::store::Store;

const SMOLLM2: &str = "smollm2-135m-instruct";

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// candle-transformers' quantized llama over the GGUF file at `path`.
fn candle_llama(
    path: &std::path::Path,
) -> candle_transformers::models::quantized_llama::ModelWeights {
    let mut file = std::fs::File::open(path).unwrap();
    let content = candle_core::quantized::gguf_file::Content::read(&mut file).unwrap();
    candle_transformers::models::quantized_llama::ModelWeights::from_gguf(
        content,
        &mut file,
        &Device::Cpu,
    )
    .unwrap()
}

#[test]
fn smollm2_logits_match_candle_transformers_prefill_and_decode() {
    if std::env::var_os("CANDLE_DEQUANTIZE_ALL").is_none() {
        let (_, module) = module_path!()
            .split_once("::")
            .expect("a module of the test crate");
        let name = format!("{module}::smollm2_logits_match_candle_transformers_prefill_and_decode");
        let status = std::process::Command::new(std::env::current_exe().unwrap())
            .args(["--exact", &name, "--test-threads=1", "--nocapture"])
            .env("CANDLE_DEQUANTIZE_ALL", "1")
            .status()
            .unwrap();
        assert!(
            status.success(),
            "the f32 comparison failed in its child process ({status})"
        );
        return;
    }
    crate::support::models::configure_threads();
    let path = Store::open_default().unwrap().ensure(SMOLLM2).unwrap().path;
    let options = LoadOptions {
        dequantize: true,
        ..LoadOptions::default()
    };
    let llm = Llm::load(&path, SMOLLM2, &options).unwrap();
    let mut reference = candle_llama(&path);
    let tokens = llm
        .prompt_tokens(&Prompt::Raw(
            "Slice the onion, then fry it in butter until".into(),
        ))
        .unwrap();
    let theirs =
        |m: &mut candle_transformers::models::quantized_llama::ModelWeights, t: &[u32], pos| {
            m.forward(
                &Tensor::new(t, &Device::Cpu).unwrap().unsqueeze(0).unwrap(),
                pos,
            )
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
        };
    let mut cache = llm.model().new_cache();
    let ours = llm.model().forward_one(&tokens, &mut cache).unwrap();
    let diff = max_abs_diff(&ours, &theirs(&mut reference, &tokens, 0));
    assert!(diff <= 1e-4, "prefill logits differ by {diff}");
    // Decode steps on top of our cache vs candle-transformers' own.
    for (pos, t) in (tokens.len()..).zip([1000u32, 2000, 3000]) {
        let ours = llm.model().forward_one(&[t], &mut cache).unwrap();
        let diff = max_abs_diff(&ours, &theirs(&mut reference, &[t], pos));
        assert!(
            diff <= 1e-4,
            "decode logits at position {pos} differ by {diff}"
        );
    }
}

/// One text of a llama.cpp fixture: its tokens (BOS first) and, for every prefix, the top-10
/// next tokens with their log-probabilities.
#[derive(serde::Deserialize)]
struct ReferenceCase {
    text: String,
    tokens: Vec<u32>,
    next: Vec<ReferenceNext>,
}

#[derive(serde::Deserialize)]
struct ReferenceNext {
    ids: Vec<u32>,
    logprobs: Vec<f64>,
}

#[derive(serde::Deserialize)]
struct ReferenceFixture {
    model_sha256: String,
    cases: Vec<ReferenceCase>,
}

fn log_softmax(logits: &[f32]) -> Vec<f64> {
    let max = logits.iter().cloned().fold(f32::NEG_INFINITY, f32::max) as f64;
    let z: f64 = logits.iter().map(|&x| (x as f64 - max).exp()).sum();
    let log_z = z.ln() + max;
    logits.iter().map(|&x| x as f64 - log_z).collect()
}

/// How our next-token distributions differ from llama.cpp's over a fixture.
struct Agreement {
    positions: usize,
    /// Positions whose most likely token is llama.cpp's most likely token.
    same_top1: usize,
    /// Positions where they differ although llama.cpp's first two are more than 0.1 nats apart
    /// (a clear preference, not a near tie that rounding may flip).
    clear_top1_misses: usize,
    /// Over llama.cpp's top 10 at every position: largest and mean absolute log-probability
    /// difference.
    max_diff: f64,
    mean_diff: f64,
}

fn read_fixture(id: &str, file: &str) -> ReferenceFixture {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/llama-cpp")
        .join(file);
    let fixture: ReferenceFixture =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(
        retask::eval::sha256_file(&crate::support::models::model_path(id)).unwrap(),
        fixture.model_sha256,
        "{} was made from another file than the store's {id}",
        path.display()
    );
    fixture
}

/// How the next-token distributions of `logits` (the last position's logits for a prefix)
/// agree with llama.cpp's over the fixture.
fn agreement(
    name: &str,
    fixture: &ReferenceFixture,
    mut logits: impl FnMut(&[u32]) -> Vec<f32>,
) -> Agreement {
    let mut a = Agreement {
        positions: 0,
        same_top1: 0,
        clear_top1_misses: 0,
        max_diff: 0.0,
        mean_diff: 0.0,
    };
    let mut diffs = 0usize;
    for case in &fixture.cases {
        for (k, next) in case.next.iter().enumerate() {
            let lp = log_softmax(&logits(&case.tokens[..k + 1]));
            let top = (0..lp.len())
                .max_by(|&i, &j| lp[i].total_cmp(&lp[j]))
                .unwrap() as u32;
            a.positions += 1;
            if top == next.ids[0] {
                a.same_top1 += 1;
            } else if next.logprobs[0] - next.logprobs[1] > 0.1 {
                a.clear_top1_misses += 1;
            }
            for (&t, &want) in next.ids.iter().zip(&next.logprobs) {
                let d = (lp[t as usize] - want).abs();
                a.max_diff = a.max_diff.max(d);
                a.mean_diff += d;
                diffs += 1;
            }
        }
    }
    a.mean_diff /= diffs as f64;
    eprintln!(
        "{name} vs llama.cpp: top-1 {}/{} (clear misses {}), |Δ log p| over the top 10: mean {:.4}, max {:.4}",
        a.same_top1, a.positions, a.clear_top1_misses, a.mean_diff, a.max_diff
    );
    a
}

/// Ours, on the store's quantized weights; our tokenizer must also agree with llama.cpp's.
fn our_agreement(id: &str, fixture: &ReferenceFixture) -> Agreement {
    let llm = crate::support::models::llm(id);
    for case in &fixture.cases {
        let ours = llm.prompt_tokens(&Prompt::Raw(case.text.clone())).unwrap();
        assert_eq!(
            ours, case.tokens,
            "{id} tokenizes {:?} as llama.cpp does",
            case.text
        );
    }
    agreement(id, fixture, |prefix| {
        let mut cache = llm.model().new_cache();
        llm.model().forward_one(prefix, &mut cache).unwrap()
    })
}

// Both sides run the same quantized weights, and both quantize activations to 8 bits for the
// integer dot products, in different orders and blockings, so the distributions agree closely
// but not to the last bit: on SmolLM2, candle-transformers' (correct) quantized llama is off
// llama.cpp by 0.09 nats on average (max 0.6, 2 of 52 clear top-1 preferences flipped). A wrong
// activation, norm, RoPE or scale moves them by whole nats: candle-transformers' Gemma 3, which
// gates its MLP with SiLU instead of tanh-GELU, is off by 1.6 on average (max 8.4, 21 of 53
// clear top-1 preferences flipped).

#[test]
fn smollm2_matches_llama_cpp_as_closely_as_candle_transformers_quantized_llama() {
    let fixture = read_fixture(SMOLLM2, "smollm2-135m-instruct.json");
    let ours = our_agreement(SMOLLM2, &fixture);
    let path = crate::support::models::model_path(SMOLLM2);
    let mut candle = candle_llama(&path);
    let theirs = agreement("candle-transformers quantized_llama", &fixture, |prefix| {
        let t = Tensor::new(prefix, &Device::Cpu)
            .unwrap()
            .unsqueeze(0)
            .unwrap();
        candle
            .forward(&t, 0)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap()
    });
    assert!(
        ours.mean_diff <= 1.25 * theirs.mean_diff,
        "ours {:.4} vs candle-transformers {:.4}",
        ours.mean_diff,
        theirs.mean_diff
    );
    assert!(ours.same_top1 + 2 >= theirs.same_top1);
    assert!(ours.clear_top1_misses <= theirs.clear_top1_misses + 2);
    assert!(ours.mean_diff < 0.15 && ours.max_diff < 1.0);
}

#[test]
fn gemma3_next_token_distributions_match_llama_cpp() {
    // llama.cpp is the reference for Gemma 3 (tanh-GELU MLP, sliding-window layers, the
    // embedding scale); candle-transformers 0.11's port cannot be one (see above).
    let fixture = read_fixture(crate::support::models::GEMMA3, "gemma3-270m.json");
    let ours = our_agreement(crate::support::models::GEMMA3, &fixture);
    assert!(
        ours.same_top1 * 10 >= ours.positions * 9,
        "top-1 {}/{}",
        ours.same_top1,
        ours.positions
    );
    assert!(
        ours.clear_top1_misses <= 3,
        "{} clear misses",
        ours.clear_top1_misses
    );
    assert!(
        ours.mean_diff < 0.15,
        "mean |Δ log p| {:.4}",
        ours.mean_diff
    );
    assert!(ours.max_diff < 1.0, "max |Δ log p| {:.4}", ours.max_diff);
}
