//! The call trace: one [`CallRecord`] per model call the pipeline made, written as one JSON
//! line each by `retask transfer --trace FILE`. A call that several variants of a pair shared
//! (the same rendered prompt, model and seed) is made, and recorded, once, with every variant
//! that used it.

use super::stages::Stage;
use super::variant::Variant;
use crate::engine::{Generation, Message};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use serde_json::Value;

/// One model call.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CallRecord {
    /// The task's id (the pair id for dataset pairs).
    pub task: Option<String>,
    pub stage: Stage,
    /// 0 for a first Φts or decomposition, n for the n-th refinement round.
    pub round: usize,
    /// The variants whose chain made this exact call.
    pub variants: Vec<Variant>,
    pub model: String,
    /// The rendered prompt: the system and user messages.
    #[schemars(with = "Vec<MessageSchema>")]
    pub messages: Vec<Message>,
    /// The JSON Schema the output was decoded under (with `retask generate --json-schema`
    /// and the messages, the call can be replayed).
    pub schema: Value,
    /// The raw text the model produced.
    pub output: String,
    /// The parsed document, when the output parsed.
    pub parsed: Option<Value>,
    /// Why the output was not usable, when it was not.
    pub error: Option<String>,
    pub prompt_tokens: usize,
    /// Prompt tokens whose keys and values came from the engine's prefix cache.
    pub reused_prompt_tokens: usize,
    /// Tokens decoded (sampled or forced).
    pub generated_tokens: usize,
    /// Of those, tokens the grammar forced.
    pub forced_tokens: usize,
    pub prompt_seconds: f64,
    pub decode_seconds: f64,
    /// How many requests were decoded together with this one (1 = alone).
    pub batch: usize,
}

/// The JSON shape of a chat message in traces.
#[derive(JsonSchema)]
#[allow(dead_code)]
struct MessageSchema {
    /// `system`, `user` or `assistant`.
    role: String,
    content: String,
}

impl CallRecord {
    /// The seconds the call took (prompt processing and decoding of its batch steps).
    pub fn seconds(&self) -> f64 {
        self.prompt_seconds + self.decode_seconds
    }

    pub(crate) fn from_generation(
        generation: &Generation,
        stage: Stage,
        round: usize,
        messages: Vec<Message>,
        schema: Value,
        model: &str,
        batch: usize,
    ) -> CallRecord {
        let s = &generation.stats;
        CallRecord {
            task: None,
            stage,
            round,
            variants: Vec::new(),
            model: model.to_owned(),
            messages,
            schema,
            output: generation.text.clone(),
            parsed: None,
            error: None,
            prompt_tokens: s.prompt_tokens,
            reused_prompt_tokens: s.reused_prompt_tokens,
            generated_tokens: s.generated_tokens,
            forced_tokens: s.forced_tokens,
            prompt_seconds: s.prompt_seconds,
            decode_seconds: s.decode_seconds,
            batch,
        }
    }
}
