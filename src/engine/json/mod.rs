//! Schema-constrained JSON decoding: at every step only tokens that keep the output a prefix
//! of a document valid under a JSON Schema are allowed, and the output ends exactly when the
//! document is complete.
//!
//! The grammar engine is llguidance (the one mistral.rs and llama.cpp use): it compiles the
//! schema into a lexer + Earley parser over bytes and maps it onto the vocabulary through a
//! token trie. The pieces:
//!
//! - [`vocab`]: the trie built from the engine's [`Tokenizer`] (text tokens by their bytes,
//!   control tokens as special names), and the tokenizer environment llguidance calls.
//! - [`grammar`]: [`JsonConstraintFactory`] (one per vocabulary) and [`JsonConstraint`], the
//!   [`TokenConstraint`] the decode loop drives (check the sampled token, mask only on
//!   rejection, append forced tokens without sampling).
//! - [`schema`]: supported keywords, the fixed layout (no free whitespace, properties in schema
//!   order), and helpers that narrow a schema at run time (`enum`, `const`, item bounds).
//! - [`generate`]: [`generate_json`] / [`generate_json_value`], which return the parsed
//!   document.

pub mod generate;
pub mod grammar;
pub mod schema;
pub mod vocab;

pub use generate::{
    generate_json, generate_json_value, parse_json_generation, schema_of, JsonGenerationError,
};
pub use grammar::{shared_factory, JsonConstraint, JsonConstraintFactory};
pub use schema::{
    check_supported, restrict_enum, set_const, set_item_bounds, JsonLayout, JsonSchemaError,
    SchemaEditError,
};

use super::constraint::TokenConstraint;
use super::error::Result;
use super::tokenizer::Tokenizer;

/// Compiles `schema` into a constraint over the vocabulary of a model whose output head has
/// `vocab_size` ids and whose output ends at `stop_tokens` (EOS and end-of-turn markers). The
/// per-vocabulary tables are built on the first call and shared afterwards.
pub fn compile_json_schema(
    schema: &serde_json::Value,
    tokenizer: &Tokenizer,
    stop_tokens: &[u32],
    vocab_size: usize,
) -> Result<Box<dyn TokenConstraint>> {
    let factory = shared_factory(tokenizer, stop_tokens, vocab_size)?;
    Ok(Box::new(factory.compile(schema)?))
}
