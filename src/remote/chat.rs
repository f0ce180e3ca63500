//! [`OpenAiChat`]: a [`TextGenerator`] over `POST {base}/chat/completions`.

use super::config::{JsonMode, RemoteConfig};
use super::error::RemoteError;
use super::http::{HttpClient, Usage};
use super::structured::StructuredOutput;
use super::{parallel_map, Provenance, MODEL_PREFIX};
use crate::engine::chat::{Message, Role};
use crate::engine::error::Result;
use crate::engine::llm::{
    GenerateOptions, GenerateRequest, Generation, GenerationStats, Prompt, StopReason,
    TextGenerator,
};
use serde::Deserialize;
use serde_json::{json, Value};
use std::sync::Mutex;
use std::time::Instant;

/// The most stop strings OpenAI's API takes; the rest are applied to the reply here.
const MAX_SERVER_STOPS: usize = 4;

/// A chat model behind an OpenAI-compatible API. Safe to share between threads; `generate_batch`
/// keeps up to [`RemoteConfig::parallel`] requests in flight.
///
/// How many times a document's compact token bound a server may use (for indentation).
const JSON_WHITESPACE_ALLOWANCE: usize = 3;

/// What is passed through: messages, `max_tokens`, `temperature`, `top_p`, `seed` (modulo 2³¹,
/// since servers such as llama.cpp keep 32-bit seeds) and stop strings. `top_k`, the repetition
/// penalty and `ignore_eos` have no OpenAI equivalent and are not sent (OpenAI rejects unknown
/// parameters). Generations carry no token ids; their statistics carry the server's token
/// counts, and `decode_seconds` the request's wall time.
pub struct OpenAiChat {
    id: String,
    model: String,
    http: HttpClient,
    /// The JSON mode in use: the configured one, or where [`JsonMode::Auto`] settled.
    json_mode: Mutex<JsonMode>,
}

impl OpenAiChat {
    /// A client for model `model` (the server's name for it, e.g. `gpt-4o`).
    pub fn new(model: &str, config: RemoteConfig) -> Result<OpenAiChat, RemoteError> {
        if model.trim().is_empty() {
            return Err(RemoteError::Config {
                field: "model",
                problem: "is empty; name the server's model, e.g. openai:gpt-4o".into(),
            });
        }
        let json_mode = Mutex::new(config.json_mode);
        Ok(OpenAiChat {
            id: format!("{MODEL_PREFIX}{model}"),
            model: model.to_owned(),
            http: HttpClient::new(config)?,
            json_mode,
        })
    }

    /// The server's name for the model.
    pub fn model(&self) -> &str {
        &self.model
    }

    /// Requests, retries and tokens so far.
    pub fn usage(&self) -> Usage {
        self.http.usage()
    }

    pub fn provenance(&self) -> Provenance {
        Provenance::new(&self.http.config().base_url, &self.model)
    }

    /// How schemas are sent now ([`JsonMode::Auto`] until a server rejected `json_schema`).
    pub fn json_mode(&self) -> JsonMode {
        *self.json_mode.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Runs one request (from any thread).
    pub fn complete(&self, request: &GenerateRequest) -> Result<Generation, RemoteError> {
        let messages = match &request.prompt {
            Prompt::Chat(messages) => messages,
            Prompt::Raw(_) => {
                return Err(RemoteError::Unsupported {
                    what: "raw text prompts",
                    fix: "send the text as a chat message",
                })
            }
            Prompt::Tokens(_) => {
                return Err(RemoteError::Unsupported {
                    what: "token-id prompts",
                    fix: "send the text as a chat message",
                })
            }
        };
        let options = &request.options;
        let Some(schema) = &options.json_schema else {
            let started = Instant::now();
            let reply = self.send(&self.body(messages, options, None, JsonMode::Prompt, 0))?;
            return Ok(reply.into_generation(options, None, started));
        };
        let structured = StructuredOutput::new(schema)?;
        let tries = self.http.config().invalid_reply_retries + 1;
        let mut attempt = 0;
        let mut mode = self.json_mode();
        let mut problem = String::new();
        let mut text = String::new();
        // Tokens of replies that failed the check: paid for, so counted in the generation
        // that finally succeeds (and the run's usage matches the server's).
        let mut rejected = WireUsage::default();
        while attempt < tries {
            let started = Instant::now();
            let body = self.body(messages, options, Some(&structured), mode, attempt);
            let reply = match self.send(&body) {
                Err(RemoteError::Status {
                    status: 400 | 422,
                    message,
                    ..
                }) if self.http.config().json_mode == JsonMode::Auto
                    && mode != JsonMode::Prompt
                    && rejects_response_format(&message) =>
                {
                    mode = match mode {
                        JsonMode::Auto | JsonMode::Schema => JsonMode::Object,
                        _ => JsonMode::Prompt,
                    };
                    *self.json_mode.lock().unwrap_or_else(|e| e.into_inner()) = mode;
                    continue;
                }
                other => other?,
            };
            if reply.finish_reason == "length" {
                // Cut off: a retry would be cut off too. The caller's check reports it.
                return Ok(reply
                    .with_earlier(rejected)
                    .into_generation(options, None, started));
            }
            match structured.check(&reply.content) {
                Ok((document, _)) => {
                    return Ok(reply.with_earlier(rejected).into_generation(
                        options,
                        Some(document),
                        started,
                    ))
                }
                Err(why) => {
                    self.http.record_invalid_reply();
                    rejected.prompt_tokens += reply.usage.prompt_tokens;
                    rejected.completion_tokens += reply.usage.completion_tokens;
                    problem = why;
                    text = reply.content;
                    attempt += 1;
                }
            }
        }
        Err(RemoteError::InvalidDocument {
            model: self.model.clone(),
            schema: structured.name().to_owned(),
            attempts: tries,
            mode: mode_name(mode),
            problem,
            text: super::http::preview(&text),
        })
    }

    fn body(
        &self,
        messages: &[Message],
        options: &GenerateOptions,
        structured: Option<&StructuredOutput>,
        mode: JsonMode,
        attempt: u32,
    ) -> Value {
        let mut wire: Vec<Value> = messages
            .iter()
            .map(|m| json!({"role": role_name(m.role), "content": m.content}))
            .collect();
        if let (Some(s), JsonMode::Object | JsonMode::Prompt) = (structured, mode) {
            let instructions = s.instructions();
            match wire.first_mut() {
                Some(first) if first["role"] == "system" => {
                    let content = format!(
                        "{}\n\n{instructions}",
                        first["content"].as_str().unwrap_or("")
                    );
                    first["content"] = content.into();
                }
                _ => wire.insert(0, json!({"role": "system", "content": instructions})),
            }
        }
        let sampling = &options.sampling;
        // A retry after an invalid document must not be the same draw again.
        let seed = sampling.seed.wrapping_add(attempt as u64) % (1 << 31);
        // A document's token bound is for the local engine's compact layout; servers' grammars
        // allow whitespace between tokens, and chat models indent their JSON, which takes
        // about as many tokens again. The reply is checked either way.
        // Only where the server enforces the schema (the document then ends when it is
        // complete); in the looser modes a longer bound only lets a model ramble longer.
        let max_tokens =
            if structured.is_some() && matches!(mode, JsonMode::Auto | JsonMode::Schema) {
                options.max_tokens.saturating_mul(JSON_WHITESPACE_ALLOWANCE)
            } else {
                options.max_tokens
            };
        let mut body = json!({
            "model": self.model,
            "messages": wire,
            "max_tokens": max_tokens,
            "temperature": sampling.temperature,
            "top_p": sampling.top_p,
            "seed": seed,
            "stream": false,
        });
        if !options.stop_strings.is_empty() {
            let stops: Vec<&String> = options.stop_strings.iter().take(MAX_SERVER_STOPS).collect();
            body["stop"] = json!(stops);
        }
        if let Some(format) = structured.and_then(|s| s.response_format(mode)) {
            body["response_format"] = format;
        }
        body
    }

    fn send(&self, body: &Value) -> Result<ChatReply, RemoteError> {
        let reply = self.http.post_json("chat/completions", body)?;
        let url = self.http.url("chat/completions");
        let reply: WireReply =
            serde_json::from_value(reply).map_err(|e| RemoteError::BadReply {
                url: url.clone(),
                problem: e.to_string(),
            })?;
        let choice = reply
            .choices
            .into_iter()
            .next()
            .ok_or_else(|| RemoteError::BadReply {
                url,
                problem: "`choices` is empty".into(),
            })?;
        if let Some(refusal) = choice.message.refusal.filter(|r| !r.is_empty()) {
            return Err(RemoteError::Refused {
                model: self.model.clone(),
                reason: refusal,
            });
        }
        let finish_reason = choice.finish_reason.unwrap_or_default();
        if finish_reason == "content_filter" {
            return Err(RemoteError::Refused {
                model: self.model.clone(),
                reason: finish_reason,
            });
        }
        let usage = reply.usage.unwrap_or_default();
        self.http
            .record_tokens(usage.prompt_tokens, usage.completion_tokens);
        Ok(ChatReply {
            content: choice.message.content.unwrap_or_default(),
            finish_reason,
            usage,
        })
    }
}

impl TextGenerator for OpenAiChat {
    fn model_id(&self) -> &str {
        &self.id
    }

    fn generate(&mut self, request: &GenerateRequest) -> Result<Generation> {
        Ok(self.complete(request)?)
    }

    fn generate_batch(&mut self, requests: &[GenerateRequest]) -> Result<Vec<Generation>> {
        let this = &*self;
        let results = parallel_map(requests, this.http.config().parallel, |r| this.complete(r));
        results.into_iter().map(|r| r.map_err(Into::into)).collect()
    }
}

/// Does a 400 say the server does not know this `response_format` (rather than that the
/// schema itself is bad)?
fn rejects_response_format(message: &str) -> bool {
    let m = message.to_ascii_lowercase();
    (m.contains("response_format") || m.contains("json_schema") || m.contains("json_object"))
        && !m.contains("invalid schema")
}

fn mode_name(mode: JsonMode) -> &'static str {
    match mode {
        JsonMode::Auto | JsonMode::Schema => "json_schema",
        JsonMode::Object => "json_object",
        JsonMode::Prompt => "prompt-only",
    }
}

fn role_name(role: Role) -> &'static str {
    match role {
        Role::System => "system",
        Role::User => "user",
        Role::Assistant => "assistant",
    }
}

/// The parts of a chat completion this client reads.
#[derive(Deserialize)]
struct WireReply {
    choices: Vec<WireChoice>,
    usage: Option<WireUsage>,
}

#[derive(Deserialize)]
struct WireChoice {
    message: WireMessage,
    finish_reason: Option<String>,
}

#[derive(Deserialize)]
struct WireMessage {
    content: Option<String>,
    #[serde(default)]
    refusal: Option<String>,
}

#[derive(Deserialize, Default, Clone, Copy)]
struct WireUsage {
    #[serde(default)]
    prompt_tokens: u64,
    #[serde(default)]
    completion_tokens: u64,
    #[serde(default)]
    prompt_tokens_details: Option<WirePromptDetails>,
}

#[derive(Deserialize, Default, Clone, Copy)]
struct WirePromptDetails {
    #[serde(default)]
    cached_tokens: u64,
}

struct ChatReply {
    content: String,
    finish_reason: String,
    usage: WireUsage,
}

impl ChatReply {
    /// The reply with the tokens of earlier, rejected replies to the same request added to
    /// its usage (their cached prompt tokens are not known to be reused, so not added).
    fn with_earlier(mut self, rejected: WireUsage) -> ChatReply {
        self.usage.prompt_tokens += rejected.prompt_tokens;
        self.usage.completion_tokens += rejected.completion_tokens;
        self
    }

    /// The reply as a [`Generation`]; `document` is the checked JSON text of a constrained
    /// request (which ends it as [`StopReason::ConstraintComplete`]).
    fn into_generation(
        self,
        options: &GenerateOptions,
        document: Option<String>,
        started: Instant,
    ) -> Generation {
        let (mut text, mut stop_reason) = match (document, self.finish_reason.as_str()) {
            (Some(doc), _) => (doc, StopReason::ConstraintComplete),
            (None, "length") => (self.content, StopReason::MaxTokens),
            (None, _) => (self.content, StopReason::EndOfTurn),
        };
        // Stop strings beyond what the server took are applied here.
        if options.json_schema.is_none() {
            if let Some(at) = options
                .stop_strings
                .iter()
                .filter_map(|s| text.find(s.as_str()))
                .min()
            {
                text.truncate(at);
                stop_reason = StopReason::StopString;
            }
        }
        let cached = self
            .usage
            .prompt_tokens_details
            .map_or(0, |d| d.cached_tokens);
        Generation {
            text,
            tokens: Vec::new(),
            stats: GenerationStats {
                prompt_tokens: self.usage.prompt_tokens as usize,
                reused_prompt_tokens: cached.min(self.usage.prompt_tokens) as usize,
                generated_tokens: self.usage.completion_tokens as usize,
                forced_tokens: 0,
                prompt_seconds: 0.0,
                decode_seconds: started.elapsed().as_secs_f64(),
                constraint_seconds: 0.0,
                constraint_us_per_token: Vec::new(),
                sparse_logit_tokens: 0,
                stop_reason,
            },
        }
    }
}
