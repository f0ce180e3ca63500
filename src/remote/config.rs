//! How to reach a server: base URL, API key, timeouts, retries, concurrency.

use super::error::RemoteError;
use std::fmt;
use std::time::Duration;

/// OpenAI's API, used when neither a base URL nor `OPENAI_BASE_URL` is given.
pub const DEFAULT_BASE_URL: &str = "https://api.openai.com/v1";

/// An API key. It has no `Display`, its `Debug` prints `***`, and it leaves the process only
/// in the `Authorization` header of a request.
#[derive(Clone, PartialEq, Eq)]
pub struct ApiKey(String);

impl ApiKey {
    /// A key from its text; `None` when it is empty or only whitespace.
    pub fn new(key: impl Into<String>) -> Option<ApiKey> {
        let key = key.into().trim().to_owned();
        (!key.is_empty()).then_some(ApiKey(key))
    }

    /// The key in `OPENAI_API_KEY`, if set and not empty.
    pub fn from_env() -> Option<ApiKey> {
        std::env::var("OPENAI_API_KEY").ok().and_then(ApiKey::new)
    }

    /// The key's text, for the one place that sends it.
    pub(crate) fn expose(&self) -> &str {
        &self.0
    }

    /// `text` with every occurrence of the key masked (servers sometimes echo what they got).
    pub(crate) fn mask_in(&self, text: &str) -> String {
        text.replace(&self.0, "***")
    }
}

impl fmt::Debug for ApiKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("ApiKey(***)")
    }
}

/// How a JSON Schema is put to the server.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum JsonMode {
    /// Start with `json_schema`; on a server that rejects it, fall back to `json_object`,
    /// then to `Prompt`, and remember what worked.
    #[default]
    Auto,
    /// `response_format: {"type": "json_schema", ..., "strict": true}`.
    Schema,
    /// `response_format: {"type": "json_object"}` with the schema in the system message.
    Object,
    /// No `response_format`; the schema in the system message only.
    Prompt,
}

impl std::str::FromStr for JsonMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "auto" => Ok(JsonMode::Auto),
            "schema" | "json_schema" => Ok(JsonMode::Schema),
            "object" | "json_object" => Ok(JsonMode::Object),
            "prompt" => Ok(JsonMode::Prompt),
            other => Err(format!(
                "unknown JSON mode `{other}`; use auto, schema, object or prompt"
            )),
        }
    }
}

/// Everything about a server connection except the model name.
#[derive(Debug, Clone)]
pub struct RemoteConfig {
    /// The API root, e.g. `https://api.openai.com/v1` or `http://127.0.0.1:8080/v1`.
    pub base_url: String,
    pub api_key: Option<ApiKey>,
    /// Longest wait for a TCP connection.
    pub connect_timeout: Duration,
    /// Longest wait for a whole request, reply included.
    pub request_timeout: Duration,
    /// Further tries after a transport error, 429 or 5xx (so `max_retries + 1` tries in all).
    pub max_retries: u32,
    /// The first backoff; it doubles with every retry up to `max_backoff`.
    pub initial_backoff: Duration,
    pub max_backoff: Duration,
    /// Further tries after a reply that is not a document valid under the request's schema.
    pub invalid_reply_retries: u32,
    /// Requests in flight at once in `generate_batch` and in embedding batches.
    pub parallel: usize,
    pub json_mode: JsonMode,
}

impl Default for RemoteConfig {
    fn default() -> Self {
        RemoteConfig {
            base_url: DEFAULT_BASE_URL.into(),
            api_key: None,
            connect_timeout: Duration::from_secs(10),
            request_timeout: Duration::from_secs(600),
            max_retries: 5,
            initial_backoff: Duration::from_millis(500),
            max_backoff: Duration::from_secs(60),
            invalid_reply_retries: 2,
            parallel: 4,
            json_mode: JsonMode::Auto,
        }
    }
}

impl RemoteConfig {
    /// Defaults, with the base URL from `base_url`, else `OPENAI_BASE_URL`, else OpenAI's, and
    /// the key from `OPENAI_API_KEY`.
    pub fn from_env(base_url: Option<&str>) -> RemoteConfig {
        let base_url = base_url
            .map(str::to_owned)
            .or_else(|| std::env::var("OPENAI_BASE_URL").ok())
            .filter(|u| !u.trim().is_empty())
            .unwrap_or_else(|| DEFAULT_BASE_URL.into());
        RemoteConfig {
            base_url,
            api_key: ApiKey::from_env(),
            ..RemoteConfig::default()
        }
    }

    /// Checks the settings and normalises the base URL (no trailing slash).
    pub(crate) fn validated(mut self) -> Result<RemoteConfig, RemoteError> {
        let url = self.base_url.trim().trim_end_matches('/').to_owned();
        let config = |problem: String| RemoteError::Config {
            field: "base_url",
            problem,
        };
        let rest = url
            .strip_prefix("http://")
            .or_else(|| url.strip_prefix("https://"))
            .ok_or_else(|| {
                config(format!(
                    "`{url}` is not an http:// or https:// URL (e.g. http://127.0.0.1:8080/v1)"
                ))
            })?;
        if rest.is_empty() || rest.starts_with('/') {
            return Err(config(format!("`{url}` has no host")));
        }
        if rest
            .split('/')
            .next()
            .is_some_and(|host| host.contains('@'))
        {
            return Err(config(
                "credentials in the URL are not accepted; put the key in OPENAI_API_KEY".into(),
            ));
        }
        if self.parallel == 0 {
            return Err(RemoteError::Config {
                field: "parallel",
                problem: "must be at least 1".into(),
            });
        }
        self.base_url = url;
        Ok(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_key_never_shows_in_debug_output() {
        let config = RemoteConfig {
            api_key: ApiKey::new("sk-secret-123"),
            ..RemoteConfig::default()
        };
        let shown = format!("{config:?}");
        assert!(!shown.contains("sk-secret-123"), "{shown}");
        assert!(shown.contains("ApiKey(***)"));
        assert_eq!(
            ApiKey::new("sk-secret-123")
                .unwrap()
                .mask_in("bad key sk-secret-123!"),
            "bad key ***!"
        );
        assert!(ApiKey::new("  ").is_none());
    }

    #[test]
    fn base_urls_are_checked_and_normalised() {
        let check = |url: &str| {
            RemoteConfig {
                base_url: url.into(),
                ..RemoteConfig::default()
            }
            .validated()
            .map(|c| c.base_url)
        };
        assert_eq!(
            check("http://127.0.0.1:8080/v1/").unwrap(),
            "http://127.0.0.1:8080/v1"
        );
        assert!(check("127.0.0.1:8080").is_err());
        assert!(check("http://").is_err());
        assert!(check("https://user:pw@example.com/v1").is_err());
    }
}
