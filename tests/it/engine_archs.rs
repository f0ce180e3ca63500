//! Every architecture the engine runs, against llama.cpp, on tiny random-weight models: only
//! Llama and Gemma 3 have real files here, so without these nothing would notice a forward
//! pass that broke Qwen 2's biases, Qwen 3's Q/K norms, Phi-3's fused matrices or a
//! quantized format on small shapes.
//!
//! Each model of `support::tiny_gguf::REFERENCE` is written again into a temporary
//! directory; its sha256 must be the one llama.cpp's answers were recorded from
//! (`tests/fixtures/llama-cpp/tiny-*.json`, by `scripts/llama-cpp-reference.py --tiny`), so
//! the fixture and the code that writes the file cannot drift apart unnoticed. Then, on our
//! forward pass: the tokens of every text equal llama.cpp's, the log-probabilities of
//! llama.cpp's top 10 at every prefix are within a tolerance of its, our top-1 is its top-1
//! wherever its top-2 margin is more than twice that tolerance (so no rounding within the
//! tolerance can flip it), and our greedy continuation of every text is its continuation.

use crate::support::llama_cpp::{self, agreement, argmax, log_softmax, ReferenceFixture};
use crate::support::models::configure_threads;
use crate::support::store::sha256_hex;
use crate::support::tiny_gguf::{Spec, REFERENCE};
use retask::engine::llm::LoadOptions;
use retask::engine::{GenerateOptions, GenerateRequest, Llm, Prompt, SamplingOptions};

/// How far from llama.cpp a model may be: the largest and the mean |Δ log p| over llama.cpp's
/// top 10 at every position, and the top-2 margin (nats) beyond which our top-1 and greedy
/// choice must be its.
struct Tolerance {
    max: f64,
    mean: f64,
    clear: f64,
}

/// Set from measurement (recorded with the fixtures, December 2026, Intel Xeon with AVX-512
/// VNNI, kernels `avx512-vnni`), about 2.5–3x the worst seen.
///
/// f32 weights: both sides compute in f32 but llama.cpp keeps keys/values in f16 and
/// accumulates its (flash) attention in f16, we keep them in f16 and accumulate in f32. Over
/// the five architectures at 64 wide: max 0.0076, mean ≤ 0.0010 at every prefix, decode
/// steps max 0.0076; a 256-wide f32 Llama (tried while choosing these): max 0.0068, decode
/// 0.0115. The clear margin is twice the max, so no difference within the tolerance can
/// flip a top-1 beyond it.
///
/// Quantized weights: both sides quantize the activations to 8 bits, the same way, but the
/// inputs differ by llama.cpp's f16 attention, which flips roundings to the next 8-bit step
/// now and then: 64-wide Q8_0/Q4_0/Q4_1 max 0.092, mean ≤ 0.0174; 256-wide Q4_K/Q6_K max
/// 0.313, mean ≤ 0.056 (a 256-wide Q8_0 Llama: max 0.21, mean 0.042, so the width and the
/// logits' larger spread set it, not the K-quants). Top-1 choices parted at margins up to
/// 0.051 (Q8_0 greedy continuations), so the clear margin is 0.25.
///
/// A broken part moves log-probabilities by whole nats (see the module documentation).
fn tolerance(spec: &Spec) -> Tolerance {
    match (spec.dtype, spec.hidden) {
        (candle_core::quantized::GgmlDType::F32, _) => Tolerance {
            max: 0.03,
            mean: 0.004,
            clear: 0.06,
        },
        (_, h) if h <= 64 => Tolerance {
            max: 0.25,
            mean: 0.045,
            clear: 0.25,
        },
        _ => Tolerance {
            max: 0.8,
            mean: 0.14,
            clear: 0.25,
        },
    }
}

/// The model file written again, checked against the fixture, and loaded.
fn load(spec: &Spec, dir: &std::path::Path) -> (Llm, ReferenceFixture) {
    let file = format!("{}.json", spec.name);
    let fixture = llama_cpp::read_fixture(&file);
    let bytes = spec.build().to_bytes();
    assert_eq!(
        sha256_hex(&bytes),
        fixture.model_sha256,
        "{} no longer writes the file {} was recorded from: if the change is meant, write the \
         files with `cargo run --release --example tiny_gguf -- DIR` and record the fixture \
         again (tests/fixtures/llama-cpp/README.md)",
        spec.name,
        llama_cpp::fixture_path(&file).display()
    );
    let path = dir.join(format!("{}.gguf", spec.name));
    std::fs::write(&path, bytes).unwrap();
    configure_threads();
    let llm = Llm::load(&path, spec.name, &LoadOptions::default())
        .unwrap_or_else(|e| panic!("{} does not load: {e}", spec.name));
    (llm, fixture)
}

fn check(name: &str) {
    let spec = REFERENCE
        .iter()
        .find(|s| s.name == name)
        .expect("a reference model");
    let dir = tempfile::tempdir().unwrap();
    let (mut llm, fixture) = load(spec, dir.path());
    let Tolerance {
        max: tol,
        mean: mean_tol,
        clear,
    } = tolerance(spec);
    for case in &fixture.cases {
        let ours = llm.prompt_tokens(&Prompt::Raw(case.text.clone())).unwrap();
        assert_eq!(
            ours, case.tokens,
            "{name} tokenizes {:?} as llama.cpp does",
            case.text
        );
    }
    // Every prefix from an empty cache: the batched prompt pass.
    let a = agreement(name, &fixture, clear, |prefix| {
        let mut cache = llm.model().new_cache();
        llm.model().forward_one(prefix, &mut cache).unwrap()
    });
    assert!(
        a.max_diff <= tol && a.mean_diff <= mean_tol,
        "{name}: log-probabilities differ from llama.cpp's by up to {:.5} (mean {:.5}), more than {tol} (mean {mean_tol})",
        a.max_diff,
        a.mean_diff
    );
    assert_eq!(
        a.clear_top1_misses, 0,
        "{name}: top-1 differs from llama.cpp's where its top-2 margin exceeds {clear} nats; first (case, position, ours, llama.cpp's, margin): {:?}",
        a.first_clear_miss
    );
    // Greedy continuations: the prompt pass, then one decode step per token on the cache.
    let (mut equal, mut worst) = (0, 0.0f64);
    for case in &fixture.cases {
        let greedy = case
            .greedy
            .as_ref()
            .expect("a tiny fixture has continuations");
        let request = GenerateRequest {
            prompt: Prompt::Tokens(case.tokens.clone()),
            options: GenerateOptions {
                max_tokens: greedy.ids.len(),
                sampling: SamplingOptions::greedy(),
                ..GenerateOptions::default()
            },
        };
        let ours = retask::engine::TextGenerator::generate(&mut llm, &request)
            .unwrap()
            .tokens;
        let stops = llm.stop_tokens();
        let theirs: Vec<u32> = greedy
            .ids
            .iter()
            .copied()
            .filter(|t| !stops.contains(t))
            .collect();
        let ours: Vec<u32> = ours.into_iter().filter(|t| !stops.contains(t)).collect();
        match ours.iter().zip(&theirs).position(|(a, b)| a != b) {
            None if ours.len() == theirs.len() => equal += 1,
            at => {
                let at = at.unwrap_or(ours.len().min(theirs.len()));
                let margin = greedy.next.get(at).map_or(f64::INFINITY, |n| n.margin());
                worst = worst.max(margin);
                assert!(
                    margin <= clear,
                    "{name}: greedy continuation of {:?} differs from llama.cpp's at step {at} \
                     where its top-2 margin is {margin:.4} (> {clear}): ours {ours:?}, theirs {theirs:?}",
                    case.text
                );
            }
        }
    }
    eprintln!(
        "{name}: greedy continuations equal to llama.cpp's: {equal}/{}{}",
        fixture.cases.len(),
        if equal < fixture.cases.len() {
            format!(" (the others part where its top two are within {worst:.4} nats)")
        } else {
            String::new()
        }
    );
    // The decode steps of the continuations, once more position by position: llama.cpp's
    // distribution after each token it picked, from our cache fed one token at a time.
    let mut max_decode = 0.0f64;
    for case in &fixture.cases {
        let greedy = case.greedy.as_ref().unwrap();
        let mut cache = llm.model().new_cache();
        let mut logits = llm.model().forward_one(&case.tokens, &mut cache).unwrap();
        for (k, next) in greedy.next.iter().enumerate() {
            let lp = log_softmax(&logits);
            if next.margin() > clear {
                assert_eq!(argmax(&lp), next.ids[0], "{name}: decode step {k}");
            }
            for (&t, &want) in next.ids.iter().zip(&next.logprobs) {
                max_decode = max_decode.max((lp[t as usize] - want).abs());
            }
            logits = llm
                .model()
                .forward_one(&greedy.ids[k..k + 1], &mut cache)
                .unwrap();
        }
    }
    assert!(
        max_decode <= tol,
        "{name}: decode-step log-probabilities differ from llama.cpp's by up to {max_decode:.5}, more than {tol}"
    );
    eprintln!("{name}: decode steps |Δ log p| max {max_decode:.5}");
}

#[test]
fn every_tiny_fixture_belongs_to_a_reference_model_and_every_model_has_a_test() {
    let dir = llama_cpp::fixture_path("");
    let mut fixtures: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter_map(|f| Some(f.strip_suffix(".json")?.to_owned()))
        .filter(|f| f.starts_with("tiny-"))
        .collect();
    fixtures.sort();
    let mut models: Vec<String> = REFERENCE.iter().map(|s| s.name.to_owned()).collect();
    models.sort();
    assert_eq!(fixtures, models, "fixtures in {}", dir.display());
    let source = include_str!("engine_archs.rs");
    for m in &models {
        assert!(
            source.contains(&format!("check(\"{m}\")")),
            "no test runs {m}"
        );
    }
}

#[test]
fn tiny_llama_matches_llama_cpp() {
    check("tiny-llama");
}

#[test]
fn tiny_qwen2_matches_llama_cpp() {
    check("tiny-qwen2");
}

#[test]
fn tiny_qwen3_matches_llama_cpp() {
    check("tiny-qwen3");
}

#[test]
fn tiny_phi3_matches_llama_cpp() {
    check("tiny-phi3");
}

#[test]
fn tiny_gemma3_matches_llama_cpp() {
    check("tiny-gemma3");
}

#[test]
fn tiny_llama_q8_0_matches_llama_cpp() {
    check("tiny-llama-q8_0");
}

#[test]
fn tiny_llama_q4_0_matches_llama_cpp() {
    check("tiny-llama-q4_0");
}

#[test]
fn tiny_llama_q4_1_matches_llama_cpp() {
    check("tiny-llama-q4_1");
}

#[test]
fn tiny_llama_q4_k_matches_llama_cpp() {
    check("tiny-llama-q4_k");
}

#[test]
fn tiny_llama_q6_k_matches_llama_cpp() {
    check("tiny-llama-q6_k");
}
