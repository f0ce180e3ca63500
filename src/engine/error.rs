//! The engine's error type.

use std::path::PathBuf;

/// Everything that can go wrong while loading or running a model.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    #[error("cannot open model file {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path} is not a usable GGUF file: {reason}")]
    BadGguf { path: PathBuf, reason: String },
    #[error("{path}: metadata key `{key}` {problem}")]
    Metadata {
        path: PathBuf,
        key: String,
        problem: String,
    },
    #[error(
        "{path}: architecture `{architecture}` is not supported; supported architectures: {}",
        supported.join(", ")
    )]
    UnsupportedArchitecture {
        path: PathBuf,
        architecture: String,
        supported: Vec<&'static str>,
    },
    #[error("{path}: tensor `{name}` {problem}")]
    Tensor {
        path: PathBuf,
        name: String,
        problem: String,
    },
    #[error("tokenizer: {0}")]
    Tokenizer(String),
    #[error("chat template: {0}")]
    ChatTemplate(String),
    #[error(
        "the prompt has {prompt_tokens} tokens but the model's context window is {context_length}; \
         shorten the prompt or lower --max-tokens"
    )]
    ContextOverflow {
        prompt_tokens: usize,
        context_length: usize,
    },
    #[error("invalid generation options: {0}")]
    Options(String),
    #[error(transparent)]
    Constraint(#[from] super::constraint::ConstraintError),
    #[error(transparent)]
    JsonSchema(#[from] super::json::JsonSchemaError),
    #[error("tensor computation failed: {0}")]
    Candle(#[from] candle_core::Error),
    /// A [`super::TextGenerator`] other than this engine (e.g. a remote server) failed; the
    /// source says how. The engine itself never returns it.
    #[error(transparent)]
    Backend(Box<dyn std::error::Error + Send + Sync>),
}

pub type Result<T, E = EngineError> = std::result::Result<T, E>;
