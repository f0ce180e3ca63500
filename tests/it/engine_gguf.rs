//! GGUF files the engine should handle or refuse, on tiny models written in the test
//! (`support::tiny_gguf`) and on the real SmolLM2 header: truncated, byte-flipped and
//! malformed files are errors that say what is wrong, never panics; SentencePiece defaults
//! follow llama.cpp when keys are missing; Llama 3.1 RoPE frequency factors and linear
//! scaling change the model as llama.cpp applies them, other scalings are refused.

use crate::support::models::{configure_threads, model_path, SMOLLM2};
use crate::support::tiny_gguf::{self, filled, TinyGguf, HEADS, HEAD_DIM, HIDDEN, VOCAB};
use candle_core::quantized::gguf_file::Value;
use retask::engine::gguf::{read_header, GgufFile};
use retask::engine::kv_cache::KvCache;
use retask::engine::llm::LoadOptions;
use retask::engine::models::{self, Logits};
use retask::engine::quant::{ActKind, Activations, Isa, Matrix, MatrixError};
use retask::engine::tokenizer::Tokenizer;
use retask::engine::{GenerateOptions, GenerateRequest, Llm, Prompt, SamplingOptions};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;

/// What loading (and, if it loads, briefly running) a file came to.
#[derive(Debug)]
enum Outcome {
    Loaded,
    Refused(String),
    Panicked(String),
}

fn greedy(max_tokens: usize) -> GenerateOptions {
    GenerateOptions {
        max_tokens,
        sampling: SamplingOptions::greedy(),
        ..GenerateOptions::default()
    }
}

fn load(bytes: Vec<u8>) -> Result<Llm, String> {
    let gguf = GgufFile::from_bytes(Path::new("tiny.gguf"), bytes).map_err(|e| e.to_string())?;
    Llm::from_gguf(gguf, "tiny", &LoadOptions::default()).map_err(|e| e.to_string())
}

/// Loads `bytes` as a model and, if that works, generates two tokens, catching any panic.
fn try_file(bytes: Vec<u8>) -> Outcome {
    let run = catch_unwind(AssertUnwindSafe(|| {
        let mut llm = load(bytes)?;
        let request = GenerateRequest {
            prompt: Prompt::Tokens(vec![1, 4, 5]),
            options: greedy(2),
        };
        // A file that loads may still hold weights that make no sense; it must not panic.
        let _ = retask::engine::TextGenerator::generate(&mut llm, &request);
        Ok::<(), String>(())
    }));
    match run {
        Ok(Ok(())) => Outcome::Loaded,
        Ok(Err(e)) => Outcome::Refused(e),
        Err(panic) => Outcome::Panicked(
            panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default(),
        ),
    }
}

fn refusal(model: TinyGguf) -> String {
    configure_threads();
    match try_file(model.to_bytes()) {
        Outcome::Refused(e) => e,
        other => panic!("expected an error, got {other:?}"),
    }
}

fn assert_refused(model: TinyGguf, needles: &[&str]) {
    let msg = refusal(model);
    for needle in needles {
        assert!(msg.contains(needle), "{needle:?} not in: {msg}");
    }
}

/// Where tensor data starts in the tiny model's file (everything before is header).
fn data_offset(bytes: &[u8]) -> usize {
    let content = read_header(&mut &bytes[..], bytes.len() as u64).unwrap();
    content.tensor_data_offset as usize
}

/// The byte offset of the type field of tensor `name`'s descriptor (a one-dimensional
/// tensor: name, dimension count, one dimension, then the type).
fn type_field_of_1d_tensor(bytes: &[u8], name: &str) -> usize {
    let needle = name.as_bytes();
    let at = bytes
        .windows(needle.len())
        .rposition(|w| w == needle)
        .expect("tensor name in the header");
    at + needle.len() + 4 + 8
}

#[test]
fn the_tiny_model_loads_and_generates() {
    configure_threads();
    let mut llm = load(TinyGguf::llama().to_bytes()).unwrap();
    let g = retask::engine::TextGenerator::generate(
        &mut llm,
        &GenerateRequest {
            prompt: Prompt::Raw("hello world".into()),
            options: GenerateOptions {
                ignore_eos: true,
                ..greedy(3)
            },
        },
    )
    .unwrap();
    assert_eq!(g.tokens.len(), 3);
    assert_eq!(llm.info().vocab_size, VOCAB.len());
}

#[test]
fn truncated_and_byte_flipped_files_are_errors_never_panics() {
    configure_threads();
    let bytes = TinyGguf::llama().to_bytes();
    let header = data_offset(&bytes);
    // Every cut inside the header and a few hundred through the data; the last 32 bytes
    // can be the final tensor's padding, so a cut there may still load.
    let cuts = (0..header).chain((header..bytes.len()).step_by(bytes.len() / 300));
    for cut in cuts {
        match try_file(bytes[..cut].to_vec()) {
            Outcome::Refused(_) => {}
            Outcome::Loaded if cut + 32 >= bytes.len() => {}
            other => panic!("file cut at byte {cut} of {}: {other:?}", bytes.len()),
        }
    }
    // Every header byte set to 0x00, 0xff and flipped in its top bit; then a sample of the
    // data (weights that become NaN or huge must not panic either).
    let positions = (0..header).chain((header..bytes.len()).step_by(97));
    let mut loaded = 0;
    for at in positions {
        for value in [0x00, 0xff, bytes[at] ^ 0x80] {
            let mut mutated = bytes.clone();
            mutated[at] = value;
            match try_file(mutated) {
                Outcome::Panicked(p) => panic!("byte {at} set to {value:#04x} panicked: {p}"),
                Outcome::Loaded => loaded += 1,
                Outcome::Refused(_) => {}
            }
        }
    }
    // Not everything is refused: changed weights and scores still make a model.
    assert!(loaded > 0);
}

#[test]
fn the_real_smollm2_header_mutated_is_an_error_never_a_panic() {
    let path = model_path(SMOLLM2);
    let mut file = std::fs::File::open(&path).unwrap();
    let len = file.metadata().unwrap().len();
    let content = read_header(&mut std::io::BufReader::new(&mut file), len).unwrap();
    let header_len = content.tensor_data_offset as usize;
    let mut header = vec![0u8; header_len];
    std::io::Read::read_exact(&mut std::fs::File::open(&path).unwrap(), &mut header).unwrap();
    // The header alone: every tensor lies past the end.
    let err = GgufFile::from_bytes(&path, header.clone()).err().unwrap();
    assert!(err.to_string().contains("truncated"), "{err}");
    // The counts and the first key, byte by byte, then positions through the vocabulary.
    let positions = (0..64).chain((64..header_len).step_by(header_len / 60));
    for at in positions {
        for value in [0x00, 0xff, 0x7f] {
            let mut mutated = header.clone();
            mutated[at] = value;
            let len = mutated.len() as u64;
            let parsed = catch_unwind(AssertUnwindSafe(|| {
                read_header(&mut &mutated[..], len).map(|_| ())
            }));
            assert!(parsed.is_ok(), "byte {at} set to {value:#04x} panicked");
        }
    }
}

#[test]
fn malformed_headers_name_what_is_wrong() {
    configure_threads();
    let tiny = TinyGguf::llama;
    assert_refused(
        tiny().set("general.alignment", Value::U32(0)),
        &["general.alignment", "power of two"],
    );
    assert_refused(
        tiny().set("general.alignment", Value::U32(24)),
        &["general.alignment", "power of two"],
    );
    let mut twice = tiny();
    twice
        .metadata
        .push(("llama.block_count".into(), Value::U32(2)));
    assert_refused(twice, &["llama.block_count", "twice"]);

    let bytes = tiny().to_bytes();
    let with = |at: usize, patch: &[u8]| {
        let mut b = bytes.clone();
        b[at..at + patch.len()].copy_from_slice(patch);
        match try_file(b) {
            Outcome::Refused(e) => e,
            other => panic!("patch at {at}: {other:?}"),
        }
    };
    let e = with(8, &u64::MAX.to_le_bytes());
    assert!(e.contains("tensors") && e.contains("tiny.gguf"), "{e}");
    let e = with(16, &(1u64 << 40).to_le_bytes());
    assert!(e.contains("metadata entries"), "{e}");
    let e = with(0, b"FUGG");
    assert!(e.contains("big-endian"), "{e}");
    let e = with(4, &7u32.to_le_bytes());
    assert!(e.contains("version 7"), "{e}");
    let dtype = type_field_of_1d_tensor(&bytes, "output_norm.weight");
    let e = with(dtype, &16u32.to_le_bytes());
    assert!(
        e.contains("output_norm.weight") && e.contains("IQ2_XXS"),
        "{e}"
    );
    let e = with(dtype, &99u32.to_le_bytes());
    assert!(
        e.contains("output_norm.weight") && e.contains("type 99"),
        "{e}"
    );
    // A dimension so large that the element count overflows.
    let e = with(dtype - 8, &u64::MAX.to_le_bytes());
    assert!(e.contains("output_norm.weight"), "{e}");
    // A tensor whose data offset is not aligned.
    let e = with(dtype + 4, &3u64.to_le_bytes());
    assert!(
        e.contains("output_norm.weight") && e.contains("alignment"),
        "{e}"
    );
}

#[test]
fn wrong_shapes_and_hyper_parameters_name_the_tensor_or_key() {
    let tiny = TinyGguf::llama;
    // A vector of the wrong length, a matrix of the wrong width, a missing tensor. (A tensor
    // of no dimensions cannot be written with candle; the byte flips above make some.)
    assert_refused(
        tiny().tensor("output_norm.weight", filled(&[1], 1.0)),
        &["output_norm.weight", "shape"],
    );
    assert_refused(
        tiny().tensor(
            "blk.1.attn_q.weight",
            tiny_gguf::f32_tensor(&[HEADS * HEAD_DIM, HIDDEN + 1], 9),
        ),
        &["blk.1.attn_q.weight", "shape"],
    );
    assert_refused(
        tiny().without_tensor("blk.1.ffn_down.weight"),
        &["blk.1.ffn_down.weight", "missing"],
    );
    assert_refused(
        tiny().tensor(
            "output.weight",
            tiny_gguf::f32_tensor(&[VOCAB.len() + 3, HIDDEN], 9),
        ),
        &["rows", "vocabulary"],
    );
    // More tokens than the embedding has rows.
    let tokens = |n: usize| Value::Array((0..n).map(|i| Value::String(format!("t{i}"))).collect());
    let mut big_vocab = tiny()
        .set("tokenizer.ggml.tokens", tokens(VOCAB.len() + 5))
        .set(
            "tokenizer.ggml.scores",
            Value::Array(vec![Value::F32(0.0); VOCAB.len() + 5]),
        );
    big_vocab = big_vocab.without("tokenizer.ggml.token_type");
    assert_refused(big_vocab, &["tokenizer.ggml.tokens", "rows"]);
    assert_refused(
        tiny().set("llama.attention.head_count", Value::U32(0)),
        &["llama.embedding_length"],
    );
    assert_refused(
        tiny().set("llama.embedding_length", Value::U64(u64::MAX)),
        &["llama.embedding_length"],
    );
    assert_refused(
        tiny().set("llama.block_count", Value::U32(5000)),
        &["llama.block_count"],
    );
    assert_refused(
        tiny().set("llama.block_count", Value::U32(3)),
        &["blk.2.", "missing"],
    );
    assert_refused(
        tiny().set("llama.context_length", Value::U32(0)),
        &["llama.context_length"],
    );
    assert_refused(
        tiny().set("llama.attention.head_count_kv", Value::String("one".into())),
        &["llama.attention.head_count_kv", "integer"],
    );
    assert_refused(
        tiny().set("tokenizer.ggml.tokens", Value::U32(3)),
        &["tokenizer.ggml.tokens", "array"],
    );
}

#[test]
fn sentencepiece_defaults_follow_llama_cpp_when_keys_are_missing() {
    // llama.cpp (llama-vocab.cpp): a "llama" vocabulary adds BOS and a space prefix unless
    // the file says otherwise, and has <unk>, <s>, </s> at 0, 1, 2.
    let id = |piece: &str| VOCAB.iter().position(|v| v.0 == piece).unwrap() as u32;
    let tokenizer = |model: TinyGguf| {
        let gguf = GgufFile::from_bytes(Path::new("tiny.gguf"), model.to_bytes()).unwrap();
        Tokenizer::from_gguf(&gguf, None).unwrap()
    };
    let defaults = tokenizer(TinyGguf::llama());
    assert!(defaults.add_bos);
    assert_eq!((defaults.bos, defaults.eos), (Some(1), Some(2)));
    assert_eq!(defaults.encode("hello").unwrap(), [id("▁hello")]);
    assert_eq!(
        defaults.encode("hello world").unwrap(),
        [id("▁hello"), id("▁wor"), id("ld")]
    );
    let explicit = tokenizer(
        TinyGguf::llama()
            .set("tokenizer.ggml.add_space_prefix", Value::Bool(false))
            .set("tokenizer.ggml.add_bos_token", Value::Bool(false)),
    );
    assert!(!explicit.add_bos);
    let ids = explicit.encode("hello").unwrap();
    assert_ne!(ids[0], id("▁hello"));
    assert!(
        ids.iter().all(|&t| !VOCAB[t as usize].0.starts_with('▁')),
        "{ids:?}"
    );
    // An id outside the vocabulary falls back to the default, as in llama.cpp.
    let out_of_range =
        tokenizer(TinyGguf::llama().set("tokenizer.ggml.bos_token_id", Value::U32(1_000_000)));
    assert_eq!(out_of_range.bos, Some(1));

    // The whole model: a raw prompt starts with BOS and the space-prefixed word.
    configure_threads();
    let llm = load(TinyGguf::llama().to_bytes()).unwrap();
    assert_eq!(
        llm.prompt_tokens(&Prompt::Raw("hello".into())).unwrap(),
        [1, id("▁hello")]
    );
}

#[test]
fn byte_level_bpe_adds_bos_by_default_only_for_llama3_style_vocabularies() {
    let pieces = ["h", "e", "l", "o", "he", "ll", "hell", "hello"];
    let merges = ["h e", "l l", "he ll", "hell o"];
    let bpe = |pre: &str| {
        let model = TinyGguf::llama()
            .set("tokenizer.ggml.model", Value::String("gpt2".into()))
            .set("tokenizer.ggml.pre", Value::String(pre.into()))
            .set(
                "tokenizer.ggml.tokens",
                Value::Array(
                    pieces
                        .iter()
                        .map(|p| Value::String(p.to_string()))
                        .collect(),
                ),
            )
            .set(
                "tokenizer.ggml.merges",
                Value::Array(
                    merges
                        .iter()
                        .map(|m| Value::String(m.to_string()))
                        .collect(),
                ),
            )
            .set("tokenizer.ggml.bos_token_id", Value::U32(0))
            .without("tokenizer.ggml.scores")
            .without("tokenizer.ggml.token_type");
        let gguf = GgufFile::from_bytes(Path::new("tiny.gguf"), model.to_bytes()).unwrap();
        Tokenizer::from_gguf(&gguf, None).unwrap()
    };
    let llama3 = bpe("llama-bpe");
    assert!(llama3.add_bos);
    assert_eq!(llama3.encode("hello").unwrap(), [7]);
    assert!(!bpe("smollm").add_bos);
    assert!(!bpe("qwen2").add_bos);
}

/// The logits of the last of a few tokens on a fresh cache.
fn logits(model: TinyGguf) -> Result<Vec<f32>, String> {
    configure_threads();
    let mut gguf = GgufFile::from_bytes(Path::new("tiny.gguf"), model.to_bytes())
        .map_err(|e| e.to_string())?;
    let model = models::load(&mut gguf, &Default::default()).map_err(|e| e.to_string())?;
    let mut cache = model.new_cache();
    model
        .forward_one(&[1, 4, 5, 6, 7, 12], &mut cache)
        .map_err(|e| e.to_string())
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn llama3_rope_frequency_factors_and_linear_scaling_are_applied_others_refused() {
    let pairs = HEAD_DIM / 2;
    let plain = logits(TinyGguf::llama()).unwrap();
    let factors = |f: f32| TinyGguf::llama().tensor("rope_freqs.weight", filled(&[pairs], f));
    // Factors of 1 change nothing; factors of 4 slow every rotation four times, which is
    // what linear scaling by 4 does.
    assert_eq!(logits(factors(1.0)).unwrap(), plain);
    let slowed = logits(factors(4.0)).unwrap();
    assert!(
        max_abs_diff(&slowed, &plain) > 1e-4,
        "rope_freqs.weight ignored"
    );
    let linear = logits(
        TinyGguf::llama()
            .set("llama.rope.scaling.type", Value::String("linear".into()))
            .set("llama.rope.scaling.factor", Value::F32(4.0)),
    )
    .unwrap();
    assert_eq!(linear, slowed);
    // One factor per rotated pair, each positive; other scaling types are refused.
    let e = logits(TinyGguf::llama().tensor("rope_freqs.weight", filled(&[pairs + 1], 1.0)))
        .unwrap_err();
    assert!(
        e.contains("rope_freqs.weight") && e.contains("shape"),
        "{e}"
    );
    let e = logits(factors(0.0)).unwrap_err();
    assert!(e.contains("rope_freqs.weight"), "{e}");
    let e = logits(TinyGguf::llama().set("llama.rope.scaling.type", Value::String("yarn".into())))
        .unwrap_err();
    assert!(
        e.contains("llama.rope.scaling.type") && e.contains("yarn"),
        "{e}"
    );
    let e = logits(TinyGguf::llama().set("llama.rope.scaling.type", Value::U32(1))).unwrap_err();
    assert!(
        e.contains("llama.rope.scaling.type") && e.contains("string"),
        "{e}"
    );
}

#[test]
fn public_api_misuse_is_an_error_not_a_panic() {
    let isa = Isa::detect();
    let m = Matrix::from_f32(16, 32, &vec![0.5; 16 * 32], isa).unwrap();
    let mut acts = Activations::default();
    assert!(matches!(
        acts.set(&[1.0; 10], 2, 8, &[ActKind::F32]),
        Err(MatrixError::Values { .. })
    ));
    acts.set(&[1.0; 16], 2, 8, &[ActKind::F32]).unwrap();
    let mut out = vec![0.0; 32];
    assert!(matches!(
        m.matmul(&acts, &mut out),
        Err(MatrixError::InputWidth { cols: 32, got: 8 })
    ));
    acts.set(&[1.0; 64], 2, 32, &[ActKind::Q8]).unwrap();
    assert!(matches!(
        m.matmul(&acts, &mut out),
        Err(MatrixError::InputKind { .. })
    ));
    acts.set(&[1.0; 64], 2, 32, &[ActKind::F32]).unwrap();
    assert!(matches!(
        m.matmul(&acts, &mut out[..31]),
        Err(MatrixError::OutputSize { want: 32, got: 31 })
    ));
    m.matmul(&acts, &mut out).unwrap();
    assert!(out.iter().all(|&v| (v - 16.0).abs() < 1e-5), "{out:?}");
    let mut row = vec![0.0; 32];
    assert!(m.dequantize_row(16, &mut row).is_err());
    assert!(m.dequantize_row(0, &mut row[..5]).is_err());
    assert!(Logits::default().row(0).is_none());
    assert_eq!(KvCache::new(2, 1, 16, 64).slots(7), 0);
}
