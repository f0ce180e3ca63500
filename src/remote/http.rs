//! JSON over HTTP with retries: the one place that sends requests and the API key.

use super::config::RemoteConfig;
use super::error::{status_hint, RemoteError};
use serde::Serialize;
use serde_json::Value;
use std::io::Read;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

/// The largest reply body read (a batch of embeddings in JSON is the biggest reply there is).
const MAX_REPLY_BYTES: u64 = 256 << 20;

/// Token and request counts, summed over every call a client made.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Usage {
    /// HTTP requests that got a successful reply.
    pub requests: u64,
    /// Tries repeated after a transport error, 429 or 5xx.
    pub retries: u64,
    /// Replies thrown away because they were not valid under the request's schema.
    pub invalid_replies: u64,
    pub prompt_tokens: u64,
    pub completion_tokens: u64,
}

#[derive(Default)]
struct UsageCounters {
    requests: AtomicU64,
    retries: AtomicU64,
    invalid_replies: AtomicU64,
    prompt_tokens: AtomicU64,
    completion_tokens: AtomicU64,
}

/// A connection pool to one server, safe to share between threads.
pub(crate) struct HttpClient {
    agent: ureq::Agent,
    config: RemoteConfig,
    usage: UsageCounters,
}

impl HttpClient {
    pub fn new(config: RemoteConfig) -> Result<HttpClient, RemoteError> {
        let config = config.validated()?;
        let agent = ureq::AgentBuilder::new()
            .timeout_connect(config.connect_timeout)
            .timeout(config.request_timeout)
            .max_idle_connections_per_host(config.parallel.max(1))
            .user_agent(concat!("retask/", env!("CARGO_PKG_VERSION")))
            // A redirect to another host must not carry the key.
            .redirect_auth_headers(ureq::RedirectAuthHeaders::Never)
            .build();
        Ok(HttpClient {
            agent,
            config,
            usage: UsageCounters::default(),
        })
    }

    pub fn config(&self) -> &RemoteConfig {
        &self.config
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}/{path}", self.config.base_url)
    }

    /// POSTs `body` to `{base}/{path}` and returns the parsed reply, retrying transport errors,
    /// 408, 409, 429 and 5xx with exponential backoff (or the server's `Retry-After`).
    pub fn post_json(&self, path: &str, body: &Value) -> Result<Value, RemoteError> {
        let url = self.url(path);
        let payload = body.to_string();
        let tries = self.config.max_retries + 1;
        for attempt in 1..=tries {
            let mut request = self
                .agent
                .post(&url)
                .set("Content-Type", "application/json")
                .set("Accept", "application/json");
            if let Some(key) = &self.config.api_key {
                request = request.set("Authorization", &format!("Bearer {}", key.expose()));
            }
            let last = attempt == tries;
            let wait = match request.send_string(&payload) {
                Ok(response) => {
                    let reply = read_json(response).map_err(|problem| RemoteError::BadReply {
                        url: url.clone(),
                        problem: self.mask(&problem),
                    })?;
                    self.usage.requests.fetch_add(1, Ordering::Relaxed);
                    return Ok(reply);
                }
                Err(ureq::Error::Status(status, response)) => {
                    let retry_after = retry_after(&response);
                    let message = self.mask(&error_message(response));
                    if last || !retryable(status) {
                        return Err(RemoteError::Status {
                            url,
                            status,
                            attempts: attempt,
                            message,
                            hint: status_hint(status),
                        });
                    }
                    retry_after.unwrap_or_else(|| self.backoff(attempt))
                }
                Err(ureq::Error::Transport(transport)) => {
                    if last {
                        return Err(RemoteError::Transport {
                            url,
                            attempts: attempt,
                            message: self.mask(&transport.to_string()),
                        });
                    }
                    self.backoff(attempt)
                }
            };
            self.usage.retries.fetch_add(1, Ordering::Relaxed);
            std::thread::sleep(wait.min(self.config.max_backoff));
        }
        unreachable!("the last try returns")
    }

    /// `initial · 2^(attempt-1)`, capped, with ±25 % jitter so parallel clients spread out.
    fn backoff(&self, attempt: u32) -> Duration {
        let base = self
            .config
            .initial_backoff
            .saturating_mul(1u32 << (attempt - 1).min(16))
            .min(self.config.max_backoff);
        base.mul_f64(rand::random_range(0.75..1.25))
    }

    fn mask(&self, text: &str) -> String {
        match &self.config.api_key {
            Some(key) => key.mask_in(text),
            None => text.to_owned(),
        }
    }

    pub fn record_tokens(&self, prompt: u64, completion: u64) {
        self.usage
            .prompt_tokens
            .fetch_add(prompt, Ordering::Relaxed);
        self.usage
            .completion_tokens
            .fetch_add(completion, Ordering::Relaxed);
    }

    pub fn record_invalid_reply(&self) {
        self.usage.invalid_replies.fetch_add(1, Ordering::Relaxed);
    }

    pub fn usage(&self) -> Usage {
        let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
        Usage {
            requests: get(&self.usage.requests),
            retries: get(&self.usage.retries),
            invalid_replies: get(&self.usage.invalid_replies),
            prompt_tokens: get(&self.usage.prompt_tokens),
            completion_tokens: get(&self.usage.completion_tokens),
        }
    }
}

/// The statuses the OpenAI clients retry: timeouts, conflicts, rate limits, server errors.
fn retryable(status: u16) -> bool {
    matches!(status, 408 | 409 | 429) || status >= 500
}

/// `retry-after-ms` (OpenAI's) or `Retry-After` in seconds or as an HTTP date.
fn retry_after(response: &ureq::Response) -> Option<Duration> {
    if let Some(ms) = response
        .header("retry-after-ms")
        .and_then(|v| v.trim().parse::<f64>().ok())
    {
        return Duration::try_from_secs_f64(ms / 1000.0).ok();
    }
    let value = response.header("retry-after")?.trim();
    if let Ok(seconds) = value.parse::<f64>() {
        return Duration::try_from_secs_f64(seconds).ok();
    }
    let when = httpdate::parse_http_date(value).ok()?;
    Some(
        when.duration_since(std::time::SystemTime::now())
            .unwrap_or_default(),
    )
}

fn read_json(response: ureq::Response) -> Result<Value, String> {
    let mut bytes = Vec::new();
    response
        .into_reader()
        .take(MAX_REPLY_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| format!("reading the body failed: {e}"))?;
    if bytes.len() as u64 > MAX_REPLY_BYTES {
        return Err(format!("the body is larger than {MAX_REPLY_BYTES} bytes"));
    }
    serde_json::from_slice(&bytes).map_err(|e| {
        format!(
            "the body is not JSON ({e}): `{}`",
            preview(&String::from_utf8_lossy(&bytes))
        )
    })
}

/// The `error.message` of an OpenAI-style error body, else the start of the body.
fn error_message(response: ureq::Response) -> String {
    let body = response
        .into_string()
        .unwrap_or_else(|e| format!("(unreadable body: {e})"));
    let parsed: Option<Value> = serde_json::from_str(&body).ok();
    let message = parsed.as_ref().and_then(|v| match &v["error"] {
        Value::String(s) => Some(s.clone()),
        Value::Object(e) => e.get("message").and_then(Value::as_str).map(str::to_owned),
        _ => v.get("message").and_then(Value::as_str).map(str::to_owned),
    });
    message.unwrap_or_else(|| preview(&body))
}

/// The first few hundred characters of a text, for messages.
pub(crate) fn preview(text: &str) -> String {
    const CHARS: usize = 400;
    let mut short: String = text.chars().take(CHARS).collect();
    if text.chars().nth(CHARS).is_some() {
        short.push('…');
    }
    short
}
