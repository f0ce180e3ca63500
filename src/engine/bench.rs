//! Speed measurements in the manner of llama.cpp's `llama-bench`: prompt processing of an
//! N-token prompt (`pp`) and generation of M tokens from an empty context (`tg`), repeated, as
//! mean and standard deviation of tokens per second; with a depth D (`llama-bench -d D`), both
//! after D tokens already in the KV cache, as a long prompt leaves it (the evaluation's
//! prompts are 1,200–1,900 tokens, where attention reads more bytes than the weights). Optionally the same generation under a
//! JSON-Schema constraint, with the time spent in the mask per token.

use super::error::Result;
use super::llm::{GenerateOptions, GenerateRequest, Llm, Prompt};
use super::sampler::SamplingOptions;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// What to measure.
#[derive(Debug, Clone)]
pub struct BenchConfig {
    pub prompt_tokens: usize,
    /// Tokens in the KV cache before the pp and tg tests (untimed), as `llama-bench -d`.
    pub depth: usize,
    pub gen_tokens: usize,
    pub repetitions: usize,
    /// Also measure generation under this schema (with a chat prompt asking for JSON).
    pub json_schema: Option<serde_json::Value>,
    /// Also measure batched decoding at these batch sizes, as `llama-batched-bench -npp
    /// prompt_tokens -ntg gen_tokens -npl B` does: B independent sequences, each with its own
    /// prompt, decoded together (one forward pass per step for all).
    pub batch_sizes: Vec<usize>,
}

impl Default for BenchConfig {
    fn default() -> Self {
        BenchConfig {
            prompt_tokens: 300,
            depth: 0,
            gen_tokens: 128,
            repetitions: 3,
            json_schema: None,
            batch_sizes: Vec::new(),
        }
    }
}

/// Mean and sample standard deviation.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct MeanSd {
    pub mean: f64,
    pub sd: f64,
}

impl MeanSd {
    pub fn of(xs: &[f64]) -> MeanSd {
        let n = xs.len().max(1) as f64;
        let mean = xs.iter().sum::<f64>() / n;
        let var = if xs.len() > 1 {
            xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)
        } else {
            0.0
        };
        MeanSd {
            mean,
            sd: var.sqrt(),
        }
    }
}

/// Constrained-decoding figures.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ConstrainedFigures {
    /// Unconstrained decode speed on the same chat prompt, measured alongside.
    pub unconstrained_decode_tps: MeanSd,
    pub constrained_decode_tps: MeanSd,
    pub mask_us_mean: f64,
    pub mask_us_p99: f64,
    pub tokens_per_run: f64,
    /// Share of the constrained runs' decode time spent in the constraint: the overhead
    /// figure (tokens/s above also counts grammar-forced tokens, which need no sampling).
    pub constraint_share: f64,
    /// Greedy constrained decoding, with sparse logits (the default) and with full rows
    /// ([`Llm::set_sparse_logits`]), measured in alternation.
    #[serde(default)]
    pub greedy: Option<GreedyFigures>,
}

/// Greedy decoding under the grammar, where the model may compute only the allowed tokens'
/// logits, against the same decoding with every logit computed.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct GreedyFigures {
    pub sparse_decode_tps: MeanSd,
    pub full_decode_tps: MeanSd,
    /// Share of the sampled (not forced) tokens that came from sparse logits.
    pub sparse_token_share: f64,
    /// Whether both ways gave the same tokens (they must).
    pub same_tokens: bool,
}

/// The result for one model at one thread count.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BenchResult {
    pub model: String,
    pub threads: usize,
    pub prompt_tokens: usize,
    /// Tokens in the KV cache before each test ([`BenchConfig::depth`]).
    #[serde(default)]
    pub depth: usize,
    /// Bytes of keys and values one decode step at that depth reads (0 at depth 0).
    #[serde(default)]
    pub kv_bytes_read: usize,
    pub gen_tokens: usize,
    pub prompt_tps: MeanSd,
    pub decode_tps: MeanSd,
    pub constrained: Option<ConstrainedFigures>,
    /// Batched decoding, one entry per batch size asked for.
    #[serde(default)]
    pub batched: Vec<BatchFigures>,
}

/// Batched decoding of `batch` independent sequences.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BatchFigures {
    pub batch: usize,
    /// Aggregate prompt tokens per second over all sequences (their prompts run in one pass).
    pub prompt_tps: MeanSd,
    /// Aggregate generated tokens per second over all sequences (decode steps only).
    pub decode_tps: MeanSd,
}

/// Deterministic filler tokens from the ordinary part of the vocabulary (as llama-bench uses
/// random tokens): special tokens would change the attention pattern of real prompts.
pub fn filler_tokens(llm: &Llm, n: usize) -> Vec<u32> {
    let tok = llm.tokenizer();
    let vocab = tok.vocab_size() as u64;
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut out = Vec::with_capacity(n);
    if tok.add_bos {
        out.extend(tok.bos);
    }
    while out.len() < n {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        let id = (state % vocab) as u32;
        if !tok.is_special(id) && !tok.token_bytes(id).is_empty() {
            out.push(id);
        }
    }
    out
}

pub fn run(llm: &mut Llm, threads: usize, config: &BenchConfig) -> Result<BenchResult> {
    let greedy_fixed = |max_tokens| GenerateOptions {
        max_tokens,
        sampling: SamplingOptions::greedy(),
        ignore_eos: true,
        ..GenerateOptions::default()
    };
    // Warm-up: page the weights in and size the caches.
    llm.clear_prefix_cache();
    llm.generate(&GenerateRequest {
        prompt: Prompt::Tokens(filler_tokens(llm, 16)),
        options: greedy_fixed(4),
    })?;
    let mut pp = Vec::new();
    let mut tg = Vec::new();
    let depth = config.depth;
    let context = filler_tokens(llm, depth.max(1) + config.prompt_tokens);
    for _ in 0..config.repetitions {
        llm.clear_prefix_cache();
        if depth > 0 {
            // The depth's keys and values go to the prefix cache, untimed; the pp test below
            // starts from them and computes only its own tokens.
            llm.generate(&GenerateRequest {
                prompt: Prompt::Tokens(context[..depth].to_vec()),
                options: greedy_fixed(1),
            })?;
        }
        let g = llm.generate(&GenerateRequest {
            prompt: Prompt::Tokens(context[..depth + config.prompt_tokens].to_vec()),
            options: greedy_fixed(1),
        })?;
        pp.push(g.stats.prompt_tps());
        llm.clear_prefix_cache();
        let started = Instant::now();
        if depth == 0 {
            // As llama-bench's tg: every generated token, the first from a 1-token prompt.
            let g = llm.generate(&GenerateRequest {
                prompt: Prompt::Tokens(context[..1].to_vec()),
                options: greedy_fixed(config.gen_tokens),
            })?;
            let secs = started.elapsed().as_secs_f64();
            tg.push(g.stats.generated_tokens as f64 / secs);
        } else {
            // The first token comes from the depth's prompt pass; each later one from one
            // decode pass over the depth and the tokens before it.
            let g = llm.generate(&GenerateRequest {
                prompt: Prompt::Tokens(context[..depth].to_vec()),
                options: greedy_fixed(config.gen_tokens + 1),
            })?;
            let secs = started.elapsed().as_secs_f64() - g.stats.prompt_seconds;
            tg.push(g.stats.generated_tokens.saturating_sub(1) as f64 / secs.max(1e-9));
        }
    }
    // Keys and values at the middle of the generation.
    let kv_bytes_read = if depth == 0 {
        0
    } else {
        llm.model()
            .new_cache()
            .bytes_read_at(depth + config.gen_tokens / 2)
    };
    let constrained = match &config.json_schema {
        Some(schema) => Some(constrained_figures(llm, schema, config)?),
        None => None,
    };
    let batched = config
        .batch_sizes
        .iter()
        .map(|&b| batch_figures(llm, b, config))
        .collect::<Result<Vec<_>>>()?;
    Ok(BenchResult {
        model: llm.model_id().to_owned(),
        threads,
        prompt_tokens: config.prompt_tokens,
        depth,
        kv_bytes_read,
        gen_tokens: config.gen_tokens,
        prompt_tps: MeanSd::of(&pp),
        decode_tps: MeanSd::of(&tg),
        constrained,
        batched,
    })
}

/// `batch` sequences with different filler prompts of `prompt_tokens`, `gen_tokens` each,
/// through [`Llm::generate_batch`]: prompt and decode time are taken from the per-sequence
/// statistics, which the batch shares (every sequence's prompt runs in the first pass and
/// every decode step is one pass for all).
fn batch_figures(llm: &mut Llm, batch: usize, config: &BenchConfig) -> Result<BatchFigures> {
    let batch = batch.max(1);
    let options = GenerateOptions {
        max_tokens: config.gen_tokens,
        sampling: SamplingOptions::greedy(),
        ignore_eos: true,
        ..GenerateOptions::default()
    };
    let base = filler_tokens(llm, config.prompt_tokens + batch);
    let mut pp = Vec::new();
    let mut tg = Vec::new();
    for _ in 0..config.repetitions {
        llm.clear_prefix_cache();
        // Distinct prompts (a shifted window of the filler), so no prefix is shared.
        let requests: Vec<GenerateRequest> = (0..batch)
            .map(|i| GenerateRequest {
                prompt: Prompt::Tokens(base[i..i + config.prompt_tokens].to_vec()),
                options: options.clone(),
            })
            .collect();
        let started = Instant::now();
        let out = llm.generate_batch(&requests)?;
        let total = started.elapsed().as_secs_f64();
        let prompt_secs = out
            .iter()
            .map(|g| g.stats.prompt_seconds)
            .fold(0.0, f64::max);
        // The first token of each sequence comes from the prompt pass; the decode passes
        // make the rest (llama-batched-bench likewise counts the tokens of its decode passes).
        let generated: usize = out.iter().map(|g| g.stats.generated_tokens).sum();
        let decoded = generated.saturating_sub(batch);
        pp.push((batch * config.prompt_tokens) as f64 / prompt_secs.max(1e-9));
        tg.push(decoded as f64 / (total - prompt_secs).max(1e-9));
    }
    Ok(BatchFigures {
        batch,
        prompt_tps: MeanSd::of(&pp),
        decode_tps: MeanSd::of(&tg),
    })
}

use super::llm::TextGenerator;

fn constrained_figures(
    llm: &mut Llm,
    schema: &serde_json::Value,
    config: &BenchConfig,
) -> Result<ConstrainedFigures> {
    let messages = vec![super::chat::Message::user(format!(
        "Reply with one JSON document that follows this JSON Schema:\n{schema}"
    ))];
    let mut free = Vec::new();
    let mut constrained = Vec::new();
    let mut mask_us = Vec::new();
    let mut tokens = 0usize;
    let (mut constraint_secs, mut decode_secs) = (0.0, 0.0);
    for rep in 0..config.repetitions {
        let sampling = SamplingOptions {
            seed: rep as u64,
            ..SamplingOptions::default()
        };
        let options = GenerateOptions {
            max_tokens: config.gen_tokens,
            sampling,
            ..GenerateOptions::default()
        };
        llm.clear_prefix_cache();
        let g = llm.generate(&GenerateRequest::chat(messages.clone(), options.clone()))?;
        free.push(g.stats.decode_tps());
        llm.clear_prefix_cache();
        let g = llm.generate(&GenerateRequest::chat(
            messages.clone(),
            GenerateOptions {
                json_schema: Some(schema.clone()),
                ..options
            },
        ))?;
        constrained.push(g.stats.decode_tps());
        tokens += g.stats.generated_tokens;
        constraint_secs += g.stats.constraint_seconds;
        decode_secs += g.stats.decode_seconds;
        mask_us.extend(g.stats.constraint_us_per_token.iter().map(|&x| x as f64));
    }
    let greedy = greedy_figures(llm, &messages, schema, config)?;
    mask_us.sort_by(f64::total_cmp);
    let p99 = mask_us
        .get(((mask_us.len() as f64 * 0.99).ceil() as usize).saturating_sub(1))
        .copied()
        .unwrap_or(0.0);
    Ok(ConstrainedFigures {
        unconstrained_decode_tps: MeanSd::of(&free),
        constrained_decode_tps: MeanSd::of(&constrained),
        mask_us_mean: MeanSd::of(&mask_us).mean,
        mask_us_p99: p99,
        tokens_per_run: tokens as f64 / config.repetitions.max(1) as f64,
        constraint_share: if decode_secs > 0.0 {
            constraint_secs / decode_secs
        } else {
            0.0
        },
        greedy: Some(greedy),
    })
}

fn greedy_figures(
    llm: &mut Llm,
    messages: &[super::chat::Message],
    schema: &serde_json::Value,
    config: &BenchConfig,
) -> Result<GreedyFigures> {
    let request = GenerateRequest::chat(
        messages.to_vec(),
        GenerateOptions {
            max_tokens: config.gen_tokens,
            sampling: SamplingOptions::greedy(),
            json_schema: Some(schema.clone()),
            ..GenerateOptions::default()
        },
    );
    let (mut sparse, mut full) = (Vec::new(), Vec::new());
    let (mut sparse_tokens, mut sampled) = (0, 0);
    let mut same_tokens = true;
    for _ in 0..config.repetitions {
        let mut tokens = Vec::new();
        for on in [true, false] {
            llm.set_sparse_logits(on);
            llm.clear_prefix_cache();
            let g = llm.generate(&request);
            llm.set_sparse_logits(true);
            let g = g?;
            if on {
                sparse.push(g.stats.decode_tps());
                sparse_tokens += g.stats.sparse_logit_tokens;
                sampled += g.stats.generated_tokens - g.stats.forced_tokens;
            } else {
                full.push(g.stats.decode_tps());
            }
            tokens.push(g.tokens);
        }
        same_tokens &= tokens[0] == tokens[1];
    }
    Ok(GreedyFigures {
        sparse_decode_tps: MeanSd::of(&sparse),
        full_decode_tps: MeanSd::of(&full),
        sparse_token_share: sparse_tokens as f64 / sampled.max(1) as f64,
        same_tokens,
    })
}
