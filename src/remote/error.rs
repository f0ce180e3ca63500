//! Why a remote call failed.

/// Everything that can go wrong talking to an OpenAI-compatible server. Messages never contain
/// the API key.
#[derive(Debug, thiserror::Error)]
pub enum RemoteError {
    #[error("remote backend: `{field}` {problem}")]
    Config {
        field: &'static str,
        problem: String,
    },
    #[error(
        "cannot reach {url} after {attempts} attempt(s): {message}; check --base-url (or \
         OPENAI_BASE_URL) and that the server is running"
    )]
    Transport {
        url: String,
        attempts: u32,
        message: String,
    },
    #[error("{url} answered HTTP {status} after {attempts} attempt(s): {message}{hint}")]
    Status {
        url: String,
        status: u16,
        attempts: u32,
        message: String,
        /// What the user can do about it (empty when nothing specific).
        hint: &'static str,
    },
    #[error("{url} sent a reply that is not an OpenAI-style response: {problem}")]
    BadReply { url: String, problem: String },
    #[error(
        "model `{model}` returned no document valid under the JSON schema `{schema}` in \
         {attempts} attempt(s) ({mode} mode): {problem}; last reply: `{text}`"
    )]
    InvalidDocument {
        model: String,
        schema: String,
        attempts: u32,
        mode: &'static str,
        problem: String,
        text: String,
    },
    #[error("the JSON schema cannot be used to check replies: {problem}")]
    Schema { problem: String },
    #[error("model `{model}` refused to answer (finish_reason `{reason}`)")]
    Refused { model: String, reason: String },
    #[error("remote models cannot take {what}; {fix}")]
    Unsupported {
        what: &'static str,
        fix: &'static str,
    },
}

impl From<RemoteError> for crate::engine::EngineError {
    fn from(e: RemoteError) -> Self {
        crate::engine::EngineError::Backend(Box::new(e))
    }
}

impl From<RemoteError> for crate::engine::embed::EmbedError {
    fn from(e: RemoteError) -> Self {
        crate::engine::embed::EmbedError::Backend(Box::new(e))
    }
}

/// What to suggest for an HTTP status.
pub(crate) fn status_hint(status: u16) -> &'static str {
    match status {
        401 | 403 => "; set OPENAI_API_KEY to a key this server accepts",
        404 => "; check the model name and --base-url (it usually ends in /v1)",
        429 => "; the server is rate-limiting: lower --parallel or try later",
        _ => "",
    }
}
