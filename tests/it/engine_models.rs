//! The engine on the real models from the model store (pulled on first use): chat answers,
//! determinism, stop tokens, tokenizer round trips, prefix reuse, batching, logits against
//! candle-transformers, and clear errors for bad files.

use candle_core::{Device, Tensor};
use retask::engine::llm::LoadOptions;
use retask::engine::models::{Logits, SeqInput};
use retask::engine::quant::{ActKind, Activations, Format, Isa, Matrix};
use retask::engine::{
    EngineError, GenerateOptions, GenerateRequest, Llm, Message, Prompt, SamplingOptions,
    StopReason, TextGenerator,
};

use crate::support::models::{llm, model_path, GEMMA3, SMOLLM2};

fn smollm2() -> std::sync::MutexGuard<'static, Llm> {
    llm(SMOLLM2)
}

fn gemma3() -> std::sync::MutexGuard<'static, Llm> {
    llm(GEMMA3)
}

fn greedy(max_tokens: usize) -> GenerateOptions {
    GenerateOptions {
        max_tokens,
        sampling: SamplingOptions::greedy(),
        ..GenerateOptions::default()
    }
}

const KITCHEN_TOOLS: &[&str] = &[
    "knife",
    "spoon",
    "spatula",
    "whisk",
    "pan",
    "pot",
    "ladle",
    "grater",
    "peeler",
    "tongs",
    "board",
    "blender",
    "mixer",
    "colander",
    "sieve",
    "fork",
    "oven",
    "skillet",
    "processor",
    "scissors",
    "opener",
    "rolling",
    "mandoline",
    "thermometer",
    "scale",
    "kettle",
    "toaster",
];

#[test]
fn smollm2_names_a_kitchen_tool() {
    let mut llm = smollm2();
    let g = llm
        .generate(&GenerateRequest::chat(
            vec![
                Message::system("You are a helpful assistant. Answer briefly."),
                Message::user("What is a common kitchen tool for cutting bread?"),
            ],
            greedy(30),
        ))
        .unwrap();
    // Whole words only: "pan" inside "panel" or "company" is not an answer.
    let answer = g.text.to_lowercase();
    let words: Vec<&str> = answer
        .split(|c: char| !c.is_alphanumeric())
        .filter(|w| !w.is_empty())
        .collect();
    let named = |tool: &str| {
        let tool: Vec<&str> = tool.split(' ').collect();
        words.windows(tool.len()).any(|w| w == tool.as_slice())
    };
    assert!(
        KITCHEN_TOOLS
            .iter()
            .any(|t| named(t) || named(&format!("{t}s"))),
        "answer: {:?}",
        g.text
    );
}

#[test]
fn smollm2_stops_at_its_end_of_turn_token() {
    let mut llm = smollm2();
    let g = llm
        .generate(&GenerateRequest::chat(
            vec![
                Message::system("Answer briefly."),
                Message::user("Name one kitchen tool."),
            ],
            greedy(96),
        ))
        .unwrap();
    assert_eq!(
        g.stats.stop_reason,
        StopReason::EndOfTurn,
        "answer: {:?}",
        g.text
    );
    assert!(
        !g.text.is_empty() && !g.text.contains("<|im_end|>"),
        "{:?}",
        g.text
    );
    let eot = llm.tokenizer().token_id("<|im_end|>").unwrap();
    assert!(llm.stop_tokens().contains(&eot));
    assert!(
        !g.tokens.contains(&eot),
        "the end-of-turn token is not part of the output"
    );
}

#[test]
fn gemma3_completes_a_sequence() {
    // The wheel holds the base model: test it as a completion model.
    let mut llm = gemma3();
    let g = llm
        .generate(&GenerateRequest {
            prompt: Prompt::Raw("Monday, Tuesday, Wednesday,".into()),
            options: greedy(4),
        })
        .unwrap();
    assert!(g.text.contains("Thursday"), "completion: {:?}", g.text);
}

#[test]
fn gemma3_chat_template_renders_turns_and_generation_stops() {
    let mut llm = gemma3();
    let rendered = llm
        .render_chat(&[Message::system("Be brief."), Message::user("Name a fruit.")])
        .unwrap();
    assert_eq!(
        rendered,
        "<bos><start_of_turn>user\nBe brief.\n\nName a fruit.<end_of_turn>\n<start_of_turn>model\n"
    );
    let tokens = llm
        .prompt_tokens(&Prompt::Chat(vec![Message::user("Hi")]))
        .unwrap();
    let bos = llm.tokenizer().bos.unwrap();
    let sot = llm.tokenizer().token_id("<start_of_turn>").unwrap();
    assert_eq!(
        &tokens[..2],
        &[bos, sot],
        "BOS and the turn marker are single tokens"
    );
    let eot = llm.tokenizer().token_id("<end_of_turn>").unwrap();
    assert!(llm.stop_tokens().contains(&eot));
    let g = llm
        .generate(&GenerateRequest::chat(
            vec![Message::user("Name a fruit.")],
            greedy(32),
        ))
        .unwrap();
    assert!(!g.text.trim().is_empty());
    assert!(!g.text.contains("<end_of_turn>"), "{:?}", g.text);
}

#[test]
fn same_seed_same_output_for_both_models() {
    for llm in [&mut *smollm2(), &mut *gemma3()] {
        let run = |llm: &mut Llm, seed| {
            llm.clear_prefix_cache();
            let options = GenerateOptions {
                max_tokens: 24,
                sampling: SamplingOptions {
                    seed,
                    temperature: 1.0,
                    ..SamplingOptions::default()
                },
                ignore_eos: true,
                ..GenerateOptions::default()
            };
            llm.generate(&GenerateRequest::chat(
                vec![Message::user("Tell me about spoons.")],
                options,
            ))
            .unwrap()
            .tokens
        };
        let a = run(llm, 11);
        let b = run(llm, 11);
        let c = run(llm, 12);
        assert_eq!(a, b, "same seed must give the same tokens");
        assert_ne!(a, c, "a different seed should give different tokens");
    }
}

#[test]
fn stop_strings_end_generation() {
    let mut llm = smollm2();
    let mut options = greedy(64);
    options.stop_strings = vec!["2".into()];
    let g = llm
        .generate(&GenerateRequest {
            prompt: Prompt::Raw("Count: 0, 1,".into()),
            options,
        })
        .unwrap();
    assert_eq!(g.stats.stop_reason, StopReason::StopString, "{:?}", g.text);
    assert!(!g.text.contains('2'), "{:?}", g.text);
}

const ROUND_TRIP_TEXTS: &[&str] = &[
    "Put the pan on the stove, then add 2 tbsp of olive oil.",
    "Crème brûlée, jalapeño, 北京烤鸭, Ελληνικά, emoji 🍳🥄!",
    "  leading spaces\n\n\ttabs\t\tand   runs   of    spaces \n \r\n trailing  ",
    "{\"verb\": \"cut\", \"noun\": \"carrot\"}\n```json\n[1, 2, 3]\n```",
];

#[test]
fn tokenizers_round_trip_and_keep_special_tokens_whole() {
    for llm in [&*smollm2(), &*gemma3()] {
        let tok = llm.tokenizer();
        for text in ROUND_TRIP_TEXTS {
            let ids = tok.encode(text).unwrap();
            assert_eq!(
                &tok.decode(&ids),
                text,
                "{}: round trip",
                llm.info().architecture
            );
        }
    }
    let s = smollm2();
    let tok = s.tokenizer();
    for special in ["<|im_start|>", "<|im_end|>"] {
        let ids = tok.encode(special).unwrap();
        assert_eq!(ids, vec![tok.token_id(special).unwrap()], "{special}");
    }
    assert_eq!(
        tok.encode("<|im_start|>user\nhi<|im_end|>").unwrap()[0],
        tok.token_id("<|im_start|>").unwrap()
    );
    // SmolLM2's pre-tokenizer splits digits one by one.
    assert_eq!(tok.encode("12345").unwrap().len(), 5);
    let g = gemma3();
    let tok = g.tokenizer();
    for special in ["<start_of_turn>", "<end_of_turn>", "<bos>"] {
        let ids = tok.encode(special).unwrap();
        assert_eq!(ids.len(), 1, "{special} -> {ids:?}");
    }
}

fn last_logits(llm: &Llm, tokens: &[u32]) -> Vec<f32> {
    let mut cache = llm.model().new_cache();
    llm.model().forward_one(tokens, &mut cache).unwrap()
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// Mean negative log-likelihood of `tokens[1..]` given the preceding tokens.
fn mean_nll(logits_for_prefix: impl Fn(&[u32]) -> Vec<f32>, tokens: &[u32]) -> f64 {
    let mut total = 0.0;
    for i in 1..tokens.len() {
        let l = logits_for_prefix(&tokens[..i]);
        let max = l.iter().cloned().fold(f32::NEG_INFINITY, f32::max) as f64;
        let z: f64 = l.iter().map(|&x| ((x as f64) - max).exp()).sum();
        total += z.ln() + max - l[tokens[i] as usize] as f64;
    }
    total / (tokens.len() - 1) as f64
}

#[test]
fn prefix_reuse_skips_the_shared_prompt_and_keeps_the_answer() {
    let mut llm = smollm2();
    llm.clear_prefix_cache();
    let system = Message::system("You are a careful household assistant. ".repeat(8));
    let ask = |q: &str| GenerateRequest::chat(vec![system.clone(), Message::user(q)], greedy(12));
    let first = llm.generate(&ask("What is a ladle for?")).unwrap();
    assert_eq!(first.stats.reused_prompt_tokens, 0);
    let second = llm.generate(&ask("What is a whisk for?")).unwrap();
    // Everything up to the user's question is shared: the reused tokens are exactly the
    // common prefix of the two prompts, and only the rest is computed.
    let tokens = |q: &str| llm.prompt_tokens(&ask(q).prompt).unwrap();
    let (a, b) = (
        tokens("What is a ladle for?"),
        tokens("What is a whisk for?"),
    );
    let shared = a.iter().zip(&b).take_while(|(x, y)| x == y).count();
    assert!(shared > 60, "the prompts share only {shared} tokens");
    assert_eq!(second.stats.reused_prompt_tokens, shared);
    assert_eq!(second.stats.prompt_tokens, b.len());
    llm.clear_prefix_cache();
    let fresh = llm.generate(&ask("What is a whisk for?")).unwrap();
    assert_eq!(
        second.tokens, fresh.tokens,
        "a reused prefix must not change the output"
    );
}

#[test]
fn kv_cache_truncate_and_copy_reproduce_fresh_runs() {
    for llm in [&*smollm2(), &*gemma3()] {
        let prefix = llm
            .prompt_tokens(&Prompt::Raw("In the kitchen there is a".into()))
            .unwrap();
        let model = llm.model();
        let mut cache = model.new_cache();
        model.forward_one(&prefix, &mut cache).unwrap();
        let mut copy = cache.try_clone().unwrap();
        let a = model.forward_one(&[7000], &mut cache).unwrap();
        let b = model.forward_one(&[7000], &mut copy).unwrap();
        assert_eq!(a, b);
        // Truncate back to the prefix and take another branch: a fresh full run computes
        // every row the same way, so the logits are identical.
        assert_eq!(cache.truncate(prefix.len()), prefix.len());
        let branch = model.forward_one(&[9000], &mut cache).unwrap();
        let mut full = prefix.clone();
        full.push(9000);
        assert_eq!(
            branch,
            last_logits(llm, &full),
            "{}",
            llm.info().architecture
        );
    }
}

#[test]
fn batched_forward_matches_single_sequences_bit_for_bit() {
    for llm in [&*gemma3(), &*smollm2()] {
        let prompts = [
            "The oven is",
            "Knives belong in the",
            "Wash the vegetables before you",
        ];
        let token_lists: Vec<Vec<u32>> = prompts
            .iter()
            .map(|p| llm.prompt_tokens(&Prompt::Raw((*p).into())).unwrap())
            .collect();
        let mut caches: Vec<_> = token_lists
            .iter()
            .map(|_| llm.model().new_cache())
            .collect();
        let mut inputs: Vec<SeqInput> = token_lists
            .iter()
            .zip(caches.iter_mut())
            .map(|(t, c)| SeqInput::new(t, c))
            .collect();
        let mut batched = Logits::default();
        llm.model().forward(&mut inputs, &mut batched).unwrap();
        for (i, tokens) in token_lists.iter().enumerate() {
            assert_eq!(
                batched.row(i),
                Some(&last_logits(llm, tokens)[..]),
                "sequence {i}"
            );
        }
        // One decode step for all three at once equals one step each.
        let next = [[5000u32], [6000], [7000]];
        let mut copies: Vec<_> = caches.iter().map(|c| c.try_clone().unwrap()).collect();
        let mut inputs: Vec<SeqInput> = next
            .iter()
            .zip(caches.iter_mut())
            .map(|(t, c)| SeqInput::new(t, c))
            .collect();
        llm.model().forward(&mut inputs, &mut batched).unwrap();
        for (i, c) in copies.iter_mut().enumerate() {
            assert_eq!(
                batched.row(i),
                Some(&llm.model().forward_one(&next[i], c).unwrap()[..])
            );
        }
    }
}

#[test]
fn a_forward_pass_without_logits_rows_only_fills_the_cache() {
    let llm = smollm2();
    let tokens = llm
        .prompt_tokens(&Prompt::Raw("Boil the water first".into()))
        .unwrap();
    let mut cache = llm.model().new_cache();
    let mut logits = Logits::default();
    llm.model()
        .forward(
            &mut [SeqInput {
                tokens: &tokens[..3],
                cache: &mut cache,
                logits: false,
                wanted: None,
            }],
            &mut logits,
        )
        .unwrap();
    assert_eq!(logits.rows(), 0);
    assert_eq!(cache.len(), 3);
    let rest = llm.model().forward_one(&tokens[3..], &mut cache).unwrap();
    assert_eq!(
        rest,
        last_logits(&llm, &tokens),
        "a prompt in two chunks equals one pass"
    );
}

/// Rows of one pass that want only some tokens get exactly those logits of the full rows and
/// `-inf` for the rest, beside rows computed in full.
#[test]
fn a_pass_computes_wanted_logits_as_in_full_rows() {
    let llm = smollm2();
    let prompts = ["Boil the water", "Cut the onion into", "Wash the"];
    let tokens: Vec<Vec<u32>> = prompts
        .iter()
        .map(|p| llm.prompt_tokens(&Prompt::Raw((*p).into())).unwrap())
        .collect();
    let vocab = llm.info().vocab_size as u32;
    // Neighbours in one group of 16 rows, a lone id, the last id; and a single token.
    let some = [3, 4, 17, 200, 201, 5000, vocab - 1];
    let one = [42];
    let pass = |wanted: [Option<&[u32]>; 3]| {
        let mut caches: Vec<_> = (0..3).map(|_| llm.model().new_cache()).collect();
        let mut batch: Vec<SeqInput<'_>> = tokens
            .iter()
            .zip(caches.iter_mut())
            .zip(wanted)
            .map(|((t, cache), wanted)| SeqInput {
                tokens: t,
                cache,
                logits: true,
                wanted,
            })
            .collect();
        let mut logits = Logits::default();
        llm.model().forward(&mut batch, &mut logits).unwrap();
        (0..3)
            .map(|i| logits.row(i).unwrap().to_vec())
            .collect::<Vec<_>>()
    };
    let full = pass([None, None, None]);
    let mixed = pass([Some(&some), None, Some(&one)]);
    assert_eq!(mixed[1], full[1], "the full row beside sparse ones");
    for (i, ids) in [(0, &some[..]), (2, &one[..])] {
        for (t, (&m, &f)) in mixed[i].iter().zip(&full[i]).enumerate() {
            if ids.contains(&(t as u32)) {
                assert_eq!(m.to_bits(), f.to_bits(), "row {i}, wanted token {t}");
            } else {
                assert!(
                    m == f32::NEG_INFINITY || m.to_bits() == f.to_bits(),
                    "row {i}, token {t}: {m} is neither -inf nor the full row's {f}"
                );
            }
        }
        let computed = mixed[i].iter().filter(|l| l.is_finite()).count();
        assert!(
            computed < full[i].len() / 4,
            "row {i}: {computed} logits computed"
        );
    }
}

#[test]
fn generate_batch_matches_sequential_generation() {
    let mut llm = smollm2();
    let requests: Vec<GenerateRequest> = ["Name a spice.", "Name a fruit.", "Name a cooking pot."]
        .iter()
        .map(|q| GenerateRequest::chat(vec![Message::user(*q)], greedy(10)))
        .collect();
    llm.clear_prefix_cache();
    let batched = llm.generate_batch(&requests).unwrap();
    for (r, b) in requests.iter().zip(&batched) {
        llm.clear_prefix_cache();
        let single = llm.generate(r).unwrap();
        assert_eq!(single.text, b.text);
    }
}

#[test]
fn prompt_longer_than_the_context_is_a_clear_error() {
    let mut llm = smollm2();
    let ctx = llm.info().context_length;
    let err = llm
        .generate(&GenerateRequest {
            prompt: Prompt::Tokens(vec![100; ctx + 5]),
            options: greedy(4),
        })
        .unwrap_err();
    assert!(matches!(err, EngineError::ContextOverflow { .. }), "{err}");
    assert!(err.to_string().contains("context window"), "{err}");
}

#[test]
fn truncated_and_foreign_files_are_errors_not_panics() {
    let dir = tempfile::tempdir().unwrap();
    let source = std::fs::read(model_path(SMOLLM2)).unwrap();
    let truncated = dir.path().join("truncated.gguf");
    std::fs::write(&truncated, &source[..source.len() / 3]).unwrap();
    let err = Llm::load(&truncated, "t", &LoadOptions::default())
        .err()
        .expect("truncated file must fail");
    assert!(err.to_string().contains("truncated"), "{err}");
    let header_only = dir.path().join("header.gguf");
    std::fs::write(&header_only, &source[..4096]).unwrap();
    assert!(Llm::load(&header_only, "t", &LoadOptions::default()).is_err());
    let garbage = dir.path().join("garbage.gguf");
    std::fs::write(&garbage, b"this is not a model").unwrap();
    let err = Llm::load(&garbage, "t", &LoadOptions::default())
        .err()
        .expect("garbage must fail");
    assert!(err.to_string().contains("garbage.gguf"), "{err}");
}

#[test]
fn unsupported_architecture_names_itself_and_the_supported_ones() {
    use candle_core::quantized::gguf_file::{self, Value};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("mamba.gguf");
    let mut file = std::fs::File::create(&path).unwrap();
    let meta = [("general.architecture", Value::String("mamba".into()))];
    let meta_refs: Vec<(&str, &Value)> = meta.iter().map(|(k, v)| (*k, v)).collect();
    let t = candle_core::quantized::QTensor::quantize(
        &Tensor::zeros((4, 32), candle_core::DType::F32, &Device::Cpu).unwrap(),
        candle_core::quantized::GgmlDType::F32,
    )
    .unwrap();
    gguf_file::write(&mut file, &meta_refs, &[("token_embd.weight", &t)]).unwrap();
    drop(file);
    let mut gguf = retask::engine::gguf::GgufFile::open(&path).unwrap();
    let err = retask::engine::models::load(&mut gguf, &Default::default())
        .err()
        .expect("mamba is not supported");
    let msg = err.to_string();
    assert!(
        msg.contains("mamba") && msg.contains("llama") && msg.contains("gemma3"),
        "{msg}"
    );
}

#[test]
fn our_matrix_products_are_as_accurate_as_candles() {
    // Per matrix (every weight of the first and last block and the embedding): ours and
    // candle's QMatMul against the exact f32 product of the dequantized weights with the
    // unquantized activations. Both quantize the activations (to int8 blocks, as ggml does),
    // so neither is exact; ours must not be worse than candle's by more than float noise.
    use candle_core::Module;
    for id in [SMOLLM2, GEMMA3] {
        let mut gguf = retask::engine::gguf::GgufFile::open(&model_path(id)).unwrap();
        let names: Vec<String> = gguf
            .content()
            .tensor_infos
            .iter()
            .filter(|(n, i)| {
                (n.starts_with("blk.0.")
                    || n.starts_with("blk.17.")
                    || n.as_str() == "token_embd.weight")
                    && i.shape.dims().len() == 2
            })
            .map(|(n, _)| n.clone())
            .collect();
        assert!(names.len() >= 7, "{id}: {names:?}");
        for name in names {
            let qt = gguf.tensor(&name).unwrap();
            let (n, k) = qt.shape().dims2().unwrap();
            let format = Format::from_ggml(qt.dtype()).unwrap();
            let m = 3;
            let x: Vec<f32> = (0..m * k)
                .map(|i| (i * 7919 % 1000) as f32 / 500.0 - 1.0)
                .collect();
            let matrix = Matrix::new(format, n, k, &qt.data().unwrap(), Isa::detect()).unwrap();
            let mut acts = Activations::default();
            acts.set(&x, m, k, &[ActKind::F32, ActKind::Q8, ActKind::Q8K])
                .unwrap();
            let mut ours = vec![0f32; m * n];
            matrix.matmul(&acts, &mut ours).unwrap();
            let w = qt
                .dequantize(&Device::Cpu)
                .unwrap()
                .to_vec2::<f32>()
                .unwrap();
            let theirs = candle_core::quantized::QMatMul::from_qtensor(qt)
                .unwrap()
                .forward(&Tensor::from_vec(x.clone(), (m, k), &Device::Cpu).unwrap())
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            let exact: Vec<f32> = (0..m * n)
                .map(|i| {
                    let (r, j) = (i / n, i % n);
                    (0..k)
                        .map(|c| w[j][c] as f64 * x[r * k + c] as f64)
                        .sum::<f64>() as f32
                })
                .collect();
            let scale = exact.iter().fold(1f32, |a, b| a.max(b.abs()));
            let (e_ours, e_theirs) = (max_abs_diff(&ours, &exact), max_abs_diff(&theirs, &exact));
            assert!(
                e_ours <= e_theirs * 1.5 + 1e-5 * scale,
                "{id} {name} ({format:?}): our error {e_ours} vs candle's {e_theirs} (max |y| {scale})"
            );
        }
    }
}

#[test]
fn quantized_and_dequantized_models_explain_text_equally_well() {
    // End to end, the int8 activations cost little: the likelihood of real text under the
    // quantized forward pass matches the one with every weight in f32 and an f32 KV cache.
    for id in [SMOLLM2, GEMMA3] {
        let llm = llm(id);
        let reference = Llm::load(
            &model_path(id),
            id,
            &LoadOptions {
                dequantize: true,
                ..LoadOptions::default()
            },
        )
        .unwrap();
        let text =
            "Fill the kettle with water, boil it, and pour it over the tea leaves in the pot.";
        let tokens = llm.prompt_tokens(&Prompt::Raw(text.into())).unwrap();
        let ours = mean_nll(|p| last_logits(&llm, p), &tokens);
        let theirs = mean_nll(|p| last_logits(&reference, p), &tokens);
        assert!(
            (ours - theirs).abs() < 0.05,
            "{id}: mean NLL quantized {ours:.4} vs dequantized {theirs:.4}"
        );
    }
}
