//! The generation loop: prompt → tokens → batched prefill → sample/constrain/stream until a
//! stop condition, for one sequence or several decoded together.
//!
//! Prefix reuse: the engine keeps the KV caches of its last few sequences, keyed by the tokens
//! they hold. A new request starts from the cached sequence sharing the longest token prefix
//! with its prompt (truncated to that prefix), so a chain of calls with a common system prompt
//! and context pays for that prefix once.
//!
//! Batching: [`Llm::generate_batch`] runs several independent requests in lock-step; each
//! forward pass carries one new token (or a run of grammar-forced tokens) per live sequence, so
//! the weights are streamed from memory once per step for all of them.

use super::chat::{ChatTemplate, Message};
use super::constraint::TokenConstraint;
use super::error::{EngineError, Result};
use super::gguf::GgufFile;
use super::kv_cache::KvCache;
use super::models::{self, CausalLm, ModelInfo, SeqInput};
use super::sampler::{Sampler, SamplingOptions};
use super::tokenizer::{TextStream, Tokenizer};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What to continue from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Prompt {
    /// A conversation, rendered with the model's chat template and opened for the assistant.
    Chat(Vec<Message>),
    /// Plain text for completion (BOS is added if the model wants one).
    Raw(String),
    /// Token ids, used as they are.
    Tokens(Vec<u32>),
}

/// How much to generate and how.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GenerateOptions {
    pub max_tokens: usize,
    pub sampling: SamplingOptions,
    /// Generation ends when one of these strings appears; it is not part of the output.
    pub stop_strings: Vec<String>,
    /// Constrain the output to a JSON document valid under this schema.
    pub json_schema: Option<serde_json::Value>,
    /// Keep going after end-of-turn tokens (for benchmarks that need a fixed length).
    pub ignore_eos: bool,
}

impl Default for GenerateOptions {
    fn default() -> Self {
        GenerateOptions {
            max_tokens: 256,
            sampling: SamplingOptions::default(),
            stop_strings: Vec::new(),
            json_schema: None,
            ignore_eos: false,
        }
    }
}

/// One generation job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GenerateRequest {
    pub prompt: Prompt,
    pub options: GenerateOptions,
}

impl GenerateRequest {
    pub fn chat(messages: Vec<Message>, options: GenerateOptions) -> GenerateRequest {
        GenerateRequest {
            prompt: Prompt::Chat(messages),
            options,
        }
    }
}

/// Why generation ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum StopReason {
    /// EOS or the chat template's end-of-turn token.
    EndOfTurn,
    MaxTokens,
    StopString,
    /// The constrained document is complete.
    ConstraintComplete,
    /// The context window is full.
    ContextFull,
}

/// Token counts and timings of one generation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GenerationStats {
    pub prompt_tokens: usize,
    /// Prompt tokens whose keys/values came from a cached prefix instead of being computed.
    pub reused_prompt_tokens: usize,
    pub generated_tokens: usize,
    /// Generated tokens the grammar forced (appended without sampling).
    pub forced_tokens: usize,
    pub prompt_seconds: f64,
    pub decode_seconds: f64,
    /// Time spent in the constraint (checks, masks, commits), included in `decode_seconds`.
    pub constraint_seconds: f64,
    /// Per sampled token, microseconds spent in the constraint.
    pub constraint_us_per_token: Vec<f32>,
    pub stop_reason: StopReason,
}

impl GenerationStats {
    /// Prompt tokens processed per second (reused tokens excluded).
    pub fn prompt_tps(&self) -> f64 {
        let n = (self.prompt_tokens - self.reused_prompt_tokens) as f64;
        if self.prompt_seconds > 0.0 {
            n / self.prompt_seconds
        } else {
            0.0
        }
    }

    pub fn decode_tps(&self) -> f64 {
        if self.decode_seconds > 0.0 {
            self.generated_tokens as f64 / self.decode_seconds
        } else {
            0.0
        }
    }
}

/// The output of one generation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Generation {
    pub text: String,
    pub tokens: Vec<u32>,
    pub stats: GenerationStats,
}

/// The small interface the rest of the program uses to run a language model.
pub trait TextGenerator {
    /// A name for the model, for logs and result files.
    fn model_id(&self) -> &str;
    fn generate(&mut self, request: &GenerateRequest) -> Result<Generation>;
    /// Runs independent requests; an implementation may decode them together for throughput.
    fn generate_batch(&mut self, requests: &[GenerateRequest]) -> Result<Vec<Generation>> {
        requests.iter().map(|r| self.generate(r)).collect()
    }
    /// The most tokens (prompt plus generated) one sequence may hold, when the backend knows.
    fn context_length(&self) -> Option<usize> {
        None
    }
    /// How many tokens `prompt` becomes for this model (chat template applied), when the
    /// backend can tell without running it. Callers use it to refuse a prompt that cannot fit
    /// before spending time on the calls before it.
    fn count_prompt_tokens(&self, _prompt: &Prompt) -> Result<Option<usize>> {
        Ok(None)
    }
    /// A hint from a caller that interleaves `conversations` prompts sharing prefixes: keep at
    /// least that many cached prefixes alive. A no-op for backends without such a cache.
    fn reserve_prefix_cache(&mut self, _conversations: usize) {}
}

/// Options for loading a model.
#[derive(Debug, Clone)]
pub struct LoadOptions {
    /// Use this `tokenizer.json` instead of the GGUF's vocabulary for encoding.
    pub tokenizer_json: Option<PathBuf>,
    /// How many sequences' KV caches to keep for prefix reuse.
    pub prefix_cache_entries: usize,
    /// Which matrix kernels to use (candle's are the bit-exact reference).
    pub kernels: super::quant::Kernels,
}

impl Default for LoadOptions {
    fn default() -> Self {
        LoadOptions {
            tokenizer_json: None,
            prefix_cache_entries: 4,
            kernels: super::quant::Kernels::default(),
        }
    }
}

struct CachedPrefix {
    tokens: Vec<u32>,
    cache: KvCache,
    last_used: u64,
}

/// A loaded GGUF language model with its tokenizer, chat template and prefix caches.
pub struct Llm {
    id: String,
    model: Box<dyn CausalLm>,
    tokenizer: Tokenizer,
    template: ChatTemplate,
    stop_tokens: Vec<u32>,
    prefixes: Vec<CachedPrefix>,
    prefix_capacity: usize,
    clock: u64,
}

impl Llm {
    /// Loads a GGUF model file; `id` names it in statistics and logs.
    pub fn load(path: &Path, id: &str, options: &LoadOptions) -> Result<Llm> {
        let mut gguf = GgufFile::open(path)?;
        gguf.set_kernels(options.kernels);
        let tokenizer = Tokenizer::from_gguf(&gguf, options.tokenizer_json.as_deref())?;
        let model = models::load(&mut gguf)?;
        let arch = model.info().architecture.clone();
        let template_src = gguf.string("tokenizer.chat_template").ok();
        let piece = |id: Option<u32>| id.and_then(|i| tokenizer.piece(i)).unwrap_or("").to_owned();
        let template = ChatTemplate::new(
            template_src,
            &arch,
            &piece(tokenizer.bos),
            &piece(tokenizer.eos),
        )?;
        let mut stop_tokens: Vec<u32> = tokenizer.eos.into_iter().collect();
        for marker in template.end_of_turn_markers() {
            if let Some(id) = tokenizer.token_id(marker) {
                if !stop_tokens.contains(&id) {
                    stop_tokens.push(id);
                }
            }
        }
        Ok(Llm {
            id: id.to_owned(),
            model,
            tokenizer,
            template,
            stop_tokens,
            prefixes: Vec::new(),
            prefix_capacity: options.prefix_cache_entries,
            clock: 0,
        })
    }

    pub fn info(&self) -> &ModelInfo {
        self.model.info()
    }

    pub fn tokenizer(&self) -> &Tokenizer {
        &self.tokenizer
    }

    pub fn model(&self) -> &dyn CausalLm {
        self.model.as_ref()
    }

    /// Token ids that end generation (EOS and the template's end-of-turn marker).
    pub fn stop_tokens(&self) -> &[u32] {
        &self.stop_tokens
    }

    /// The chat template applied to `messages`, opened for the assistant's reply.
    pub fn render_chat(&self, messages: &[Message]) -> Result<String> {
        self.template.render(messages, true)
    }

    /// The token ids a prompt becomes.
    pub fn prompt_tokens(&self, prompt: &Prompt) -> Result<Vec<u32>> {
        Ok(match prompt {
            Prompt::Chat(messages) => self.tokenizer.encode(&self.render_chat(messages)?)?,
            Prompt::Raw(text) => {
                let mut ids = Vec::new();
                if self.tokenizer.add_bos {
                    ids.extend(self.tokenizer.bos);
                }
                ids.extend(self.tokenizer.encode(text)?);
                ids
            }
            Prompt::Tokens(ids) => ids.clone(),
        })
    }

    /// Drops all cached prefixes.
    pub fn clear_prefix_cache(&mut self) {
        self.prefixes.clear();
    }

    /// Generates for one request, calling `on_text` with each piece of text as it is decoded.
    pub fn generate_streaming(
        &mut self,
        request: &GenerateRequest,
        on_text: &mut dyn FnMut(&str),
    ) -> Result<Generation> {
        let mut out = self.run(std::slice::from_ref(request), Some(on_text))?;
        Ok(out.pop().expect("one generation per request"))
    }

    /// Runs `requests` together, one batched forward pass per step.
    pub fn generate_batch(&mut self, requests: &[GenerateRequest]) -> Result<Vec<Generation>> {
        self.run(requests, None)
    }

    /// The cached prefix sharing the most tokens with `tokens`, as (entry, shared tokens),
    /// leaving at least one token to run since the last prompt position's logits are needed.
    fn best_prefix(&self, tokens: &[u32]) -> Option<(usize, usize)> {
        self.prefixes
            .iter()
            .enumerate()
            .map(|(i, p)| (i, common_prefix(&p.tokens, tokens).min(tokens.len() - 1)))
            .max_by_key(|&(_, n)| n)
            .filter(|&(_, n)| n > 0)
    }

    /// A cache for each prompt: its best cached prefix truncated to the shared part, or a new
    /// one. An entry that several prompts of one batch share is copied for all but the last of
    /// them (a copy is a memory copy; recomputing the prefix is a forward pass over it), and
    /// taken out of the store for the last; entries no prompt uses stay.
    fn checkout_caches(&mut self, prompts: &[Vec<u32>]) -> Result<Vec<(KvCache, usize)>> {
        let choices: Vec<Option<(usize, usize)>> =
            prompts.iter().map(|t| self.best_prefix(t)).collect();
        let mut uses_left = vec![0usize; self.prefixes.len()];
        for &(entry, _) in choices.iter().flatten() {
            uses_left[entry] += 1;
        }
        let mut entries: Vec<Option<CachedPrefix>> = self.prefixes.drain(..).map(Some).collect();
        let mut out = Vec::with_capacity(prompts.len());
        let mut failure = None;
        for choice in choices {
            let Some((entry, shared)) = choice else {
                out.push((self.model.new_cache(), 0));
                continue;
            };
            uses_left[entry] -= 1;
            let cache = if uses_left[entry] == 0 {
                entries[entry].take().map(|p| p.cache)
            } else {
                match entries[entry].as_ref().map(|p| p.cache.try_clone()) {
                    Some(Ok(copy)) => Some(copy),
                    Some(Err(e)) => {
                        failure = Some(e);
                        None
                    }
                    None => None,
                }
            };
            match cache {
                Some(mut cache) => {
                    cache.truncate(shared);
                    out.push((cache, shared));
                }
                None => out.push((self.model.new_cache(), 0)),
            }
        }
        self.prefixes = entries.into_iter().flatten().collect();
        match failure {
            Some(e) => Err(e.into()),
            None => Ok(out),
        }
    }

    fn checkin_cache(&mut self, tokens: Vec<u32>, cache: KvCache) {
        if self.prefix_capacity == 0 {
            return;
        }
        self.clock += 1;
        if self.prefixes.len() >= self.prefix_capacity {
            let oldest = self
                .prefixes
                .iter()
                .enumerate()
                .min_by_key(|(_, p)| p.last_used)
                .map(|(i, _)| i)
                .expect("non-empty");
            self.prefixes.swap_remove(oldest);
        }
        self.prefixes.push(CachedPrefix {
            tokens,
            cache,
            last_used: self.clock,
        });
    }

    fn run(
        &mut self,
        requests: &[GenerateRequest],
        mut on_text: Option<&mut dyn FnMut(&str)>,
    ) -> Result<Vec<Generation>> {
        let vocab = self.model.info().vocab_size;
        let ctx = self.model.info().context_length;
        let mut prompts = Vec::with_capacity(requests.len());
        for request in requests {
            request
                .options
                .sampling
                .validate()
                .map_err(EngineError::Options)?;
            let tokens = self.prompt_tokens(&request.prompt)?;
            if tokens.is_empty() {
                return Err(EngineError::Options("the prompt is empty".into()));
            }
            if tokens.len() >= ctx {
                return Err(EngineError::ContextOverflow {
                    prompt_tokens: tokens.len(),
                    context_length: ctx,
                });
            }
            prompts.push(tokens);
        }
        let caches = self.checkout_caches(&prompts)?;
        let mut seqs = Vec::with_capacity(requests.len());
        for ((request, tokens), (cache, reused)) in requests.iter().zip(prompts).zip(caches) {
            let constraint = match &request.options.json_schema {
                Some(schema) => Some(super::json::compile_json_schema(
                    schema,
                    &self.tokenizer,
                    &self.stop_tokens,
                    vocab,
                )?),
                None => None,
            };
            seqs.push(Sequence {
                pending: tokens[reused..].to_vec(),
                prompt_len: tokens.len(),
                history: tokens,
                reused,
                cache,
                sampler: Sampler::new(request.options.sampling.clone()),
                constraint,
                stream: TextStream::default(),
                text: String::new(),
                generated: Vec::new(),
                forced: 0,
                prompt_seconds: 0.0,
                decode_seconds: 0.0,
                constraint_seconds: 0.0,
                constraint_us: Vec::new(),
                stop: None,
                options: &request.options,
            });
        }

        let mut logits_row = vec![0f32; vocab];
        let mut allowed = vec![false; vocab];
        let mut first_step = true;
        loop {
            let live: Vec<usize> = (0..seqs.len())
                .filter(|&i| seqs[i].stop.is_none())
                .collect();
            if live.is_empty() {
                break;
            }
            let started = Instant::now();
            let logits = {
                let mut inputs: Vec<SeqInput<'_>> = seqs
                    .iter_mut()
                    .filter(|s| s.stop.is_none())
                    .map(|s| SeqInput {
                        tokens: &s.pending,
                        cache: &mut s.cache,
                    })
                    .collect();
                // Run the whole pass on a pool worker: the kernels' parallel loops then start
                // from inside the pool instead of each paying a cross-thread hand-off and a
                // futex wake-up from this thread (~200 of them per token).
                let model = &self.model;
                rayon::scope(|_| model.forward(&mut inputs))?
            };
            let forward_seconds = started.elapsed().as_secs_f64();
            let logits = logits.to_vec2::<f32>()?;
            for (row, &i) in live.iter().enumerate() {
                let seq = &mut seqs[i];
                if first_step {
                    seq.prompt_seconds += forward_seconds;
                } else {
                    seq.decode_seconds += forward_seconds;
                }
                let step_started = Instant::now();
                logits_row.copy_from_slice(&logits[row][..vocab]);
                let emitted = seq.step(
                    &mut logits_row,
                    &mut allowed,
                    &self.tokenizer,
                    &self.stop_tokens,
                    ctx,
                )?;
                if let (Some(cb), false) = (on_text.as_mut(), emitted.is_empty()) {
                    cb(&emitted);
                }
                seq.decode_seconds += step_started.elapsed().as_secs_f64();
            }
            first_step = false;
        }

        let mut out = Vec::with_capacity(seqs.len());
        let mut finished = Vec::new();
        for mut seq in seqs {
            let tail = seq.stream.finish();
            if !tail.is_empty() {
                seq.text.push_str(&tail);
                if let Some(cb) = on_text.as_mut() {
                    cb(&tail);
                }
            }
            let generated_tokens = seq.generated.len();
            out.push(Generation {
                text: seq.text,
                tokens: seq.generated,
                stats: GenerationStats {
                    prompt_tokens: seq.prompt_len,
                    reused_prompt_tokens: seq.reused,
                    generated_tokens,
                    forced_tokens: seq.forced,
                    prompt_seconds: seq.prompt_seconds,
                    decode_seconds: seq.decode_seconds,
                    constraint_seconds: seq.constraint_seconds,
                    constraint_us_per_token: seq.constraint_us,
                    stop_reason: seq.stop.expect("every sequence stopped"),
                },
            });
            // The cache holds the keys/values of the tokens fed so far: history minus the
            // tokens still pending (the last sampled token is never fed).
            let fed = seq.cache.len();
            seq.history.truncate(fed);
            finished.push((seq.history, seq.cache));
        }
        for (tokens, cache) in finished {
            self.checkin_cache(tokens, cache);
        }
        Ok(out)
    }
}

impl TextGenerator for Llm {
    fn model_id(&self) -> &str {
        &self.id
    }

    fn generate(&mut self, request: &GenerateRequest) -> Result<Generation> {
        self.generate_streaming(request, &mut |_| {})
    }

    fn generate_batch(&mut self, requests: &[GenerateRequest]) -> Result<Vec<Generation>> {
        Llm::generate_batch(self, requests)
    }

    fn context_length(&self) -> Option<usize> {
        Some(self.model.info().context_length)
    }

    fn count_prompt_tokens(&self, prompt: &Prompt) -> Result<Option<usize>> {
        self.prompt_tokens(prompt).map(|t| Some(t.len()))
    }

    fn reserve_prefix_cache(&mut self, conversations: usize) {
        self.prefix_capacity = self.prefix_capacity.max(conversations);
    }
}

/// The state of one sequence during generation.
struct Sequence<'r> {
    options: &'r GenerateOptions,
    /// Prompt and generated tokens.
    history: Vec<u32>,
    prompt_len: usize,
    reused: usize,
    cache: KvCache,
    /// Tokens to feed in the next forward pass.
    pending: Vec<u32>,
    sampler: Sampler,
    constraint: Option<Box<dyn TokenConstraint>>,
    stream: TextStream,
    text: String,
    generated: Vec<u32>,
    forced: usize,
    prompt_seconds: f64,
    decode_seconds: f64,
    constraint_seconds: f64,
    constraint_us: Vec<f32>,
    stop: Option<StopReason>,
}

impl Sequence<'_> {
    /// Consumes the logits of the last fed position: picks the next token (and any tokens the
    /// grammar forces after it), or decides to stop. Returns the newly decoded text.
    fn step(
        &mut self,
        logits: &mut [f32],
        allowed: &mut [bool],
        tokenizer: &Tokenizer,
        stop_tokens: &[u32],
        ctx: usize,
    ) -> Result<String> {
        self.pending.clear();
        if self.constraint.as_ref().is_some_and(|c| c.is_finished()) {
            self.stop = Some(StopReason::ConstraintComplete);
            return Ok(String::new());
        }
        if self.generated.len() >= self.options.max_tokens {
            self.stop = Some(StopReason::MaxTokens);
            return Ok(String::new());
        }
        // Ids the model has but the tokenizer does not (padded output heads) are never valid.
        for l in logits.iter_mut().skip(tokenizer.vocab_size()) {
            *l = f32::NEG_INFINITY;
        }
        if self.options.ignore_eos {
            for &t in stop_tokens {
                logits[t as usize] = f32::NEG_INFINITY;
            }
        }
        self.sampler.penalize(logits, &self.history);
        let mut token = self.sampler.sample(logits);
        if let Some(c) = self.constraint.as_mut() {
            let started = Instant::now();
            if !c.allows(token) {
                c.fill_mask(allowed);
                for (l, &ok) in logits.iter_mut().zip(allowed.iter()) {
                    if !ok {
                        *l = f32::NEG_INFINITY;
                    }
                }
                token = self.sampler.sample(logits);
                if !allowed[token as usize] {
                    return Err(EngineError::Constraint(super::constraint::ConstraintError(
                        "the grammar allows no token at this point".into(),
                    )));
                }
            }
            c.commit(token)?;
            let us = started.elapsed().as_secs_f64();
            self.constraint_seconds += us;
            self.constraint_us.push((us * 1e6) as f32);
        }
        if stop_tokens.contains(&token) && !self.options.ignore_eos {
            self.stop = Some(if self.constraint.is_some() {
                StopReason::ConstraintComplete
            } else {
                StopReason::EndOfTurn
            });
            return Ok(String::new());
        }
        let mut new_tokens = vec![token];
        if let Some(c) = self.constraint.as_mut() {
            if !c.is_finished() {
                let started = Instant::now();
                let forced = c.forced_tokens();
                let room = self
                    .options
                    .max_tokens
                    .saturating_sub(self.generated.len() + 1);
                for &f in forced.iter().take(room) {
                    c.commit(f)?;
                    self.sampler.skip_draw();
                    new_tokens.push(f);
                    self.forced += 1;
                }
                self.constraint_seconds += started.elapsed().as_secs_f64();
            }
        }
        let mut emitted = String::new();
        for &t in &new_tokens {
            self.history.push(t);
            self.generated.push(t);
            emitted.push_str(&self.stream.push(&tokenizer.display_bytes(t)));
        }
        self.text.push_str(&emitted);
        if let Some(at) = self
            .options
            .stop_strings
            .iter()
            .filter_map(|s| self.text.find(s.as_str()))
            .min()
        {
            let cut = self.text.len() - at;
            self.text.truncate(at);
            let keep = emitted.len().saturating_sub(cut);
            emitted.truncate(keep);
            self.stop = Some(StopReason::StopString);
            return Ok(emitted);
        }
        if self.constraint.as_ref().is_some_and(|c| c.is_finished()) {
            self.stop = Some(StopReason::ConstraintComplete);
            return Ok(emitted);
        }
        if self.cache.len() + new_tokens.len() >= ctx {
            self.stop = Some(StopReason::ContextFull);
            return Ok(emitted);
        }
        self.pending = new_tokens;
        Ok(emitted)
    }
}

fn common_prefix(a: &[u32], b: &[u32]) -> usize {
    a.iter().zip(b).take_while(|(x, y)| x == y).count()
}
