//! OpenAI-compatible HTTP backends: run the program's language-model and embedding calls on
//! any server that speaks the OpenAI API (OpenAI itself, vLLM, llama.cpp's `llama-server`,
//! Ollama, `retask serve`).
//!
//! - [`OpenAiChat`] implements [`crate::engine::TextGenerator`] over
//!   `POST {base}/chat/completions`. A request with a JSON Schema is sent with
//!   `response_format: {"type": "json_schema", "json_schema": {"name", "schema", "strict":
//!   true}}`, and the reply is parsed and validated against the same schema here, whatever the
//!   server claims; an invalid reply is asked for again a bounded number of times (with a new
//!   seed), then the call fails with [`RemoteError::InvalidDocument`]. Servers that reject
//!   `json_schema` are detected and asked in `json_object` mode (the schema in the prompt),
//!   then in plain mode, with the same validation ([`JsonMode`]).
//! - [`OpenAiEmbedder`] implements [`crate::engine::embed::Embedder`] over
//!   `POST {base}/embeddings`; its model id (`openai:NAME`) is what an index's sidecar records,
//!   so an index built with one embedder refuses queries from another.
//!
//! Both share [`http::HttpClient`]: timeouts, retries with exponential backoff on transport
//! errors, 429 and 5xx (honouring `Retry-After`), token usage counters, and the API key, which
//! is sent in the `Authorization` header and nowhere else: it is never printed, logged or
//! written, and any echo of it in a server's error message is masked.
//!
//! **A remote model is not bit-reproducible.** Seeds and temperatures are passed through, but
//! servers batch requests with others and change their weights; [`Provenance`] says so, and
//! result files record it.

mod chat;
mod config;
mod embed;
mod error;
mod http;
mod structured;

pub use chat::OpenAiChat;
pub use config::{ApiKey, JsonMode, RemoteConfig, DEFAULT_BASE_URL};
pub use embed::OpenAiEmbedder;
pub use error::RemoteError;
pub use http::Usage;

use serde::{Deserialize, Serialize};

/// The prefix of a model spec that selects a remote model: `openai:gpt-4o`.
pub const MODEL_PREFIX: &str = "openai:";

/// The model name in an `openai:NAME` spec, or `None` for a local model spec.
pub fn remote_model_name(spec: &str) -> Option<&str> {
    spec.strip_prefix(MODEL_PREFIX)
}

/// Where a remote model's outputs came from, for result files.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Provenance {
    /// `openai-compatible`.
    pub backend: String,
    /// The API's base URL (no credentials are ever part of it).
    pub base_url: String,
    /// The model name the server was asked for.
    pub model: String,
    /// Always false: the same request may give different outputs on another day.
    pub bit_reproducible: bool,
    pub note: String,
}

impl Provenance {
    fn new(base_url: &str, model: &str) -> Provenance {
        Provenance {
            backend: "openai-compatible".into(),
            base_url: base_url.into(),
            model: model.into(),
            bit_reproducible: false,
            note: "remote model: seeds and temperatures were passed through, but the server may \
                   batch, update or route requests, so outputs are not bit-reproducible"
                .into(),
        }
    }
}

/// `f` over `items` with at most `parallel` calls in flight, results in input order. After a
/// failure no new item is started (those in flight finish), and the first failure in input
/// order is among the results.
fn parallel_map<T: Sync, R: Send, E: Send>(
    items: &[T],
    parallel: usize,
    f: impl Fn(&T) -> Result<R, E> + Sync,
) -> Vec<Result<R, E>> {
    use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
    use std::sync::Mutex;
    let workers = parallel.clamp(1, items.len().max(1));
    if workers == 1 {
        let mut out = Vec::with_capacity(items.len());
        for item in items {
            let result = f(item);
            let failed = result.is_err();
            out.push(result);
            if failed {
                break;
            }
        }
        return out;
    }
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let slots: Mutex<Vec<Option<Result<R, E>>>> =
        Mutex::new((0..items.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| loop {
                if failed.load(Ordering::Relaxed) {
                    break;
                }
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(item) = items.get(i) else { break };
                let result = f(item);
                if result.is_err() {
                    failed.store(true, Ordering::Relaxed);
                }
                slots.lock().unwrap_or_else(|e| e.into_inner())[i] = Some(result);
            });
        }
    });
    // Items after a failure may never have run; the prefix up to the first gap is returned.
    slots
        .into_inner()
        .unwrap_or_else(|e| e.into_inner())
        .into_iter()
        .map_while(|slot| slot)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parallel_map_keeps_order_and_stops_after_a_failure() {
        let items: Vec<u32> = (0..50).collect();
        let doubled = parallel_map(&items, 8, |&x| Ok::<_, ()>(x * 2));
        let doubled: Vec<u32> = doubled.into_iter().map(Result::unwrap).collect();
        assert_eq!(doubled, items.iter().map(|x| x * 2).collect::<Vec<_>>());

        let results = parallel_map(&items, 4, |&x| if x == 10 { Err(x) } else { Ok(x) });
        assert_eq!(results.iter().find(|r| r.is_err()), Some(&Err(10)));
        assert!(results[..10].iter().all(Result::is_ok));
    }

    #[test]
    fn model_specs_with_the_prefix_are_remote() {
        assert_eq!(remote_model_name("openai:gpt-4o"), Some("gpt-4o"));
        assert_eq!(remote_model_name("smollm2-135m-instruct"), None);
    }
}
