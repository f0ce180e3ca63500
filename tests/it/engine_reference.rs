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

use crate::support::llama_cpp::{self, agreement, Agreement, ReferenceFixture};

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

/// llama.cpp's fixture for the store's model `id`, checked to be made from the same file.
fn read_fixture(id: &str, file: &str) -> ReferenceFixture {
    let fixture = llama_cpp::read_fixture(file);
    assert_eq!(
        retask::eval::sha256_file(&crate::support::models::model_path(id)).unwrap(),
        fixture.model_sha256,
        "{} was made from another file than the store's {id}",
        llama_cpp::fixture_path(file).display()
    );
    fixture
}

/// A top-1 miss is clear where llama.cpp's first two are more than 0.1 nats apart.
const CLEAR_MARGIN: f64 = 0.1;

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
    agreement(id, fixture, CLEAR_MARGIN, |prefix| {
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
    let theirs = agreement(
        "candle-transformers quantized_llama",
        &fixture,
        CLEAR_MARGIN,
        |prefix| {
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
        },
    );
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
