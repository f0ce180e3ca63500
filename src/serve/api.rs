//! The OpenAI API's request and response shapes, as far as this server implements them, and
//! their translation to and from the engine's types.
//!
//! Requests are read leniently where OpenAI's clients send extras (unknown fields are
//! ignored), and strictly where ignoring a field would change the answer (`n > 1`, tools,
//! log-probabilities, images, penalties are refused with a 400 that names the field).

use super::error::ApiError;
use crate::engine::chat::Message;
use crate::engine::llm::{GenerateOptions, StopReason};
use crate::engine::SamplingOptions;
use serde::{Deserialize, Serialize};
use serde_json::Value;

/// `POST /v1/chat/completions`.
#[derive(Debug, Deserialize)]
pub struct ChatRequest {
    pub model: String,
    pub messages: Vec<ChatMessage>,
    #[serde(default)]
    pub max_tokens: Option<u64>,
    /// The newer name of `max_tokens`.
    #[serde(default)]
    pub max_completion_tokens: Option<u64>,
    #[serde(default)]
    pub temperature: Option<f32>,
    #[serde(default)]
    pub top_p: Option<f32>,
    /// Not in OpenAI's API; vLLM and llama.cpp take it.
    #[serde(default)]
    pub top_k: Option<usize>,
    /// Not in OpenAI's API; vLLM takes it.
    #[serde(default)]
    pub repetition_penalty: Option<f32>,
    /// Not in OpenAI's API; vLLM and llama.cpp take it (benchmarks that need a fixed length).
    #[serde(default)]
    pub ignore_eos: bool,
    #[serde(default)]
    pub seed: Option<i64>,
    #[serde(default)]
    pub stop: Option<StopField>,
    #[serde(default)]
    pub stream: bool,
    #[serde(default)]
    pub stream_options: Option<StreamOptions>,
    #[serde(default)]
    pub response_format: Option<ResponseFormat>,
    #[serde(default)]
    pub n: Option<u32>,
    #[serde(default)]
    pub frequency_penalty: Option<f32>,
    #[serde(default)]
    pub presence_penalty: Option<f32>,
    #[serde(default)]
    pub logprobs: Option<bool>,
    #[serde(default)]
    pub tools: Option<Vec<Value>>,
    #[serde(default)]
    pub functions: Option<Vec<Value>>,
}

#[derive(Debug, Deserialize)]
pub struct ChatMessage {
    pub role: String,
    #[serde(default)]
    pub content: Option<Content>,
}

/// Message content: a string, or a list of parts of which only text parts are supported.
#[derive(Debug, Deserialize)]
#[serde(untagged)]
pub enum Content {
    Text(String),
    Parts(Vec<ContentPart>),
}

#[derive(Debug, Deserialize)]
pub struct ContentPart {
    #[serde(rename = "type")]
    pub kind: String,
    #[serde(default)]
    pub text: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(untagged)]
pub enum StopField {
    One(String),
    Many(Vec<String>),
}

#[derive(Debug, Deserialize)]
pub struct StreamOptions {
    #[serde(default)]
    pub include_usage: bool,
}

#[derive(Debug, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ResponseFormat {
    Text,
    JsonObject,
    JsonSchema { json_schema: JsonSchemaFormat },
}

#[derive(Debug, Deserialize)]
pub struct JsonSchemaFormat {
    #[serde(default)]
    pub name: Option<String>,
    #[serde(default)]
    pub schema: Option<Value>,
    #[serde(default)]
    pub strict: Option<bool>,
}

/// The most stop strings a request may carry (OpenAI's limit).
const MAX_STOP_STRINGS: usize = 4;

impl ChatRequest {
    /// The conversation as engine messages.
    pub fn engine_messages(&self) -> Result<Vec<Message>, ApiError> {
        if self.messages.is_empty() {
            return Err(ApiError::invalid("`messages` is empty", Some("messages")));
        }
        self.messages
            .iter()
            .enumerate()
            .map(|(i, m)| {
                let content = match &m.content {
                    None => String::new(),
                    Some(Content::Text(text)) => text.clone(),
                    Some(Content::Parts(parts)) => {
                        let mut text = String::new();
                        for (j, part) in parts.iter().enumerate() {
                            match (part.kind.as_str(), &part.text) {
                                ("text", Some(t)) => text.push_str(t),
                                (kind, _) => {
                                    return Err(ApiError::invalid(
                                        format!(
                                            "content part of type `{kind}` is not supported: \
                                             this server takes text only"
                                        ),
                                        Some(&format!("messages[{i}].content[{j}]")),
                                    ))
                                }
                            }
                        }
                        text
                    }
                };
                match m.role.as_str() {
                    "system" | "developer" => Ok(Message::system(content)),
                    "user" => Ok(Message::user(content)),
                    "assistant" => Ok(Message::assistant(content)),
                    other => Err(ApiError::invalid(
                        format!(
                            "role `{other}` is not supported; use system, developer, user or \
                             assistant (tool calls are not supported)"
                        ),
                        Some(&format!("messages[{i}].role")),
                    )),
                }
            })
            .collect()
    }

    /// The generation options, with `max_tokens` defaulted to and bounded by `max_tokens_limit`.
    pub fn engine_options(&self, max_tokens_limit: usize) -> Result<GenerateOptions, ApiError> {
        if self.n.is_some_and(|n| n != 1) {
            return Err(ApiError::invalid("only n = 1 is supported", Some("n")));
        }
        for (name, value) in [
            ("frequency_penalty", self.frequency_penalty),
            ("presence_penalty", self.presence_penalty),
        ] {
            if value.is_some_and(|v| v != 0.0) {
                return Err(ApiError::invalid(
                    format!("`{name}` is not supported; use `repetition_penalty`"),
                    Some(name),
                ));
            }
        }
        if self.logprobs == Some(true) {
            return Err(ApiError::invalid(
                "log-probabilities are not supported",
                Some("logprobs"),
            ));
        }
        if self.tools.as_ref().is_some_and(|t| !t.is_empty())
            || self.functions.as_ref().is_some_and(|f| !f.is_empty())
        {
            return Err(ApiError::invalid(
                "tools and function calling are not supported; use response_format json_schema",
                Some("tools"),
            ));
        }
        let max_tokens = match self.max_completion_tokens.or(self.max_tokens) {
            None => max_tokens_limit,
            Some(0) => {
                return Err(ApiError::invalid(
                    "max_tokens must be at least 1",
                    Some("max_tokens"),
                ))
            }
            Some(n) if n > max_tokens_limit as u64 => {
                return Err(ApiError::invalid(
                    format!("max_tokens is {n}, above this server's limit of {max_tokens_limit}"),
                    Some("max_tokens"),
                ))
            }
            Some(n) => n as usize,
        };
        let temperature = self.temperature.unwrap_or(1.0);
        if !(0.0..=2.0).contains(&temperature) {
            return Err(ApiError::invalid(
                format!("temperature must be between 0 and 2, got {temperature}"),
                Some("temperature"),
            ));
        }
        let top_p = self.top_p.unwrap_or(1.0);
        if !(top_p > 0.0 && top_p <= 1.0) {
            return Err(ApiError::invalid(
                format!("top_p must be in (0, 1], got {top_p}"),
                Some("top_p"),
            ));
        }
        let repetition_penalty = self.repetition_penalty.unwrap_or(1.0);
        if !(repetition_penalty > 0.0 && repetition_penalty.is_finite()) {
            return Err(ApiError::invalid(
                format!("repetition_penalty must be > 0, got {repetition_penalty}"),
                Some("repetition_penalty"),
            ));
        }
        let stop_strings = match &self.stop {
            None => Vec::new(),
            Some(StopField::One(s)) => vec![s.clone()],
            Some(StopField::Many(v)) => v.clone(),
        };
        if stop_strings.len() > MAX_STOP_STRINGS {
            return Err(ApiError::invalid(
                format!("at most {MAX_STOP_STRINGS} stop strings are allowed"),
                Some("stop"),
            ));
        }
        if stop_strings.iter().any(String::is_empty) {
            return Err(ApiError::invalid(
                "stop strings must not be empty",
                Some("stop"),
            ));
        }
        // Without a seed OpenAI's sampling is not repeatable; neither is ours.
        let seed = match self.seed {
            Some(s) => s as u64,
            None => rand::random(),
        };
        Ok(GenerateOptions {
            max_tokens,
            sampling: SamplingOptions {
                temperature,
                top_k: self.top_k.unwrap_or(0),
                top_p,
                repetition_penalty,
                seed,
                ..SamplingOptions::default()
            },
            stop_strings,
            json_schema: self.json_schema()?,
            ignore_eos: self.ignore_eos,
        })
    }

    /// The schema `response_format` asks for, checked against what the grammar supports.
    fn json_schema(&self) -> Result<Option<Value>, ApiError> {
        let schema = match &self.response_format {
            None | Some(ResponseFormat::Text) => return Ok(None),
            // Any JSON object (OpenAI's JSON mode).
            Some(ResponseFormat::JsonObject) => serde_json::json!({"type": "object"}),
            Some(ResponseFormat::JsonSchema { json_schema }) => match &json_schema.schema {
                Some(schema) => schema.clone(),
                None => {
                    return Err(ApiError::invalid(
                        "response_format.json_schema.schema is missing",
                        Some("response_format.json_schema.schema"),
                    ))
                }
            },
        };
        crate::engine::json::check_supported(&schema).map_err(|e| {
            ApiError::invalid(
                format!("response_format: {e}"),
                Some("response_format.json_schema.schema"),
            )
        })?;
        Ok(Some(schema))
    }

    pub fn include_usage_in_stream(&self) -> bool {
        self.stream_options
            .as_ref()
            .is_some_and(|o| o.include_usage)
    }
}

/// OpenAI's `finish_reason` for an engine stop reason.
pub fn finish_reason(stop: StopReason) -> &'static str {
    match stop {
        StopReason::MaxTokens | StopReason::ContextFull => "length",
        StopReason::EndOfTurn | StopReason::StopString | StopReason::ConstraintComplete => "stop",
        // Only a request whose client went away is cancelled; nobody reads this reply.
        StopReason::Cancelled => "stop",
    }
}

#[derive(Debug, Serialize, Clone, Copy)]
pub struct Usage {
    pub prompt_tokens: usize,
    pub completion_tokens: usize,
    pub total_tokens: usize,
}

impl Usage {
    pub fn new(prompt_tokens: usize, completion_tokens: usize) -> Usage {
        Usage {
            prompt_tokens,
            completion_tokens,
            total_tokens: prompt_tokens + completion_tokens,
        }
    }
}

#[derive(Debug, Serialize)]
pub struct ChatCompletion {
    pub id: String,
    pub object: &'static str,
    pub created: u64,
    pub model: String,
    pub system_fingerprint: &'static str,
    pub choices: Vec<ChatChoice>,
    pub usage: Usage,
}

#[derive(Debug, Serialize)]
pub struct ChatChoice {
    pub index: u32,
    pub message: AssistantMessage,
    pub finish_reason: &'static str,
    pub logprobs: Option<()>,
}

#[derive(Debug, Serialize)]
pub struct AssistantMessage {
    pub role: &'static str,
    pub content: String,
    pub refusal: Option<()>,
}

/// One server-sent event of a streamed completion.
#[derive(Debug, Serialize)]
pub struct ChatChunk {
    pub id: String,
    pub object: &'static str,
    pub created: u64,
    pub model: String,
    pub system_fingerprint: &'static str,
    pub choices: Vec<ChunkChoice>,
    /// Only in the last chunk, and only when `stream_options.include_usage` asked for it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub usage: Option<Usage>,
}

#[derive(Debug, Serialize)]
pub struct ChunkChoice {
    pub index: u32,
    pub delta: Delta,
    pub finish_reason: Option<&'static str>,
    pub logprobs: Option<()>,
}

#[derive(Debug, Serialize, Default)]
pub struct Delta {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub role: Option<&'static str>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub content: Option<String>,
}

/// `POST /v1/embeddings`.
#[derive(Debug, Deserialize)]
pub struct EmbeddingRequest {
    pub model: String,
    pub input: EmbeddingInput,
    #[serde(default)]
    pub encoding_format: Option<String>,
    #[serde(default)]
    pub dimensions: Option<usize>,
}

#[derive(Debug, Deserialize)]
#[serde(untagged)]
pub enum EmbeddingInput {
    One(String),
    Many(Vec<String>),
    /// Token ids (one list, or one per input): not supported, refused with a message.
    Tokens(Value),
}

#[derive(Debug, Serialize)]
pub struct EmbeddingList {
    pub object: &'static str,
    pub data: Vec<EmbeddingItem>,
    pub model: String,
    pub usage: EmbeddingUsage,
}

#[derive(Debug, Serialize)]
pub struct EmbeddingItem {
    pub object: &'static str,
    pub index: usize,
    pub embedding: EmbeddingVector,
}

/// A list of floats, or (with `encoding_format: base64`) the little-endian f32 bytes in base64.
#[derive(Debug, Serialize)]
#[serde(untagged)]
pub enum EmbeddingVector {
    Floats(Vec<f32>),
    Base64(String),
}

#[derive(Debug, Serialize)]
pub struct EmbeddingUsage {
    pub prompt_tokens: usize,
    pub total_tokens: usize,
}

/// `GET /v1/models`.
#[derive(Debug, Serialize)]
pub struct ModelList {
    pub object: &'static str,
    pub data: Vec<ModelCard>,
}

#[derive(Debug, Serialize)]
pub struct ModelCard {
    pub id: String,
    pub object: &'static str,
    pub created: u64,
    pub owned_by: &'static str,
}
