//! Typed JSON generation: put a schema on a chat request, decode under it, parse the document.

use crate::engine::chat::Message;
use crate::engine::error::EngineError;
use crate::engine::llm::{GenerateOptions, GenerateRequest, Generation, StopReason, TextGenerator};
use schemars::JsonSchema;
use serde::de::DeserializeOwned;
use serde_json::Value;

/// Why no document came back.
#[derive(Debug, thiserror::Error)]
pub enum JsonGenerationError {
    #[error(transparent)]
    Engine(#[from] EngineError),
    #[error(
        "the JSON document was cut off ({stop_reason:?}) after {tokens} tokens: `{text}`; raise \
         max_tokens or bound the schema (maxLength, maxItems, enum)"
    )]
    Incomplete {
        stop_reason: StopReason,
        tokens: usize,
        text: String,
    },
    #[error("the generated text is not JSON ({source}): `{text}`")]
    NotJson {
        text: String,
        #[source]
        source: serde_json::Error,
    },
    #[error("the generated document does not fit the Rust type ({source}): {document}")]
    WrongShape {
        document: Value,
        #[source]
        source: serde_json::Error,
    },
}

/// The JSON Schema `schemars` derives for `T`.
pub fn schema_of<T: JsonSchema>() -> Value {
    schemars::schema_for!(T).to_value()
}

/// Generates a reply to `messages` constrained to `T`'s schema and deserializes it.
pub fn generate_json<T: DeserializeOwned + JsonSchema>(
    generator: &mut dyn TextGenerator,
    messages: &[Message],
    options: GenerateOptions,
) -> Result<T, JsonGenerationError> {
    let document = generate_json_value(generator, messages, &schema_of::<T>(), options)?;
    serde_json::from_value(document.clone())
        .map_err(|source| JsonGenerationError::WrongShape { document, source })
}

/// Generates a reply to `messages` constrained to a run-time `schema` (e.g. one narrowed with
/// [`super::restrict_enum`]); any schema already in `options` is replaced.
pub fn generate_json_value(
    generator: &mut dyn TextGenerator,
    messages: &[Message],
    schema: &Value,
    mut options: GenerateOptions,
) -> Result<Value, JsonGenerationError> {
    options.json_schema = Some(schema.clone());
    let generation = generator.generate(&GenerateRequest::chat(messages.to_vec(), options))?;
    parse_json_generation(&generation)
}

/// The document of a generation that ran under a JSON Schema (for callers that batch their
/// own requests): an error unless the grammar completed it.
pub fn parse_json_generation(generation: &Generation) -> Result<Value, JsonGenerationError> {
    let stop_reason = generation.stats.stop_reason;
    if stop_reason != StopReason::ConstraintComplete {
        return Err(JsonGenerationError::Incomplete {
            stop_reason,
            tokens: generation.stats.generated_tokens,
            text: generation.text.clone(),
        });
    }
    serde_json::from_str(&generation.text).map_err(|source| JsonGenerationError::NotJson {
        text: generation.text.clone(),
        source,
    })
}
