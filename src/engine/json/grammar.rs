//! Compiling a JSON Schema into a [`TokenConstraint`] with llguidance.
//!
//! [`JsonConstraintFactory`] holds what depends only on the model's vocabulary (the token trie
//! and llguidance's per-vocabulary tables); building it walks the whole vocabulary, so it is
//! made once per tokenizer. Each [`JsonConstraintFactory::compile`] then turns one schema into
//! a fresh [`JsonConstraint`]: an llguidance matcher that checks single tokens (the decode
//! loop's fast path), computes full masks when a sampled token is rejected, and reports the
//! tokens the grammar forces.

use super::schema::{check_supported, close_objects, JsonLayout, JsonSchemaError, OPTIONS_KEY};
use super::vocab::EngineTokEnv;
use crate::engine::constraint::{ConstraintError, TokenConstraint};
use crate::engine::tokenizer::Tokenizer;
use llguidance::api::TopLevelGrammar;
use llguidance::{Matcher, ParserFactory};
use serde_json::Value;
use std::sync::{Arc, Mutex, OnceLock};
use toktrie::{InferenceCapabilities, TokEnv};

/// Compiles JSON Schemas into constraints over one model's vocabulary.
pub struct JsonConstraintFactory {
    parsers: ParserFactory,
    layout: JsonLayout,
}

impl JsonConstraintFactory {
    /// Builds the grammar engine's view of a vocabulary: `vocab_size` is the model's output
    /// size (at least the tokenizer's), `stop_tokens` end the output (EOS first), e.g.
    /// [`crate::engine::Llm::stop_tokens`].
    pub fn new(
        tokenizer: &Tokenizer,
        stop_tokens: &[u32],
        vocab_size: usize,
    ) -> Result<JsonConstraintFactory, JsonSchemaError> {
        let env: TokEnv = Arc::new(
            EngineTokEnv::new(tokenizer, stop_tokens, vocab_size)
                .map_err(JsonSchemaError::Vocabulary)?,
        );
        let caps = InferenceCapabilities {
            ff_tokens: true,
            conditional_ff_tokens: false,
            backtrack: false,
            fork: false,
        };
        let slices = llguidance::earley::SlicedBiasComputer::json_slices();
        let mut parsers = ParserFactory::new(&env, caps, &slices)
            .map_err(|e| JsonSchemaError::Vocabulary(e.to_string()))?;
        // Warnings (e.g. oneOf decoded as anyOf) are expected; errors come back as values.
        parsers.quiet();
        Ok(JsonConstraintFactory {
            parsers,
            layout: JsonLayout::default(),
        })
    }

    /// The same factory laying documents out as `layout` (the default is
    /// [`JsonLayout::Spaced`]).
    pub fn with_layout(mut self, layout: JsonLayout) -> JsonConstraintFactory {
        self.layout = layout;
        self
    }

    /// Compiles `schema`: objects that list their properties allow only those (see
    /// [`close_objects`]), in schema order; an `x-guidance` object in the schema overrides
    /// the layout.
    pub fn compile(&self, schema: &Value) -> Result<JsonConstraint, JsonSchemaError> {
        check_supported(schema)?;
        let mut schema = schema.clone();
        close_objects(&mut schema);
        match schema.as_object_mut() {
            Some(map) => {
                if !map.contains_key(OPTIONS_KEY) {
                    map.insert(OPTIONS_KEY.into(), self.layout.compile_options());
                }
            }
            None => {
                return Err(JsonSchemaError::Compile(format!(
                    "the schema must be a JSON object, got `{schema}`"
                )))
            }
        }
        let parser = self
            .parsers
            .create_parser(TopLevelGrammar::from_json_schema(schema))
            .map_err(|e| JsonSchemaError::Compile(e.to_string()))?;
        let matcher = Matcher::new(Ok(parser));
        if let Some(e) = matcher.get_error() {
            return Err(JsonSchemaError::Compile(e));
        }
        Ok(JsonConstraint { matcher })
    }
}

/// One document being decoded under a schema.
pub struct JsonConstraint {
    matcher: Matcher,
}

impl JsonConstraint {
    fn error(&self, what: &str) -> ConstraintError {
        ConstraintError(format!(
            "{what}: {}",
            self.matcher
                .get_error()
                .unwrap_or_else(|| "no reason given".into())
        ))
    }
}

impl TokenConstraint for JsonConstraint {
    fn allows(&mut self, token: u32) -> bool {
        // Validation walks the token's bytes through the lexer and parser without keeping
        // the new state; it also accepts an end token exactly when the document is complete.
        matches!(self.matcher.validate_tokens(&[token]), Ok(1))
    }

    fn fill_mask(&mut self, allowed: &mut [bool]) {
        allowed.fill(false);
        // An error leaves the mask empty; the decode loop then reports that nothing is allowed.
        if let Ok(mask) = self.matcher.compute_mask() {
            mask.iter_set_entries(|t| {
                if let Some(slot) = allowed.get_mut(t) {
                    *slot = true;
                }
            });
        }
    }

    fn allowed_tokens(&mut self, out: &mut Vec<u32>) -> bool {
        out.clear();
        match self.matcher.compute_mask() {
            Ok(mask) => {
                // The bit set is walked in ascending order.
                mask.iter_set_entries(|t| out.push(t as u32));
                true
            }
            // The full-row path reports the error when it masks.
            Err(_) => false,
        }
    }

    fn commit(&mut self, token: u32) -> Result<(), ConstraintError> {
        self.matcher
            .consume_token(token)
            .map_err(|_| self.error(&format!("the grammar rejected token {token}")))
    }

    fn forced_tokens(&mut self) -> Vec<u32> {
        self.matcher.compute_ff_tokens()
    }

    fn is_finished(&self) -> bool {
        self.matcher.is_stopped()
    }
}

/// The factory for a vocabulary, built on first use and shared afterwards. Keyed by the
/// vocabulary's content (every token's bytes, the stop tokens, the output size), so two
/// loads of one model share it and a different model can never get a stale one.
pub fn shared_factory(
    tokenizer: &Tokenizer,
    stop_tokens: &[u32],
    vocab_size: usize,
) -> Result<Arc<JsonConstraintFactory>, JsonSchemaError> {
    /// Distinct vocabularies kept; a process rarely holds more than a couple of models.
    const CAPACITY: usize = 4;
    /// Factories by vocabulary fingerprint.
    type Factories = Mutex<Vec<(u64, Arc<JsonConstraintFactory>)>>;
    static FACTORIES: OnceLock<Factories> = OnceLock::new();
    let key = vocabulary_fingerprint(tokenizer, stop_tokens, vocab_size);
    let cache = FACTORIES.get_or_init(|| Mutex::new(Vec::new()));
    if let Some(found) = lock(cache).iter().find(|(k, _)| *k == key) {
        return Ok(found.1.clone());
    }
    // Built outside the lock: it takes a while for a large vocabulary.
    let factory = Arc::new(JsonConstraintFactory::new(
        tokenizer,
        stop_tokens,
        vocab_size,
    )?);
    let mut entries = lock(cache);
    if let Some(found) = entries.iter().find(|(k, _)| *k == key) {
        return Ok(found.1.clone());
    }
    if entries.len() >= CAPACITY {
        entries.remove(0);
    }
    entries.push((key, factory.clone()));
    Ok(factory)
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // The cache holds only finished factories, so a panic elsewhere cannot leave it torn.
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// A hash of everything the factory is built from. FNV-1a rather than the standard hasher:
/// the input is a few megabytes of short strings, where a per-call hasher setup would dominate.
fn vocabulary_fingerprint(tokenizer: &Tokenizer, stop_tokens: &[u32], vocab_size: usize) -> u64 {
    let mut h = Fnv1a::default();
    h.write(&(vocab_size as u64).to_le_bytes());
    for &t in stop_tokens.iter().chain(&tokenizer.bos) {
        h.write(&t.to_le_bytes());
    }
    for id in 0..tokenizer.vocab_size() as u32 {
        let bytes = tokenizer.token_bytes(id);
        h.write(&(bytes.len() as u32).to_le_bytes());
        h.write(bytes);
        if bytes.is_empty() {
            // Markers go into the trie by name.
            h.write(tokenizer.piece(id).unwrap_or("").as_bytes());
        }
    }
    h.0
}

struct Fnv1a(u64);

impl Default for Fnv1a {
    fn default() -> Self {
        Fnv1a(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv1a {
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0 ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
}
