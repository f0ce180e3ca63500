//! The OpenAI-compatible client (`retask::remote`) against a real server: llama.cpp's
//! `llama-server` on 127.0.0.1 serving SmolLM2 135M (built by `scripts/llama-cpp.sh`, or
//! `$LLAMA_SERVER`). Plain and schema-constrained generations come back and validate.
//!
//! Server behaviours llama-server does not have (a server that only knows `json_object`, one
//! that ignores the schema, rate limits, an echoed key) come from a stand-in proxy in front of
//! the real llama-server, which rewrites or refuses requests the way such servers do and
//! forwards the rest, so every generation is still the real model's.

use crate::support::http::llama_server;
use crate::support::models::{model_path, SMOLLM2};
use axum::body::Bytes;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use retask::engine::json::parse_json_generation;
use retask::engine::{
    EngineError, GenerateOptions, GenerateRequest, Message, SamplingOptions, StopReason,
    TextGenerator,
};
use retask::remote::{ApiKey, JsonMode, OpenAiChat, RemoteConfig, RemoteError};
use serde_json::{json, Value};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

fn config(base_url: &str) -> RemoteConfig {
    RemoteConfig {
        base_url: base_url.into(),
        api_key: None,
        initial_backoff: Duration::from_millis(50),
        max_retries: 3,
        ..RemoteConfig::default()
    }
}

fn chat(text: &str, max_tokens: usize, seed: u64, schema: Option<Value>) -> GenerateRequest {
    GenerateRequest::chat(
        vec![
            Message::system("You are a helpful kitchen assistant."),
            Message::user(text),
        ],
        GenerateOptions {
            max_tokens,
            sampling: SamplingOptions {
                temperature: 0.7,
                seed,
                ..SamplingOptions::default()
            },
            json_schema: schema,
            ..GenerateOptions::default()
        },
    )
}

fn plan_schema() -> Value {
    json!({
        "title": "Kitchen plan",
        "type": "object",
        "properties": {
            "tool": {"type": "string", "enum": ["knife", "spoon", "pan"]},
            "steps": {
                "type": "array",
                "items": {"type": "string", "maxLength": 40},
                "minItems": 1,
                "maxItems": 3
            }
        },
        "required": ["tool", "steps"]
    })
}

fn remote_error(e: &EngineError) -> &RemoteError {
    match e {
        EngineError::Backend(inner) => inner
            .downcast_ref::<RemoteError>()
            .unwrap_or_else(|| panic!("not a remote error: {e}")),
        other => panic!("not a backend error: {other}"),
    }
}

/// How the stand-in proxy treats a chat request before (maybe) forwarding it.
#[derive(Clone)]
enum Behaviour {
    /// Refuses `json_schema` as servers without structured outputs do; forwards the rest.
    OnlyJsonObject,
    /// Drops `response_format` and forwards: the server ignores the schema.
    IgnoresSchema,
    /// Answers these statuses (with an optional `Retry-After`) first, then forwards.
    FailsFirst(Vec<(u16, Option<&'static str>)>),
    /// 401, echoing the key it got in the message (as some servers do).
    EchoesKey,
}

/// What the proxy saw.
#[derive(Default)]
struct Seen {
    bodies: Vec<Value>,
    at: Vec<Instant>,
}

/// A stand-in server on 127.0.0.1 in front of a real one.
struct Proxy {
    base_url: String,
    seen: Arc<Mutex<Seen>>,
    shutdown: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Drop for Proxy {
    fn drop(&mut self) {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Proxy {
    fn start(upstream: &str, behaviour: Behaviour) -> Proxy {
        let seen = Arc::new(Mutex::new(Seen::default()));
        let state = (
            upstream.to_owned(),
            Arc::new(Mutex::new(behaviour)),
            seen.clone(),
        );
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        listener.set_nonblocking(true).unwrap();
        let port = listener.local_addr().unwrap().port();
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let thread = std::thread::spawn(move || {
            let runtime = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .unwrap();
            runtime.block_on(async move {
                let app = axum::Router::new()
                    .route("/v1/chat/completions", axum::routing::post(proxy_chat))
                    .with_state(state);
                let listener = tokio::net::TcpListener::from_std(listener).unwrap();
                axum::serve(listener, app)
                    .with_graceful_shutdown(async {
                        let _ = rx.await;
                    })
                    .await
                    .unwrap();
            });
        });
        Proxy {
            base_url: format!("http://127.0.0.1:{port}/v1"),
            seen,
            shutdown: Some(tx),
            thread: Some(thread),
        }
    }

    fn bodies(&self) -> Vec<Value> {
        self.seen.lock().unwrap().bodies.clone()
    }
}

type ProxyState = (String, Arc<Mutex<Behaviour>>, Arc<Mutex<Seen>>);

fn error_reply(status: u16, message: String, retry_after: Option<&str>) -> Response {
    let body = json!({"error": {"message": message, "type": "invalid_request_error"}});
    let mut response = (StatusCode::from_u16(status).unwrap(), axum::Json(body)).into_response();
    if let Some(seconds) = retry_after {
        response
            .headers_mut()
            .insert("retry-after", seconds.parse().unwrap());
    }
    response
}

async fn proxy_chat(
    axum::extract::State((upstream, behaviour, seen)): axum::extract::State<ProxyState>,
    headers: axum::http::HeaderMap,
    body: Bytes,
) -> Response {
    let mut body: Value = serde_json::from_slice(&body).unwrap();
    {
        let mut seen = seen.lock().unwrap();
        seen.bodies.push(body.clone());
        seen.at.push(Instant::now());
    }
    let failure = match &mut *behaviour.lock().unwrap() {
        Behaviour::FailsFirst(failures) if !failures.is_empty() => Some(failures.remove(0)),
        _ => None,
    };
    if let Some((status, retry_after)) = failure {
        return error_reply(status, format!("stand-in failure {status}"), retry_after);
    }
    let behaviour = behaviour.lock().unwrap().clone();
    match behaviour {
        Behaviour::OnlyJsonObject if body["response_format"]["type"] == "json_schema" => {
            return error_reply(
                400,
                "'response_format.type' must be one of 'json_object' or 'text'".into(),
                None,
            );
        }
        Behaviour::IgnoresSchema => {
            body.as_object_mut().unwrap().remove("response_format");
        }
        Behaviour::EchoesKey => {
            let given = headers
                .get("authorization")
                .and_then(|v| v.to_str().ok())
                .unwrap_or("")
                .to_owned();
            return error_reply(401, format!("Incorrect API key provided: {given}"), None);
        }
        _ => {}
    }
    let url = format!("{upstream}/chat/completions");
    let reply = tokio::task::spawn_blocking(move || {
        match ureq::post(&url).send_string(&body.to_string()) {
            Ok(r) => (r.status(), r.into_string().unwrap()),
            Err(ureq::Error::Status(code, r)) => (code, r.into_string().unwrap()),
            Err(e) => (
                502,
                json!({"error": {"message": e.to_string()}}).to_string(),
            ),
        }
    })
    .await
    .unwrap();
    (
        StatusCode::from_u16(reply.0).unwrap(),
        [("content-type", "application/json")],
        reply.1,
    )
        .into_response()
}

#[test]
fn plain_and_constrained_generations_come_back_and_validate() {
    let server = llama_server(&model_path(SMOLLM2), 4);
    let mut model = OpenAiChat::new("smollm2", config(&server.base_url)).unwrap();
    assert_eq!(model.model_id(), "openai:smollm2");
    assert!(!model.provenance().bit_reproducible);

    let plain = model
        .generate(&chat("Name one fruit.", 24, 1, None))
        .unwrap_or_else(|e| panic!("{e}\n{}", server.log()));
    assert!(!plain.text.trim().is_empty(), "empty reply");
    assert!(matches!(
        plain.stats.stop_reason,
        StopReason::EndOfTurn | StopReason::MaxTokens
    ));
    assert!(plain.stats.prompt_tokens > 0);
    assert!((1..=24).contains(&plain.stats.generated_tokens));

    // Four constrained requests in flight at once, each checked here against the schema.
    let schema = plan_schema();
    let requests: Vec<GenerateRequest> = (0..4)
        .map(|seed| {
            chat(
                "Plan how to cut an apple. Answer in JSON.",
                200,
                seed,
                Some(schema.clone()),
            )
        })
        .collect();
    let generations = model
        .generate_batch(&requests)
        .unwrap_or_else(|e| panic!("{e}\n{}", server.log()));
    assert_eq!(generations.len(), 4);
    let closed = {
        let mut s = schema.clone();
        retask::engine::json::schema::close_objects(&mut s);
        s
    };
    for generation in &generations {
        assert_eq!(generation.stats.stop_reason, StopReason::ConstraintComplete);
        let document = parse_json_generation(generation).unwrap();
        assert!(
            jsonschema::is_valid(&closed, &document),
            "invalid: {document}"
        );
    }
    let usage = model.usage();
    assert_eq!(usage.requests, 5);
    assert_eq!(usage.invalid_replies, 0, "llama-server enforces the schema");
    assert!(usage.prompt_tokens > 0 && usage.completion_tokens > 0);
    assert_eq!(model.json_mode(), JsonMode::Auto);
}

#[test]
fn a_server_without_json_schema_support_is_detected_and_asked_for_json_objects() {
    let server = llama_server(&model_path(SMOLLM2), 1);
    let proxy = Proxy::start(&server.base_url, Behaviour::OnlyJsonObject);
    let model = OpenAiChat::new(
        "smollm2",
        RemoteConfig {
            invalid_reply_retries: 5,
            ..config(&proxy.base_url)
        },
    )
    .unwrap();
    let schema = json!({
        "type": "object",
        "properties": {"answer": {"type": "string", "maxLength": 60}},
        "required": ["answer"]
    });
    let result = model.complete(&chat("What is a spoon for?", 80, 3, Some(schema.clone())));
    assert_eq!(model.json_mode(), JsonMode::Object);
    let bodies = proxy.bodies();
    assert_eq!(bodies[0]["response_format"]["type"], "json_schema");
    assert!(bodies[1..]
        .iter()
        .all(|b| b["response_format"] == json!({"type": "json_object"})));
    // The schema travels in the system message instead.
    let system = bodies[1]["messages"][0]["content"].as_str().unwrap();
    assert!(system.contains("\"answer\""), "{system}");
    // The model (135M parameters, unconstrained by the schema) may miss it; either way a
    // document that comes back is valid, and a miss is the bounded, named error.
    match result {
        // A reply cut by max_tokens is handed back as such (finish_reason "length"), so that
        // `generate_json` names it as an incomplete document rather than an invalid one.
        Ok(generation) if generation.stats.stop_reason == StopReason::MaxTokens => {
            assert!(parse_json_generation(&generation).is_err());
        }
        Ok(generation) => {
            let document = parse_json_generation(&generation).unwrap();
            assert!(document["answer"].is_string(), "{document}");
        }
        Err(RemoteError::InvalidDocument { attempts, mode, .. }) => {
            assert_eq!(attempts, 6);
            assert_eq!(mode, "json_object");
        }
        Err(e) => panic!("{e}"),
    }
}

#[test]
fn a_server_that_ignores_the_schema_gets_bounded_retries_then_a_clear_error() {
    let server = llama_server(&model_path(SMOLLM2), 1);
    let proxy = Proxy::start(&server.base_url, Behaviour::IgnoresSchema);
    let mut model = OpenAiChat::new("smollm2", config(&proxy.base_url)).unwrap();
    let schema = json!({
        "title": "Code",
        "type": "object",
        "properties": {"code": {"const": "XK-42-QZ"}},
        "required": ["code"]
    });
    let err = model
        .generate(&chat("Say hello.", 24, 7, Some(schema)))
        .unwrap_err();
    match remote_error(&err) {
        RemoteError::InvalidDocument {
            schema, attempts, ..
        } => {
            assert_eq!(schema, "Code");
            assert_eq!(*attempts, 3);
        }
        other => panic!("{other}"),
    }
    assert!(err.to_string().contains("JSON schema `Code`"), "{err}");
    let bodies = proxy.bodies();
    assert_eq!(bodies.len(), 3, "one try and two retries");
    let seeds: std::collections::BTreeSet<u64> =
        bodies.iter().map(|b| b["seed"].as_u64().unwrap()).collect();
    assert_eq!(seeds.len(), 3, "each retry is a new draw: {seeds:?}");
    assert_eq!(model.usage().invalid_replies, 3);
}

#[test]
fn rate_limits_and_server_errors_are_retried_honouring_retry_after() {
    let server = llama_server(&model_path(SMOLLM2), 1);
    let proxy = Proxy::start(
        &server.base_url,
        Behaviour::FailsFirst(vec![(429, Some("1")), (503, None)]),
    );
    let model = OpenAiChat::new("smollm2", config(&proxy.base_url)).unwrap();
    let generation = model
        .complete(&chat("Name one vegetable.", 16, 1, None))
        .unwrap();
    assert!(!generation.text.is_empty());
    assert_eq!(model.usage().retries, 2);
    let at = proxy.seen.lock().unwrap().at.clone();
    assert_eq!(at.len(), 3);
    // The 429 said one second; the backoff after the 503 alone would be ~50 ms.
    assert!(
        at[1] - at[0] >= Duration::from_millis(950),
        "Retry-After not honoured: {:?}",
        at[1] - at[0]
    );

    // A 400 is the request's fault: no retry.
    let refusing = Proxy::start(
        &server.base_url,
        Behaviour::FailsFirst(vec![(400, None); 4]),
    );
    let model = OpenAiChat::new("smollm2", config(&refusing.base_url)).unwrap();
    match model.complete(&chat("Hi.", 8, 1, None)).unwrap_err() {
        RemoteError::Status {
            status, attempts, ..
        } => assert_eq!((status, attempts), (400, 1)),
        other => panic!("{other}"),
    }
    assert_eq!(refusing.bodies().len(), 1);
}

#[test]
fn the_api_key_is_sent_but_never_shown() {
    let server = llama_server(&model_path(SMOLLM2), 1);
    let proxy = Proxy::start(&server.base_url, Behaviour::EchoesKey);
    let key = "sk-test-7f3a9c1e5b";
    let config = RemoteConfig {
        api_key: ApiKey::new(key),
        ..config(&proxy.base_url)
    };
    assert!(!format!("{config:?}").contains(key));
    let mut model = OpenAiChat::new("smollm2", config).unwrap();
    let err = model.generate(&chat("Hi.", 8, 1, None)).unwrap_err();
    let shown = format!("{err} {err:?}");
    assert!(!shown.contains(key), "{shown}");
    assert!(shown.contains("Bearer ***"), "{shown}");
    assert!(
        shown.contains("OPENAI_API_KEY"),
        "the fix is named: {shown}"
    );

    // Nothing listens: a transport error after the bounded retries, naming the URL.
    let port = crate::support::http::free_port();
    let base = format!("http://127.0.0.1:{port}/v1");
    let model = OpenAiChat::new(
        "smollm2",
        RemoteConfig {
            max_retries: 1,
            ..RemoteConfig {
                base_url: base.clone(),
                initial_backoff: Duration::from_millis(10),
                ..RemoteConfig::default()
            }
        },
    )
    .unwrap();
    let err = model.complete(&chat("Hi.", 8, 1, None)).unwrap_err();
    assert!(
        matches!(err, RemoteError::Transport { attempts: 2, .. }),
        "{err}"
    );
    assert!(err.to_string().contains(&base), "{err}");
}
