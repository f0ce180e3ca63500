//! `retask serve`: the engine behind an OpenAI-compatible HTTP API, for clients that already
//! speak it (the `openai` packages, LangChain, curl).
//!
//! Endpoints: `GET /v1/models`, `POST /v1/chat/completions` (non-streaming and server-sent
//! events; `response_format` `json_schema` and `json_object` decoded under the engine's
//! llguidance constraint), `POST /v1/embeddings`, and `GET /health` (load counters; no key
//! needed). Shapes follow OpenAI's API, errors included (`{"error": {"message", "type",
//! "param", "code"}}`).
//!
//! Safe to leave running: it binds to loopback unless told otherwise; with an API key every
//! `/v1` request needs `Authorization: Bearer KEY` (401 otherwise); bodies, prompts,
//! `max_tokens`, embedding batches and the queue are bounded ([`Limits`]); a client that goes
//! away cancels its job; shutdown stops accepting, lets in-flight requests finish, then stops
//! the model worker.
//!
//! Layout: [`api`] (wire types and their translation to engine requests), [`routes`]
//! (handlers), [`scheduler`] (the worker thread that owns the model: the only code that
//! decides how requests are decoded together), [`error`].
//!
//! **Architecture invariant:** like `engine`, the server knows nothing about scenes or
//! actions; it serves any model the engine runs.

pub mod api;
pub mod error;
pub mod routes;
pub mod scheduler;

pub use error::{ApiError, ServeError};
pub use scheduler::{Scheduler, SchedulerLimits, SchedulerStats};

use crate::engine::embed::{BertEmbedder, Embedder};
use crate::engine::Llm;
use axum::extract::DefaultBodyLimit;
use axum::routing::{get, post};
use axum::Router;
use std::future::Future;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;

/// What one request may ask for.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// Largest request body (413 above).
    pub max_body_bytes: usize,
    /// Longest prompt in tokens (400 above); the model's context window bounds it too.
    pub max_prompt_tokens: usize,
    /// Largest `max_tokens`, and the default when a request names none (400 above).
    pub max_tokens: usize,
    /// Texts in one embeddings request.
    pub max_embedding_inputs: usize,
    /// Sequences decoded together.
    pub max_sequences: usize,
    /// Requests waiting for the model beyond those decoding (429 above).
    pub max_queued: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_body_bytes: 4 << 20,
            max_prompt_tokens: 8192,
            max_tokens: 2048,
            max_embedding_inputs: 2048,
            max_sequences: 8,
            max_queued: 256,
        }
    }
}

impl Limits {
    fn check(&self) -> Result<(), ServeError> {
        let positive = [
            ("max_body_bytes", self.max_body_bytes),
            ("max_prompt_tokens", self.max_prompt_tokens),
            ("max_tokens", self.max_tokens),
            ("max_embedding_inputs", self.max_embedding_inputs),
            ("max_sequences", self.max_sequences),
        ];
        match positive.iter().find(|(_, v)| *v == 0) {
            Some((name, _)) => Err(ServeError::Limit {
                name,
                problem: "must be at least 1".into(),
            }),
            None => Ok(()),
        }
    }
}

/// Everything the handlers share.
pub struct AppState {
    chat: Option<Scheduler>,
    embedder: Option<Arc<BertEmbedder>>,
    api_key: Option<String>,
    limits: Limits,
    started_at: u64,
    draining: AtomicBool,
    embeddings_in_flight: AtomicUsize,
}

impl AppState {
    /// A server for a language model, an embedder, or both. `api_key`: require it as a bearer
    /// token on every `/v1` request.
    pub fn new(
        llm: Option<Llm>,
        embedder: Option<BertEmbedder>,
        api_key: Option<String>,
        limits: Limits,
    ) -> Result<Arc<AppState>, ServeError> {
        if llm.is_none() && embedder.is_none() {
            return Err(ServeError::NothingToServe);
        }
        limits.check()?;
        let scheduler_limits = SchedulerLimits {
            max_sequences: limits.max_sequences,
            max_queued: limits.max_queued,
            max_prompt_tokens: limits.max_prompt_tokens,
        };
        Ok(Arc::new(AppState {
            chat: llm.map(|llm| Scheduler::start(llm, scheduler_limits)),
            embedder: embedder.map(Arc::new),
            api_key: api_key.filter(|k| !k.is_empty()),
            limits,
            started_at: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs()),
            draining: AtomicBool::new(false),
            embeddings_in_flight: AtomicUsize::new(0),
        }))
    }

    /// The ids clients name in `model`: the language model's, then the embedder's.
    pub fn model_ids(&self) -> Vec<String> {
        let chat = self.chat.as_ref().map(|c| c.model_id().to_owned());
        let embed = self.embedder.as_ref().map(|e| e.model_id().to_owned());
        chat.into_iter().chain(embed).collect()
    }

    /// The model's context window, if a language model is served.
    pub fn context_length(&self) -> Option<usize> {
        self.chat.as_ref().map(Scheduler::context_length)
    }
}

/// The routes, with authentication and the body limit.
pub fn router(app: Arc<AppState>) -> Router {
    let v1 = Router::new()
        .route("/v1/models", get(routes::models))
        .route("/v1/chat/completions", post(routes::chat_completions))
        .route("/v1/embeddings", post(routes::embeddings))
        .route_layer(axum::middleware::from_fn_with_state(
            app.clone(),
            routes::authenticate,
        ));
    Router::new()
        .merge(v1)
        .route("/health", get(routes::health))
        .fallback(routes::not_found)
        .layer(DefaultBodyLimit::max(app.limits.max_body_bytes))
        .with_state(app)
}

/// Serves on `listener` until `shutdown` resolves, then lets in-flight requests finish and
/// stops the model worker.
pub async fn serve(
    listener: tokio::net::TcpListener,
    app: Arc<AppState>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServeError> {
    let draining = app.clone();
    let signal = async move {
        shutdown.await;
        draining.draining.store(true, Ordering::Relaxed);
    };
    axum::serve(listener, router(app.clone()))
        .with_graceful_shutdown(signal)
        .await?;
    if let Some(chat) = &app.chat {
        // Blocking join of a thread that is idle by now (every request has finished).
        chat.shutdown();
    }
    Ok(())
}

/// Resolves on Ctrl-C (SIGINT) or SIGTERM.
pub async fn shutdown_signal() {
    let interrupt = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        _ = interrupt => {},
        _ = terminate => {},
    }
}
