//! The HTTP handlers: authentication, body parsing with OpenAI-style errors, and the three
//! endpoints.

use super::api::{
    finish_reason, AssistantMessage, ChatChoice, ChatChunk, ChatCompletion, ChatRequest,
    ChunkChoice, Delta, EmbeddingInput, EmbeddingItem, EmbeddingList, EmbeddingRequest,
    EmbeddingUsage, EmbeddingVector, ModelCard, ModelList, Usage,
};
use super::error::ApiError;
use super::scheduler::{JobEvent, JobHandle};
use super::AppState;
use crate::engine::embed::Embedder;
use crate::engine::llm::GenerateRequest;
use axum::body::{Body, Bytes};
use axum::extract::{FromRequest, Request, State};
use axum::http::header::AUTHORIZATION;
use axum::middleware::Next;
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::Json;
use base64::Engine as _;
use futures_util::StreamExt;
use serde::de::DeserializeOwned;
use serde_json::Value;
use std::convert::Infallible;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

type AppRef = Arc<AppState>;

const FINGERPRINT: &str = concat!("retask-", env!("CARGO_PKG_VERSION"));

/// A JSON body, with a 413 or a 400 in OpenAI's shape when it is too large or malformed.
pub struct ApiJson<T>(pub T);

impl<T: DeserializeOwned> FromRequest<AppRef> for ApiJson<T> {
    type Rejection = ApiError;

    async fn from_request(request: Request, app: &AppRef) -> Result<Self, ApiError> {
        let bytes = read_body(request.into_body(), app.limits.max_body_bytes).await?;
        serde_json::from_slice(&bytes).map(ApiJson).map_err(|e| {
            ApiError::invalid(
                format!("the request body is not valid JSON for this endpoint: {e}"),
                None,
            )
        })
    }
}

/// How much of a refused body the server still reads, and for how long, before it answers.
const DISCARD_BYTES: usize = 32 << 20;
const DISCARD_TIME: Duration = Duration::from_secs(10);

/// The body, or a 413 once it passes `limit` bytes.
///
/// A refused body is read to its end before the answer goes out (see [`discard`]), so a
/// client that writes all of its body before it reads — most do — gets the 413 instead of a
/// broken pipe when the server closes a socket that still has unread data.
async fn read_body(body: Body, limit: usize) -> Result<Bytes, ApiError> {
    let mut stream = body.into_data_stream();
    let mut bytes = Vec::new();
    while let Some(chunk) = stream.next().await {
        let chunk = chunk
            .map_err(|e| ApiError::invalid(format!("cannot read the request body: {e}"), None))?;
        if bytes.len() + chunk.len() > limit {
            discard_rest(stream).await;
            return Err(ApiError::too_large(limit));
        }
        bytes.extend_from_slice(&chunk);
    }
    Ok(bytes.into())
}

/// Reads and drops what is left of a body the server refuses, up to [`DISCARD_BYTES`] and
/// [`DISCARD_TIME`]; past either the connection closes as before (a client can always send
/// more than a server should read).
async fn discard(body: Body) {
    discard_rest(body.into_data_stream()).await
}

async fn discard_rest(mut stream: axum::body::BodyDataStream) {
    let drain = async {
        let mut read = 0;
        while let Some(Ok(chunk)) = stream.next().await {
            read += chunk.len();
            if read > DISCARD_BYTES {
                break;
            }
        }
    };
    let _ = tokio::time::timeout(DISCARD_TIME, drain).await;
}

/// Lets a request through only with `Authorization: Bearer KEY` when the server has a key.
pub async fn authenticate(
    State(app): State<AppRef>,
    request: Request,
    next: Next,
) -> Result<Response, ApiError> {
    if let Some(key) = &app.api_key {
        let given = request
            .headers()
            .get(AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "))
            .unwrap_or("");
        if !constant_time_eq(given.trim().as_bytes(), key.as_bytes()) {
            discard(request.into_body()).await;
            return Err(ApiError::unauthorized());
        }
    }
    Ok(next.run(request).await)
}

/// Compares without stopping at the first difference, so timing does not reveal the key.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

pub async fn models(State(app): State<AppRef>) -> Json<ModelList> {
    let card = |id: &str| ModelCard {
        id: id.to_owned(),
        object: "model",
        created: app.started_at,
        owned_by: "retask",
    };
    let mut data = Vec::new();
    if let Some(chat) = &app.chat {
        data.push(card(chat.model_id()));
    }
    if let Some(embedder) = &app.embedder {
        data.push(card(embedder.model_id()));
    }
    Json(ModelList {
        object: "list",
        data,
    })
}

/// Liveness and load: how many requests are waiting and decoding (0 and 0 when idle).
pub async fn health(State(app): State<AppRef>) -> Json<Value> {
    let mut health = match app.chat.as_ref() {
        Some(chat) => serde_json::to_value(chat.stats()).expect("counters serialize"),
        None => serde_json::json!({"queued": 0, "running": 0}),
    };
    health["status"] = if app.draining.load(Ordering::Relaxed) {
        "draining"
    } else {
        "ok"
    }
    .into();
    health["embedding_requests"] = app.embeddings_in_flight.load(Ordering::SeqCst).into();
    Json(health)
}

pub async fn not_found(request: Request) -> ApiError {
    ApiError::not_found(format!(
        "no endpoint {} {}; this server has GET /v1/models, POST /v1/chat/completions and \
         POST /v1/embeddings",
        request.method(),
        request.uri().path()
    ))
}

fn unknown_model(asked: &str, served: Option<&str>, kind: &str) -> ApiError {
    let message = match served {
        Some(id) => {
            format!("model `{asked}` is not served here; this server's {kind} model is `{id}`")
        }
        None => format!("model `{asked}` is not served here; this server has no {kind} model"),
    };
    ApiError::invalid(message, Some("model")).with_code("model_not_found")
}

fn now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

pub async fn chat_completions(
    State(app): State<AppRef>,
    ApiJson(body): ApiJson<ChatRequest>,
) -> Result<Response, ApiError> {
    let Some(chat) = app.chat.as_ref().filter(|c| c.model_id() == body.model) else {
        return Err(unknown_model(
            &body.model,
            app.chat.as_ref().map(|c| c.model_id()),
            "chat",
        ));
    };
    let messages = body.engine_messages()?;
    let options = body.engine_options(app.limits.max_tokens)?;
    let mut job = chat.submit(GenerateRequest::chat(messages, options))?;
    let prompt_tokens = match job.events.recv().await {
        Some(JobEvent::Started { prompt_tokens }) => prompt_tokens,
        Some(JobEvent::Failed(e)) => return Err(e),
        _ => return Err(ApiError::unavailable("the model worker stopped")),
    };
    let id = format!("chatcmpl-{:016x}", rand::random::<u64>());
    let created = now();
    if body.stream {
        let include_usage = body.include_usage_in_stream();
        let stream = ChatStream {
            job,
            id,
            created,
            model: body.model,
            prompt_tokens,
            include_usage,
            phase: Phase::Role,
        };
        let events = futures_util::stream::unfold(stream, |mut s| async move {
            let event = s.next_event().await?;
            Some((Ok::<_, Infallible>(event), s))
        });
        return Ok(Sse::new(events)
            .keep_alive(KeepAlive::default())
            .into_response());
    }
    let mut content = String::new();
    let stats = loop {
        match job.events.recv().await {
            Some(JobEvent::Text(text)) => content.push_str(&text),
            Some(JobEvent::Finished(stats)) => break stats,
            Some(JobEvent::Failed(e)) => return Err(e),
            Some(JobEvent::Started { .. }) | None => {
                return Err(ApiError::internal("the model worker dropped the request"))
            }
        }
    };
    Ok(Json(ChatCompletion {
        id,
        object: "chat.completion",
        created,
        model: body.model,
        system_fingerprint: FINGERPRINT,
        choices: vec![ChatChoice {
            index: 0,
            message: AssistantMessage {
                role: "assistant",
                content,
                refusal: None,
            },
            finish_reason: finish_reason(stats.stop_reason),
            logprobs: None,
        }],
        usage: Usage::new(stats.prompt_tokens, stats.generated_tokens),
    })
    .into_response())
}

enum Phase {
    Role,
    Body,
    Usage(Usage),
    Done,
    End,
}

/// A streamed completion: the role chunk, one chunk per text delta, the finishing chunk,
/// optionally a usage chunk, then `[DONE]`. Dropping it (the client went away) drops the
/// job's handle, which cancels the job.
struct ChatStream {
    job: JobHandle,
    id: String,
    created: u64,
    model: String,
    prompt_tokens: usize,
    include_usage: bool,
    phase: Phase,
}

impl ChatStream {
    fn chunk(&self, delta: Delta, finish: Option<&'static str>, usage: Option<Usage>) -> Event {
        let choices = if usage.is_some() {
            Vec::new()
        } else {
            vec![ChunkChoice {
                index: 0,
                delta,
                finish_reason: finish,
                logprobs: None,
            }]
        };
        let chunk = ChatChunk {
            id: self.id.clone(),
            object: "chat.completion.chunk",
            created: self.created,
            model: self.model.clone(),
            system_fingerprint: FINGERPRINT,
            choices,
            usage,
        };
        Event::default().data(serde_json::to_string(&chunk).expect("chunks serialize"))
    }

    async fn next_event(&mut self) -> Option<Event> {
        match std::mem::replace(&mut self.phase, Phase::Body) {
            Phase::Role => {
                let delta = Delta {
                    role: Some("assistant"),
                    content: Some(String::new()),
                };
                Some(self.chunk(delta, None, None))
            }
            Phase::Body => match self.job.events.recv().await {
                Some(JobEvent::Text(text)) => {
                    let delta = Delta {
                        role: None,
                        content: Some(text),
                    };
                    Some(self.chunk(delta, None, None))
                }
                Some(JobEvent::Finished(stats)) => {
                    let usage = Usage::new(self.prompt_tokens, stats.generated_tokens);
                    self.phase = if self.include_usage {
                        Phase::Usage(usage)
                    } else {
                        Phase::Done
                    };
                    Some(self.chunk(
                        Delta::default(),
                        Some(finish_reason(stats.stop_reason)),
                        None,
                    ))
                }
                Some(JobEvent::Failed(e)) => {
                    self.phase = Phase::Done;
                    Some(Event::default().data(e.body().to_string()))
                }
                Some(JobEvent::Started { .. }) | None => {
                    self.phase = Phase::Done;
                    let e = ApiError::internal("the model worker dropped the request");
                    Some(Event::default().data(e.body().to_string()))
                }
            },
            Phase::Usage(usage) => {
                self.phase = Phase::Done;
                Some(self.chunk(Delta::default(), None, Some(usage)))
            }
            Phase::Done => {
                self.phase = Phase::End;
                Some(Event::default().data("[DONE]"))
            }
            Phase::End => {
                self.phase = Phase::End;
                None
            }
        }
    }
}

pub async fn embeddings(
    State(app): State<AppRef>,
    ApiJson(body): ApiJson<EmbeddingRequest>,
) -> Result<Json<EmbeddingList>, ApiError> {
    let Some(embedder) = app.embedder.as_ref().filter(|e| e.model_id() == body.model) else {
        return Err(unknown_model(
            &body.model,
            app.embedder.as_ref().map(|e| e.model_id()),
            "embedding",
        ));
    };
    let texts = match body.input {
        EmbeddingInput::One(text) => vec![text],
        EmbeddingInput::Many(texts) => texts,
        EmbeddingInput::Tokens(_) => {
            return Err(ApiError::invalid(
                "`input` must be a string or a list of strings (token ids are not supported)",
                Some("input"),
            ))
        }
    };
    let max = app.limits.max_embedding_inputs;
    if texts.is_empty() || texts.len() > max {
        return Err(ApiError::invalid(
            format!("`input` has {} texts; send 1 to {max}", texts.len()),
            Some("input"),
        ));
    }
    let base64 = match body.encoding_format.as_deref() {
        None | Some("float") => false,
        Some("base64") => true,
        Some(other) => {
            return Err(ApiError::invalid(
                format!("encoding_format `{other}` is not supported; use float or base64"),
                Some("encoding_format"),
            ))
        }
    };
    if let Some(d) = body.dimensions.filter(|&d| d != embedder.dim()) {
        return Err(ApiError::invalid(
            format!(
                "this model's vectors have {} dimensions and cannot be shortened to {d}",
                embedder.dim()
            ),
            Some("dimensions"),
        ));
    }
    let embedder = embedder.clone();
    app.embeddings_in_flight.fetch_add(1, Ordering::SeqCst);
    let work = tokio::task::spawn_blocking(move || {
        let refs: Vec<&str> = texts.iter().map(String::as_str).collect();
        let (ids, _truncated) = embedder.tokenize(&refs)?;
        let tokens: usize = ids.iter().map(Vec::len).sum();
        Ok::<_, crate::engine::embed::EmbedError>((embedder.embed_tokens(&ids)?, tokens))
    })
    .await;
    app.embeddings_in_flight.fetch_sub(1, Ordering::SeqCst);
    let (vectors, tokens) = match work {
        Ok(Ok(done)) => done,
        Ok(Err(e)) => return Err(ApiError::invalid(e.to_string(), Some("input"))),
        Err(e) => return Err(ApiError::internal(format!("the embedder failed: {e}"))),
    };
    let data = vectors
        .into_iter()
        .enumerate()
        .map(|(index, v)| EmbeddingItem {
            object: "embedding",
            index,
            embedding: if base64 {
                let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
                EmbeddingVector::Base64(base64::engine::general_purpose::STANDARD.encode(bytes))
            } else {
                EmbeddingVector::Floats(v)
            },
        })
        .collect();
    Ok(Json(EmbeddingList {
        object: "list",
        data,
        model: body.model,
        usage: EmbeddingUsage {
            prompt_tokens: tokens,
            total_tokens: tokens,
        },
    }))
}
