//! The decode loop, one forward pass at a time, for a changing set of sequences.
//!
//! A [`Session`] holds the running sequences of one model. Sequences join with
//! [`Session::add`] while others are running, [`Session::step`] runs one batched forward pass
//! over every live sequence (new prompts, or prompt chunks, and one new token or a run of
//! grammar-forced tokens per decoding sequence) and reports what happened as [`Event`]s: text
//! deltas, finished generations, failures. [`Session::cancel`] drops a sequence at once (a
//! disconnected client frees its slot). This is continuous batching: the weights are streamed
//! from memory once per step for all live sequences, whenever they started.
//!
//! [`Llm::generate_streaming`] and [`Llm::generate_batch`] are thin loops over a session, so
//! there is one decode loop in the engine.
//!
//! Invariants a caller can rely on:
//! - text in [`Event::Text`] is complete UTF-8 and never part of a stop string: text that could
//!   still become one is held back until it cannot (and then streamed) or does (and is cut);
//!   the concatenated deltas of a sequence equal its [`Generation::text`];
//! - a sequence that reaches `max_tokens` (or its grammar's end) finishes in the step that
//!   produced its last token: no forward pass runs for a token nobody will use;
//! - a failure of one sequence (its grammar allows no token, its options are invalid) ends that
//!   sequence with [`Event::Failed`]; the others go on;
//! - a finished, failed or cancelled sequence's KV cache returns to the model's prefix cache;
//! - a greedy sequence under a grammar gets the same tokens whether or not the model computed
//!   only the logits of the tokens its grammar allows ([`Llm::set_sparse_logits`]; a step where
//!   a key or an enum value comes allows a few dozen of a vocabulary's 50,000–260,000).

use super::constraint::TokenConstraint;
use super::error::{EngineError, Result};
use super::kv_cache::KvCache;
use super::llm::{GenerateOptions, GenerateRequest, Generation, GenerationStats, Llm, StopReason};
use super::models::{Logits, SeqInput};
use super::sampler::Sampler;
use super::tokenizer::{TextStream, Tokenizer};
use std::time::Instant;

/// A sequence's handle in its session (unique within the session).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct SeqId(pub u64);

/// What one step did to one sequence.
#[derive(Debug)]
pub enum Event {
    /// New output text: complete UTF-8, never part of a stop string.
    Text { id: SeqId, text: String },
    /// The sequence ended; its state is freed. `generation.text` is the whole output.
    Finished { id: SeqId, generation: Generation },
    /// The sequence could not go on (e.g. its grammar allowed no token); its state is freed.
    Failed { id: SeqId, error: EngineError },
}

/// A set of sequences decoded together on one model.
pub struct Session<'m> {
    llm: &'m mut Llm,
    seqs: Vec<Running>,
    next_id: u64,
    prefill_chunk: usize,
    logits: Logits,
    allowed: Vec<bool>,
    /// Whether sequences may ask for only their allowed tokens' logits ([`Llm::sparse_logits`]).
    sparse_logits: bool,
}

impl<'m> Session<'m> {
    pub(crate) fn new(llm: &'m mut Llm) -> Session<'m> {
        let vocab = llm.info().vocab_size;
        let sparse_logits = llm.sparse_logits();
        Session {
            llm,
            seqs: Vec::new(),
            next_id: 0,
            prefill_chunk: usize::MAX,
            logits: Logits::default(),
            allowed: vec![false; vocab],
            sparse_logits,
        }
    }

    /// The model this session runs on (for tokenizing, templates, model information).
    pub fn llm(&self) -> &Llm {
        self.llm
    }

    /// Feeds prompts in pieces of at most `tokens` per step (default: whole prompts), so that a
    /// long prompt joining a running batch delays the other sequences' next token by one chunk
    /// instead of by the whole prompt.
    pub fn set_prefill_chunk(&mut self, tokens: usize) {
        self.prefill_chunk = tokens.max(1);
    }

    /// Number of live sequences.
    pub fn len(&self) -> usize {
        self.seqs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.seqs.is_empty()
    }

    /// The live sequences' ids, in the order they were added.
    pub fn ids(&self) -> Vec<SeqId> {
        self.seqs.iter().map(|s| s.id).collect()
    }

    /// Adds a sequence; it takes part from the next [`Self::step`]. Fails without adding
    /// anything if the request is invalid (bad options, empty or over-long prompt, unsupported
    /// schema).
    pub fn add(&mut self, request: &GenerateRequest) -> Result<SeqId> {
        let options = request.options.clone();
        options.sampling.validate().map_err(EngineError::Options)?;
        let ctx = self.llm.info().context_length;
        let tokens = self.llm.prompt_tokens(&request.prompt)?;
        if tokens.is_empty() {
            return Err(EngineError::Options("the prompt is empty".into()));
        }
        if tokens.len() >= ctx {
            return Err(EngineError::ContextOverflow {
                prompt_tokens: tokens.len(),
                context_length: ctx,
            });
        }
        let vocab = self.llm.info().vocab_size;
        if let Some(&bad) = tokens.iter().find(|&&t| t as usize >= vocab) {
            return Err(EngineError::Options(format!(
                "prompt token id {bad} is outside the model's vocabulary ({vocab} tokens)"
            )));
        }
        let constraint = match &options.json_schema {
            Some(schema) => Some(super::json::compile_json_schema(
                schema,
                self.llm.tokenizer(),
                self.llm.stop_tokens(),
                vocab,
            )?),
            None => None,
        };
        let (cache, reused) = self.llm.checkout_cache(&tokens);
        let id = SeqId(self.next_id);
        self.next_id += 1;
        let stop_scan = StopScan::new(&options.stop_strings);
        self.seqs.push(Running {
            id,
            pending: tokens[reused..].to_vec(),
            prompt_len: tokens.len(),
            history: tokens,
            reused,
            cache,
            sampler: Sampler::new(options.sampling.clone()),
            constraint,
            stream: TextStream::default(),
            text: String::new(),
            streamed: 0,
            stop_scan,
            generated: Vec::new(),
            forced: 0,
            prompt_seconds: 0.0,
            decode_seconds: 0.0,
            constraint_seconds: 0.0,
            constraint_us: Vec::new(),
            wanted: None,
            look_ahead: false,
            may_look_ahead: self.sparse_logits,
            sparse_logit_tokens: 0,
            options,
        });
        Ok(id)
    }

    /// Ends a sequence now, returning what it generated so far (stop reason
    /// [`StopReason::Cancelled`]); `None` if no live sequence has this id.
    pub fn cancel(&mut self, id: SeqId) -> Option<Generation> {
        let at = self.seqs.iter().position(|s| s.id == id)?;
        let seq = self.seqs.remove(at);
        Some(self.retire(seq, StopReason::Cancelled).1)
    }

    /// Runs one forward pass over every live sequence and returns what happened. With no live
    /// sequences it does nothing. An `Err` means the forward pass itself failed (the sequences
    /// are left as they were).
    pub fn step(&mut self) -> Result<Vec<Event>> {
        let mut events = Vec::new();
        if self.seqs.is_empty() {
            return Ok(events);
        }
        let ctx = self.llm.info().context_length;
        // Each sequence feeds its pending tokens, a prompt at most `prefill_chunk` at a time;
        // logits are computed only for those whose pending input is then used up.
        let chunk = self.prefill_chunk;
        let feeds: Vec<usize> = self
            .seqs
            .iter()
            .map(|s| s.pending.len().min(chunk))
            .collect();
        let started = Instant::now();
        {
            let mut inputs: Vec<SeqInput<'_>> = self
                .seqs
                .iter_mut()
                .zip(&feeds)
                .map(|(s, &n)| SeqInput {
                    tokens: &s.pending[..n],
                    logits: n == s.pending.len(),
                    wanted: s.wanted.as_deref().filter(|_| n == s.pending.len()),
                    cache: &mut s.cache,
                })
                .collect();
            self.llm.forward(&mut inputs, &mut self.logits)?;
        }
        let forward_seconds = started.elapsed().as_secs_f64();
        let mut finished: Vec<(usize, Option<StopReason>, Option<EngineError>)> = Vec::new();
        let mut logits_row = 0;
        for (i, seq) in self.seqs.iter_mut().enumerate() {
            let fed = feeds[i];
            let in_prompt = seq.generated.is_empty() && seq.forced == 0;
            if in_prompt {
                seq.prompt_seconds += forward_seconds;
            } else {
                seq.decode_seconds += forward_seconds;
            }
            seq.pending.drain(..fed);
            if !seq.pending.is_empty() {
                // Mid-prompt chunk: no logits.
                continue;
            }
            let step_started = Instant::now();
            let Some(row) = self.logits.row_mut(logits_row) else {
                finished.push((
                    i,
                    None,
                    Some(EngineError::Options(format!(
                        "the forward pass returned {logits_row} rows of logits, fewer than the \
                         sequences that asked for them"
                    ))),
                ));
                continue;
            };
            logits_row += 1;
            let vocab = row.len().min(self.allowed.len());
            let outcome = seq.advance(
                &mut row[..vocab],
                &mut self.allowed[..vocab],
                self.llm.tokenizer(),
                self.llm.stop_tokens(),
                ctx,
            );
            seq.decode_seconds += step_started.elapsed().as_secs_f64();
            match outcome {
                Ok((text, stop)) => {
                    if !text.is_empty() {
                        events.push(Event::Text { id: seq.id, text });
                    }
                    if stop.is_some() {
                        finished.push((i, stop, None));
                    }
                }
                Err(e) => finished.push((i, None, Some(e))),
            }
        }
        for (i, stop, error) in finished.into_iter().rev() {
            let seq = self.seqs.remove(i);
            let id = seq.id;
            match error {
                Some(error) => {
                    self.retire(seq, StopReason::Cancelled);
                    events.push(Event::Failed { id, error });
                }
                None => {
                    let (tail, generation) =
                        self.retire(seq, stop.expect("a stop reason or an error"));
                    if !tail.is_empty() {
                        events.push(Event::Text { id, text: tail });
                    }
                    events.push(Event::Finished { id, generation });
                }
            }
        }
        // Finished sequences were removed back to front; report them in id order.
        events.sort_by_key(|e| match e {
            Event::Text { id, .. } => (*id, 0),
            Event::Finished { id, .. } | Event::Failed { id, .. } => (*id, 1),
        });
        Ok(events)
    }

    /// Frees a sequence: its cache goes back to the prefix cache. Returns the text not streamed
    /// yet (held back for a stop string that did not come) and the generation.
    fn retire(&mut self, mut seq: Running, stop_reason: StopReason) -> (String, Generation) {
        let tail = seq.stream.finish();
        seq.text.push_str(&tail);
        let unsent = seq.text[seq.streamed..].to_owned();
        let generated_tokens = seq.generated.len();
        let generation = Generation {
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
                sparse_logit_tokens: seq.sparse_logit_tokens,
                stop_reason,
            },
        };
        // The cache holds the keys/values of the tokens fed so far: history minus what is
        // still pending (the last sampled token is never fed).
        let mut history = seq.history;
        history.truncate(seq.cache.len());
        self.llm.checkin_cache(history, seq.cache);
        (unsent, generation)
    }
}

impl Drop for Session<'_> {
    /// Live sequences' caches go back to the prefix cache.
    fn drop(&mut self) {
        for seq in std::mem::take(&mut self.seqs) {
            self.retire(seq, StopReason::Cancelled);
        }
    }
}

/// The state of one live sequence.
struct Running {
    id: SeqId,
    options: GenerateOptions,
    /// Prompt and generated tokens.
    history: Vec<u32>,
    prompt_len: usize,
    reused: usize,
    cache: KvCache,
    /// Tokens to feed in coming forward passes (the rest of the prompt, or the new tokens).
    pending: Vec<u32>,
    sampler: Sampler,
    constraint: Option<Box<dyn TokenConstraint>>,
    stream: TextStream,
    /// Output text so far (complete UTF-8), cut at a stop string once one appears.
    text: String,
    /// How much of `text` has been streamed out.
    streamed: usize,
    stop_scan: StopScan,
    generated: Vec<u32>,
    forced: usize,
    prompt_seconds: f64,
    decode_seconds: f64,
    constraint_seconds: f64,
    constraint_us: Vec<f32>,
    /// The tokens the grammar allows at the next position, when they are few enough that
    /// the model computes only their logits (greedy decoding only: see [`Running::plan_next`]).
    wanted: Option<Vec<u32>>,
    /// Whether to ask the grammar for the next position's tokens before the forward pass.
    look_ahead: bool,
    /// Whether this session computes sparse logits at all.
    may_look_ahead: bool,
    sparse_logit_tokens: usize,
}

impl Running {
    /// Consumes the logits of the last fed position: picks the next token (and any tokens the
    /// grammar forces after it) or decides to stop. Returns the text that can be streamed now
    /// and, if the sequence is done, why.
    fn advance(
        &mut self,
        logits: &mut [f32],
        allowed: &mut [bool],
        tokenizer: &Tokenizer,
        stop_tokens: &[u32],
        ctx: usize,
    ) -> Result<(String, Option<StopReason>)> {
        if self.constraint.as_ref().is_some_and(|c| c.is_finished()) {
            return Ok((String::new(), Some(StopReason::ConstraintComplete)));
        }
        if self.generated.len() >= self.options.max_tokens {
            return Ok((String::new(), Some(StopReason::MaxTokens)));
        }
        if self.wanted.is_some() {
            self.sparse_logit_tokens += 1;
        }
        // Ids the model has but the tokenizer does not (padded output heads) are never valid.
        for l in logits.iter_mut().skip(tokenizer.vocab_size()) {
            *l = f32::NEG_INFINITY;
        }
        if self.options.ignore_eos {
            for &t in stop_tokens {
                if let Some(l) = logits.get_mut(t as usize) {
                    *l = f32::NEG_INFINITY;
                }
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
                if !allowed.get(token as usize).copied().unwrap_or(false) {
                    return Err(EngineError::Constraint(super::constraint::ConstraintError(
                        "the grammar allows no token at this point".into(),
                    )));
                }
            }
            c.commit(token)?;
            let secs = started.elapsed().as_secs_f64();
            self.constraint_seconds += secs;
            self.constraint_us.push((secs * 1e6) as f32);
        }
        if stop_tokens.contains(&token) && !self.options.ignore_eos {
            let reason = if self.constraint.is_some() {
                StopReason::ConstraintComplete
            } else {
                StopReason::EndOfTurn
            };
            return Ok((String::new(), Some(reason)));
        }
        let mut new_tokens = vec![token];
        if let Some(c) = self.constraint.as_mut() {
            if !c.is_finished() {
                let started = Instant::now();
                let room = self
                    .options
                    .max_tokens
                    .saturating_sub(self.generated.len() + 1);
                for f in c.forced_tokens().into_iter().take(room) {
                    c.commit(f)?;
                    self.sampler.skip_draw();
                    new_tokens.push(f);
                    self.forced += 1;
                }
                self.constraint_seconds += started.elapsed().as_secs_f64();
            }
        }
        let before = self.text.len();
        for &t in &new_tokens {
            self.history.push(t);
            self.generated.push(t);
            self.text
                .push_str(&self.stream.push(&tokenizer.display_bytes(t)));
        }
        if let Some(at) = self.stop_scan.find(&self.text, before) {
            self.text.truncate(at);
            let out = self.text[self.streamed.min(at)..].to_owned();
            self.streamed = self.text.len();
            return Ok((out, Some(StopReason::StopString)));
        }
        // Stream everything that cannot be the start of a stop string.
        let safe = self.text.len() - self.stop_scan.held_back(&self.text);
        let out = self.text[self.streamed..safe.max(self.streamed)].to_owned();
        self.streamed = safe.max(self.streamed);
        let stop = if self.constraint.as_ref().is_some_and(|c| c.is_finished()) {
            Some(StopReason::ConstraintComplete)
        } else if self.generated.len() >= self.options.max_tokens {
            Some(StopReason::MaxTokens)
        } else if self.cache.len() + self.pending.len() + new_tokens.len() >= ctx {
            Some(StopReason::ContextFull)
        } else {
            None
        };
        if stop.is_none() {
            self.look_ahead |= new_tokens.len() > 1;
            self.pending = new_tokens;
            self.plan_next(allowed.len());
        }
        Ok((out, stop))
    }

    /// Decides which logits the next forward pass must compute for this sequence: all, or,
    /// under greedy decoding, only the few tokens the grammar allows at the next position.
    /// Greedy picks the best allowed token either way (the argmax of the full row, if the
    /// grammar allows it, is the best allowed one; otherwise the loop masks and takes the best
    /// allowed), so the output is the same bit for bit. Sampling at a temperature draws from the
    /// full row first (see [`super::constraint`]), so it always gets the full row.
    ///
    /// Listing the allowed tokens costs a mask computation, which the full-row path needs only
    /// when the sampled token is rejected, and inside free text nearly every token is allowed.
    /// So the sequence looks ahead only after the grammar forced tokens (a structure boundary:
    /// a key, `", "`) or while the last look-ahead found few tokens.
    fn plan_next(&mut self, vocab: usize) {
        self.wanted = None;
        let greedy = self.sampler.options().temperature == 0.0;
        let ask = greedy && self.look_ahead && self.may_look_ahead;
        let Some(c) = self.constraint.as_mut().filter(|_| ask) else {
            return;
        };
        let started = Instant::now();
        let mut ids = Vec::new();
        let few = c.allowed_tokens(&mut ids) && ids.len() * SPARSE_LOGITS_SHARE <= vocab;
        self.look_ahead = few;
        if few {
            self.wanted = Some(ids);
        }
        let secs = started.elapsed().as_secs_f64();
        self.constraint_seconds += secs;
        if let Some(last) = self.constraint_us.last_mut() {
            *last += (secs * 1e6) as f32;
        }
    }
}

/// A sequence asks for only the allowed tokens' logits when at most 1 / this share of the
/// vocabulary is allowed: then they lie in at most a quarter of the output head's groups of
/// 16 rows, the share at which the model computes a row sparsely (`SPARSE_HEAD_SHARE`).
const SPARSE_LOGITS_SHARE: usize = 64;

/// Finds stop strings in a growing text without rescanning it: each search starts just far
/// enough before the new text to catch a stop string that straddles the boundary.
struct StopScan {
    stops: Vec<String>,
    /// Longest stop string, in bytes.
    longest: usize,
}

impl StopScan {
    fn new(stops: &[String]) -> StopScan {
        let stops: Vec<String> = stops.iter().filter(|s| !s.is_empty()).cloned().collect();
        let longest = stops.iter().map(|s| s.len()).max().unwrap_or(0);
        StopScan { stops, longest }
    }

    /// The byte offset of the earliest stop string that ends after `old_len` (the text before
    /// this step had none).
    fn find(&self, text: &str, old_len: usize) -> Option<usize> {
        if self.stops.is_empty() {
            return None;
        }
        let mut from = old_len.saturating_sub(self.longest - 1);
        while !text.is_char_boundary(from) {
            from -= 1;
        }
        self.stops
            .iter()
            .filter_map(|s| text[from..].find(s.as_str()).map(|at| from + at))
            .min()
    }

    /// How many bytes at the end of `text` are a proper prefix of some stop string (and must
    /// not be streamed yet).
    fn held_back(&self, text: &str) -> usize {
        let max = self.longest.saturating_sub(1).min(text.len());
        (1..=max)
            .rev()
            .find(|&k| {
                let start = text.len() - k;
                text.is_char_boundary(start)
                    && self
                        .stops
                        .iter()
                        .any(|s| s.len() > k && s.as_bytes().starts_with(&text.as_bytes()[start..]))
            })
            .unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::StopScan;

    /// Streams `pieces` through the stop-string logic as the decode loop does; returns the
    /// streamed deltas and the final text.
    fn stream(stops: &[&str], pieces: &[&str]) -> (Vec<String>, String, bool) {
        let scan = StopScan::new(&stops.iter().map(|s| s.to_string()).collect::<Vec<_>>());
        let (mut text, mut streamed, mut out) = (String::new(), 0usize, Vec::new());
        for p in pieces {
            let before = text.len();
            text.push_str(p);
            if let Some(at) = scan.find(&text, before) {
                text.truncate(at);
                out.push(text[streamed.min(at)..].to_owned());
                return (out, text, true);
            }
            let safe = text.len() - scan.held_back(&text);
            out.push(text[streamed..safe.max(streamed)].to_owned());
            streamed = safe.max(streamed);
        }
        out.push(text[streamed..].to_owned());
        (out, text, false)
    }

    #[test]
    fn a_stop_string_split_across_tokens_is_never_streamed() {
        let (deltas, text, stopped) = stream(&["</end>"], &["Hello ", "wor", "ld<", "/en", "d>!"]);
        assert!(stopped);
        assert_eq!(text, "Hello world");
        assert_eq!(deltas.concat(), "Hello world");
        assert!(deltas.iter().all(|d| !d.contains('<')), "{deltas:?}");
    }

    #[test]
    fn a_false_start_is_streamed_once_it_cannot_match() {
        let (deltas, text, stopped) = stream(&["STOP"], &["a S", "T", "x and more"]);
        assert!(!stopped);
        assert_eq!(text, "a STx and more");
        assert_eq!(deltas, ["a ", "", "STx and more", ""]);
    }

    #[test]
    fn the_earliest_of_several_stop_strings_wins() {
        let (_, text, stopped) = stream(&["bb", "abc"], &["xxab", "c bb"]);
        assert!(stopped);
        assert_eq!(text, "xx");
    }

    #[test]
    fn each_search_reads_only_the_new_text_and_the_overlap_before_it() {
        let scan = StopScan::new(&["STOP".to_string()]);
        // A stop string wholly inside the text searched before is not looked at again (a
        // stream stops at the first one, so none can be there): the search starts three
        // bytes (the longest stop string less one) before the new text.
        let text = format!("{}STOP{}", "x".repeat(1000), "y".repeat(1000));
        assert_eq!(scan.find(&text, text.len() - 1), None);
        assert_eq!(scan.find(&text, 1004), None);
        assert_eq!(scan.find(&text, 1003), Some(1000));
        assert_eq!(scan.find(&text, 1001), Some(1000));
        // What is held back depends only on the last few bytes, however long the text.
        assert_eq!(scan.held_back(&format!("{text}ST")), 2);
        assert_eq!(scan.held_back(&format!("{text}SX")), 0);
    }

    #[test]
    fn multibyte_text_is_cut_on_character_boundaries() {
        let (deltas, text, stopped) = stream(&["é!"], &["café", " ", "é", "!"]);
        assert!(stopped);
        assert_eq!(text, "café ");
        assert_eq!(deltas.concat(), "café ");
    }
}
