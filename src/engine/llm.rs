//! The generation loop: prompt → tokens → batched prefill → sample/constrain/stream until a
//! stop condition, for one sequence or several decoded together.
//!
//! Prefix reuse: the engine keeps the KV caches of its last few sequences, keyed by the tokens
//! they hold. A new request starts from the cached sequence sharing the longest token prefix
//! with its prompt (truncated to that prefix), so a chain of calls with a common system prompt
//! and context pays for that prefix once.
//!
//! Batching: [`Llm::session`] opens a [`Session`] (module [`super::batch`]) to which sequences
//! are added while others run; each step is one forward pass carrying one new token (or a run
//! of grammar-forced tokens, or a prompt) per live sequence, so the weights are streamed from
//! memory once per step for all of them. [`Llm::generate_batch`] and
//! [`Llm::generate_streaming`] are loops over a session.

use super::batch::{Event, Session};
use super::chat::{ChatTemplate, Message};
use super::error::{EngineError, Result};
use super::gguf::GgufFile;
use super::kv_cache::KvCache;
use super::models::{self, CausalLm, Logits, ModelInfo, SeqInput};
use super::sampler::SamplingOptions;
use super::tokenizer::Tokenizer;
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
    /// The caller cancelled it ([`super::batch::Session::cancel`]).
    Cancelled,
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
    /// Sampled tokens whose logits were computed only for the tokens the grammar allowed.
    #[serde(default)]
    pub sparse_logit_tokens: usize,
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
    /// Like [`Self::generate`], calling `on_text` with pieces of the output as they are
    /// decoded (their concatenation is the output text). The default streams the whole text
    /// once at the end.
    fn generate_streaming(
        &mut self,
        request: &GenerateRequest,
        on_text: &mut dyn FnMut(&str),
    ) -> Result<Generation> {
        let generation = self.generate(request)?;
        on_text(&generation.text);
        Ok(generation)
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
    /// Dequantize every weight to f32 and keep keys/values in f32: slow, free of quantization
    /// noise (the reference for comparisons with other implementations).
    pub dequantize: bool,
}

impl Default for LoadOptions {
    fn default() -> Self {
        LoadOptions {
            tokenizer_json: None,
            prefix_cache_entries: 4,
            dequantize: false,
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
    /// Whether greedy constrained decoding may compute only the allowed tokens' logits.
    sparse_logits: bool,
}

impl Llm {
    /// Loads a GGUF model file; `id` names it in statistics and logs.
    pub fn load(path: &Path, id: &str, options: &LoadOptions) -> Result<Llm> {
        Llm::from_gguf(GgufFile::open(path)?, id, options)
    }

    /// Loads the model of an opened GGUF file (e.g. one held in memory).
    pub fn from_gguf(mut gguf: GgufFile, id: &str, options: &LoadOptions) -> Result<Llm> {
        let tokenizer = Tokenizer::from_gguf(&gguf, options.tokenizer_json.as_deref())?;
        let config = models::LoadConfig {
            dequantize: options.dequantize,
        };
        let model = models::load(&mut gguf, &config)?;
        let rows = model.info().vocab_size;
        if tokenizer.vocab_size() > rows {
            return Err(EngineError::Tensor {
                path: gguf.path().to_owned(),
                name: "output.weight".into(),
                problem: format!(
                    "(or token_embd.weight) has {rows} rows but tokenizer.ggml.tokens lists {} \
                     tokens: every token needs a row; the file is broken, download it again",
                    tokenizer.vocab_size()
                ),
            });
        }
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
            sparse_logits: true,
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

    /// Lets greedy decoding under a grammar compute only the logits of the tokens the grammar
    /// allows, where they are few (on by default). The output is the same either way; off,
    /// every step computes the full row (for measuring what it saves, and for tests).
    pub fn set_sparse_logits(&mut self, enabled: bool) {
        self.sparse_logits = enabled;
    }

    pub fn sparse_logits(&self) -> bool {
        self.sparse_logits
    }

    /// Drops all cached prefixes.
    pub fn clear_prefix_cache(&mut self) {
        self.prefixes.clear();
    }

    /// Generates for one request, calling `on_text` with each piece of text as it is decoded
    /// (never a piece of a stop string).
    pub fn generate_streaming(
        &mut self,
        request: &GenerateRequest,
        on_text: &mut dyn FnMut(&str),
    ) -> Result<Generation> {
        let mut session = self.session();
        session.add(request)?;
        loop {
            for event in session.step()? {
                match event {
                    Event::Text { text, .. } => on_text(&text),
                    Event::Finished { generation, .. } => return Ok(generation),
                    Event::Failed { error, .. } => return Err(error),
                }
            }
        }
    }

    /// Runs `requests` together, one batched forward pass per step; the first failure of any
    /// of them is the result.
    ///
    /// Prompt prefixes that several of the requests share and the prefix cache does not hold
    /// yet are computed once first (see [`Self::warm_shared_prefixes`]), so each request
    /// starts from the cache instead of computing the shared part itself.
    pub fn generate_batch(&mut self, requests: &[GenerateRequest]) -> Result<Vec<Generation>> {
        let charges = self.warm_shared_prefixes(requests);
        let mut session = self.session();
        let mut ids = Vec::with_capacity(requests.len());
        for request in requests {
            ids.push(session.add(request)?);
        }
        let mut done: Vec<Option<Generation>> = (0..requests.len()).map(|_| None).collect();
        while !session.is_empty() {
            for event in session.step()? {
                match event {
                    Event::Text { .. } => {}
                    Event::Finished { id, generation } => {
                        let slot = ids.iter().position(|&i| i == id).expect("our sequence");
                        done[slot] = Some(generation);
                    }
                    Event::Failed { error, .. } => return Err(error),
                }
            }
        }
        Ok(done
            .into_iter()
            .zip(charges)
            .map(|(g, (tokens, seconds))| {
                let mut generation = g.expect("every sequence finished");
                let stats = &mut generation.stats;
                stats.reused_prompt_tokens = stats.reused_prompt_tokens.saturating_sub(tokens);
                stats.prompt_seconds += seconds;
                generation
            })
            .collect())
    }

    /// Computes, once each, the prompt prefixes that two or more of `requests` share and
    /// the prefix cache lacks (by at least [`MIN_WARM_TOKENS`]), shortest first so that a
    /// longer one starts from a shorter one, and stores them in the prefix cache. Without
    /// it, requests that join one batch together each compute their common prefix, since
    /// none of them is in the cache when the others start.
    ///
    /// Returns, per request, the prompt tokens and seconds the warm-up spent for it: each
    /// warmed prefix is charged to the first request that starts with it, which then
    /// reports those tokens as computed rather than reused, so the batch's statistics still
    /// add up to the work done.
    fn warm_shared_prefixes(&mut self, requests: &[GenerateRequest]) -> Vec<(usize, f64)> {
        let mut charges = vec![(0usize, 0.0f64); requests.len()];
        if requests.len() < 2 || self.prefix_capacity == 0 {
            return charges;
        }
        // A request that cannot be tokenized fails in `Session::add`; warm nothing.
        let Ok(tokens) = requests
            .iter()
            .map(|r| self.prompt_tokens(&r.prompt))
            .collect::<Result<Vec<_>>>()
        else {
            return charges;
        };
        let cached = |prefixes: &[CachedPrefix], t: &[u32]| {
            prefixes
                .iter()
                .map(|p| (common_prefix(&p.tokens, t), p))
                .filter(|(n, p)| p.cache.can_keep(*n))
                .map(|(n, _)| n)
                .max()
                .unwrap_or(0)
        };
        // (request holding it, length) of each distinct shared prefix; a request's last
        // prompt token always runs with it, so a prefix stops before it.
        let mut shared: Vec<(usize, usize)> = Vec::new();
        for i in 0..tokens.len() {
            for j in i + 1..tokens.len() {
                let (a, b) = (&tokens[i], &tokens[j]);
                let n = common_prefix(a, b)
                    .min(a.len().saturating_sub(1))
                    .min(b.len().saturating_sub(1));
                if n < MIN_WARM_TOKENS || cached(&self.prefixes, &a[..n]) + MIN_WARM_TOKENS > n {
                    continue;
                }
                if !shared
                    .iter()
                    .any(|&(k, m)| m == n && tokens[k][..m] == a[..n])
                {
                    shared.push((i, n));
                }
            }
        }
        shared.sort_by_key(|&(_, n)| n);
        // Room for every warmed prefix besides what the batch may reuse already; the next
        // check-in shrinks the store back to its capacity.
        let capacity = self.prefix_capacity;
        self.prefix_capacity = capacity.max(self.prefixes.len() + shared.len());
        for (i, n) in shared {
            let prefix = &tokens[i][..n];
            if cached(&self.prefixes, prefix) + MIN_WARM_TOKENS > n {
                continue;
            }
            let started = Instant::now();
            let warm = GenerateRequest {
                prompt: Prompt::Tokens(prefix.to_vec()),
                options: GenerateOptions {
                    max_tokens: 0,
                    sampling: SamplingOptions::greedy(),
                    ..GenerateOptions::default()
                },
            };
            let Ok(generation) = self.generate_streaming(&warm, &mut |_| {}) else {
                break;
            };
            let first = tokens
                .iter()
                .position(|t| t.starts_with(prefix))
                .expect("the prefix's own request");
            let stats = &generation.stats;
            charges[first].0 += stats.prompt_tokens - stats.reused_prompt_tokens;
            charges[first].1 += started.elapsed().as_secs_f64();
        }
        self.prefix_capacity = capacity;
        charges
    }

    /// A cache for `tokens`: a copy of the shared part of the cached prefix sharing the most
    /// tokens with it (leaving at least one token to run, since the last prompt position's
    /// logits are needed), or a new one. The entry stays in the store, so several sequences
    /// of one batch that share a prefix (the calls of one conversation) all start from it: a
    /// copy is a memory copy, recomputing the prefix a forward pass over it.
    pub(crate) fn checkout_cache(&mut self, tokens: &[u32]) -> (KvCache, usize) {
        // Only an entry that still holds the window its shared part needs (a sliding-window
        // layer forgets the start of a long sequence) can serve it.
        let best = self
            .prefixes
            .iter()
            .enumerate()
            .map(|(i, p)| (i, common_prefix(&p.tokens, tokens).min(tokens.len() - 1)))
            .filter(|&(i, n)| self.prefixes[i].cache.can_keep(n))
            .max_by_key(|&(_, n)| n);
        if let Some((i, n)) = best.filter(|&(_, n)| n > 0) {
            self.clock += 1;
            let entry = &mut self.prefixes[i];
            entry.last_used = self.clock;
            // A sliding-window cache may not hold the window before `n` any more.
            let (cache, kept) = entry.cache.clone_prefix(n);
            if kept > 0 {
                return (cache, kept);
            }
        }
        (self.model.new_cache(), 0)
    }

    /// Stores a finished sequence's cache. When the store is full, the entry to drop is the
    /// least recently used one among those that share at least half of their tokens with
    /// another entry that can still serve them (dropping it loses only its tail: the shared part stays reusable), or
    /// plain least recently used when none does. So callers that interleave several
    /// conversations, each making many calls on one long prefix, keep every conversation's
    /// prefix as long as there is room for one entry per conversation.
    pub(crate) fn checkin_cache(&mut self, tokens: Vec<u32>, mut cache: KvCache) {
        if self.prefix_capacity == 0 {
            return;
        }
        // A stored entry holds its positions only, not the room its growth left, and in a
        // frozen base that the sequences started from it share.
        cache.freeze();
        self.clock += 1;
        self.prefixes.push(CachedPrefix {
            tokens,
            cache,
            last_used: self.clock,
        });
        while self.prefixes.len() > self.prefix_capacity {
            // Redundant: another entry shares at least half of this one's tokens and can
            // still serve them (with sliding windows, a long entry may not).
            let redundant = |i: usize| {
                let own = &self.prefixes[i].tokens;
                self.prefixes.iter().enumerate().any(|(j, p)| {
                    let shared = common_prefix(own, &p.tokens);
                    j != i && 2 * shared >= own.len() && p.cache.can_keep(shared)
                })
            };
            let candidates: Vec<usize> =
                (0..self.prefixes.len()).filter(|&i| redundant(i)).collect();
            let pool: Vec<usize> = if candidates.is_empty() {
                (0..self.prefixes.len()).collect()
            } else {
                candidates
            };
            let victim = pool
                .into_iter()
                .min_by_key(|&i| self.prefixes[i].last_used)
                .expect("non-empty");
            self.prefixes.swap_remove(victim);
        }
    }

    /// A decode session on this model: sequences can join while others run, and each
    /// [`super::batch::Session::step`] is one batched forward pass (see [`super::batch`]).
    pub fn session(&mut self) -> Session<'_> {
        Session::new(self)
    }

    /// One forward pass (on the engine's thread team).
    pub(crate) fn forward(&self, inputs: &mut [SeqInput<'_>], logits: &mut Logits) -> Result<()> {
        self.model.forward(inputs, logits)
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

    fn generate_streaming(
        &mut self,
        request: &GenerateRequest,
        on_text: &mut dyn FnMut(&str),
    ) -> Result<Generation> {
        Llm::generate_streaming(self, request, on_text)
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

/// The fewest uncached tokens a shared prefix must have for a batch to compute it first
/// ([`Llm::warm_shared_prefixes`]): below that, the extra forward pass is not worth it.
pub const MIN_WARM_TOKENS: usize = 32;

fn common_prefix(a: &[u32], b: &[u32]) -> usize {
    a.iter().zip(b).take_while(|(x, y)| x == y).count()
}
