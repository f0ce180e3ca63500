//! JSON-Schema constraints for decoding (built by the constrained-decoding work).

use super::constraint::TokenConstraint;
use super::error::{EngineError, Result};
use super::tokenizer::Tokenizer;

/// Compiles `schema` into a constraint over `tokenizer`'s vocabulary.
pub fn compile_json_schema(
    _schema: &serde_json::Value,
    _tokenizer: &Tokenizer,
    _vocab_size: usize,
) -> Result<Box<dyn TokenConstraint>> {
    Err(EngineError::Options("JSON-schema constraints are not built yet".into()))
}
