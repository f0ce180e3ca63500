//! `retask serve` over plain HTTP: every refusal is an OpenAI-shaped error with the right
//! status that names the problem; a client that disconnects mid-stream frees its sequence; a
//! bounded load test (200 requests from 8 concurrent clients) has no failed request and leaves
//! nothing running; Ctrl-C lets in-flight requests finish and exits cleanly.

use crate::support::http::{request, retask_serve, ChildServer};
use crate::support::models::SMOLLM2;
use serde_json::{json, Value};
use std::io::{Read, Write};
use std::time::{Duration, Instant};

const KEY: &str = "k-8e2f";

fn chat_body(content: &str, max_tokens: usize, extra: Value) -> String {
    let mut body = json!({
        "model": SMOLLM2,
        "messages": [{"role": "user", "content": content}],
        "max_tokens": max_tokens,
        "temperature": 0,
    });
    body.as_object_mut()
        .unwrap()
        .extend(extra.as_object().unwrap().clone());
    body.to_string()
}

fn url(server: &ChildServer, path: &str) -> String {
    format!("{}{path}", server.base_url.trim_end_matches("/v1"))
}

/// `/health` once nothing is queued or running (the load counters return to zero).
fn wait_idle(server: &ChildServer, within: Duration) -> Value {
    let deadline = Instant::now() + within;
    loop {
        let (status, health) = request("GET", &url(server, "/health"), None, None);
        assert_eq!(status, 200);
        if health["queued"] == 0 && health["running"] == 0 {
            return health;
        }
        assert!(
            Instant::now() < deadline,
            "still busy after {within:?}: {health}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Checks an error response: status, OpenAI's shape, and words the message must contain.
#[track_caller]
fn assert_error(got: (u16, Value), status: u16, words: &[&str]) -> Value {
    let (got_status, body) = got;
    assert_eq!(got_status, status, "{body}");
    let error = &body["error"];
    let message = error["message"]
        .as_str()
        .unwrap_or_else(|| panic!("not OpenAI-shaped: {body}"));
    assert!(error["type"].is_string(), "{body}");
    for word in words {
        assert!(message.contains(word), "`{word}` not in: {message}");
    }
    error.clone()
}

#[test]
fn bad_requests_get_openai_shaped_errors_naming_the_problem() {
    let server = retask_serve(&[
        "--api-key",
        KEY,
        "--max-body-bytes",
        "65536",
        "--max-prompt-tokens",
        "256",
        "--max-tokens",
        "64",
        "--no-embedder",
    ]);
    let chat = url(&server, "/v1/chat/completions");
    let post = |key: Option<&str>, body: &str| request("POST", &chat, key, Some(body));
    let ok = chat_body("Hi.", 4, json!({}));

    let e = assert_error(post(None, &ok), 401, &["API key"]);
    assert_eq!(e["code"], "invalid_api_key");
    assert_error(post(Some("wrong"), &ok), 401, &["API key"]);
    assert_error(
        request("GET", &url(&server, "/v1/models"), None, None),
        401,
        &[],
    );
    // Health needs no key (and tells nothing but load counters).
    assert_eq!(request("GET", &url(&server, "/health"), None, None).0, 200);

    assert_error(post(Some(KEY), "{\"model\": "), 400, &["not valid JSON"]);
    assert_error(post(Some(KEY), "{\"model\": \"x\"}"), 400, &["messages"]);
    let e = assert_error(
        post(Some(KEY), &ok.replace(SMOLLM2, "gpt-4o")),
        400,
        &["gpt-4o", SMOLLM2],
    );
    assert_eq!(e["code"], "model_not_found");
    let unique = json!({"response_format": {"type": "json_schema", "json_schema": {"name": "x",
        "schema": {"type": "array", "items": {"type": "string"}, "uniqueItems": true}}}});
    let e = assert_error(
        post(Some(KEY), &chat_body("Hi.", 4, unique)),
        400,
        &["uniqueItems"],
    );
    assert_eq!(e["param"], "response_format.json_schema.schema");
    let e = assert_error(
        post(Some(KEY), &chat_body("Hi.", 65, json!({}))),
        400,
        &["64"],
    );
    assert_eq!(e["param"], "max_tokens");
    let e = assert_error(
        post(Some(KEY), &chat_body("Hi.", 4, json!({"n": 2}))),
        400,
        &["n = 1"],
    );
    assert_eq!(e["param"], "n");
    assert_error(
        post(Some(KEY), &chat_body("Hi.", 4, json!({"temperature": 3}))),
        400,
        &["temperature"],
    );
    let long = "cup plate bowl ".repeat(200);
    let e = assert_error(
        post(Some(KEY), &chat_body(&long, 4, json!({}))),
        400,
        &["256"],
    );
    assert_eq!(e["code"], "context_length_exceeded");
    // A client that writes its whole body before it reads (ureq, like most) must still get
    // the 413, not a broken pipe: the server reads an oversized body to its end (up to a
    // bound) before it answers. Bodies far past the socket buffers make that race certain.
    for size in [100_000, 1 << 20, 4 << 20] {
        let huge = chat_body(&"a".repeat(size), 4, json!({}));
        for _ in 0..3 {
            let e = assert_error(post(Some(KEY), &huge), 413, &["65536"]);
            assert_eq!(e["code"], "request_too_large");
        }
        // The same for a refusal that comes before the body is parsed.
        assert_error(post(None, &huge), 401, &["API key"]);
    }
    assert_error(
        request("GET", &url(&server, "/v1/nothing"), Some(KEY), None),
        404,
        &["/v1/nothing"],
    );
    // No embedder was loaded.
    assert_error(
        request(
            "POST",
            &url(&server, "/v1/embeddings"),
            Some(KEY),
            Some(r#"{"model": "all-minilm-l6-v2", "input": "x"}"#),
        ),
        400,
        &["no embedding model"],
    );
    // After all that, the server still answers and nothing is left running.
    let (status, body) = post(Some(KEY), &ok);
    assert_eq!(status, 200, "{body}");
    wait_idle(&server, Duration::from_secs(30));
}

#[test]
fn embedding_requests_are_bounded_and_checked() {
    let server = retask_serve(&["--no-model"]);
    let post = |body: &str| request("POST", &url(&server, "/v1/embeddings"), None, Some(body));
    let model = retask::store::DEFAULT_EMBEDDER;
    assert_error(
        post(&json!({"model": model, "input": [1, 2, 3]}).to_string()),
        400,
        &["token ids"],
    );
    assert_error(
        post(&json!({"model": model, "input": []}).to_string()),
        400,
        &["0 texts"],
    );
    assert_error(
        post(&json!({"model": model, "input": "x", "dimensions": 100}).to_string()),
        400,
        &["384"],
    );
    assert_error(
        post(&json!({"model": model, "input": "x", "encoding_format": "int8"}).to_string()),
        400,
        &["int8"],
    );
    let (status, body) = post(&json!({"model": model, "input": ["a cup", "a pan"]}).to_string());
    assert_eq!(status, 200, "{body}");
    assert_eq!(body["object"], "list");
    assert_eq!(body["data"][1]["index"], 1);
    assert_eq!(body["data"][0]["embedding"].as_array().unwrap().len(), 384);
    // A chat request to an embeddings-only server names what is missing.
    assert_error(
        request(
            "POST",
            &url(&server, "/v1/chat/completions"),
            None,
            Some(&chat_body("Hi.", 4, json!({}))),
        ),
        400,
        &["no chat model"],
    );
}

/// Sends a streaming request over a raw socket and returns the socket after the first
/// content delta arrived.
fn start_stream(server: &ChildServer, body: &str) -> std::net::TcpStream {
    let address = server
        .base_url
        .trim_start_matches("http://")
        .trim_end_matches("/v1");
    let mut socket = std::net::TcpStream::connect(address).unwrap();
    socket
        .set_read_timeout(Some(Duration::from_secs(120)))
        .unwrap();
    write!(
        socket,
        "POST /v1/chat/completions HTTP/1.1\r\nHost: {address}\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    let mut seen = Vec::new();
    let mut buffer = [0u8; 4096];
    while !String::from_utf8_lossy(&seen).contains("\"content\":\"") || seen.len() < 600 {
        let n = socket.read(&mut buffer).unwrap();
        assert!(
            n > 0,
            "the stream ended early: {}",
            String::from_utf8_lossy(&seen)
        );
        seen.extend_from_slice(&buffer[..n]);
    }
    assert!(String::from_utf8_lossy(&seen).starts_with("HTTP/1.1 200"));
    socket
}

#[test]
fn a_client_that_disconnects_mid_stream_frees_its_sequence() {
    let server = retask_serve(&["--no-embedder", "--max-tokens", "4096"]);
    let body = chat_body(
        "Write a very long story about a kitchen.",
        3000,
        json!({"stream": true, "ignore_eos": true}),
    );
    let socket = start_stream(&server, &body);
    let (_, busy) = request("GET", &url(&server, "/health"), None, None);
    assert_eq!(busy["running"], 1, "{busy}");
    drop(socket);
    let started = Instant::now();
    let idle = wait_idle(&server, Duration::from_secs(120));
    assert_eq!(idle["cancelled"], 1, "{idle}");
    eprintln!(
        "sequence freed {:?} after the disconnect",
        started.elapsed()
    );
    // The model is free for the next client.
    let (status, reply) = request(
        "POST",
        &url(&server, "/v1/chat/completions"),
        None,
        Some(&chat_body("Hi.", 4, json!({}))),
    );
    assert_eq!(status, 200, "{reply}");
}

#[test]
fn two_hundred_requests_from_eight_clients_all_succeed_and_nothing_leaks() {
    let server = retask_serve(&["--no-embedder", "--slots", "8"]);
    let chat = url(&server, "/v1/chat/completions");
    let failures = std::sync::Mutex::new(Vec::new());
    let tokens = std::sync::atomic::AtomicUsize::new(0);
    std::thread::scope(|scope| {
        for client in 0..8 {
            let (chat, failures, tokens) = (&chat, &failures, &tokens);
            scope.spawn(move || {
                for i in 0..25 {
                    // Every fifth request streams, every third is constrained.
                    let mut extra = json!({"seed": client * 100 + i, "temperature": 0.8});
                    if i % 5 == 0 {
                        extra["stream"] = json!(true);
                    }
                    if i % 3 == 0 {
                        extra["response_format"] = json!({"type": "json_object"});
                    }
                    let body = chat_body(&format!("Name kitchen item number {i}."), 8, extra);
                    let (status, reply) = if i % 5 == 0 {
                        let r = ureq::post(chat).send_string(&body);
                        match r {
                            Ok(r) => {
                                let text = r.into_string().unwrap();
                                let done = text.trim_end().ends_with("data: [DONE]");
                                (
                                    if done { 200 } else { 599 },
                                    json!({"usage": {"completion_tokens": 1}}),
                                )
                            }
                            Err(e) => (598, json!(e.to_string())),
                        }
                    } else {
                        request("POST", chat, None, Some(&body))
                    };
                    if status == 200 {
                        let n = reply["usage"]["completion_tokens"].as_u64().unwrap_or(0);
                        tokens.fetch_add(n as usize, std::sync::atomic::Ordering::Relaxed);
                    } else {
                        failures.lock().unwrap().push((client, i, status, reply));
                    }
                }
            });
        }
    });
    let failures = failures.into_inner().unwrap();
    assert!(failures.is_empty(), "failed requests: {failures:?}");
    assert!(tokens.into_inner() > 200);
    let idle = wait_idle(&server, Duration::from_secs(30));
    assert!(
        idle["batched_steps"].as_u64().unwrap() > 0,
        "never decoded together: {idle}"
    );
}

#[test]
fn ctrl_c_lets_in_flight_requests_finish_then_exits() {
    let mut server = retask_serve(&["--no-embedder"]);
    let body = chat_body(
        "Tell me about cups.",
        48,
        json!({"stream": true, "ignore_eos": true}),
    );
    let mut socket = start_stream(&server, &body);
    let status = server.interrupt(Duration::from_secs(120));
    let mut rest = String::new();
    socket.read_to_string(&mut rest).unwrap();
    assert!(
        rest.contains("\"finish_reason\":\"length\"") && rest.contains("data: [DONE]"),
        "the in-flight stream was cut: {rest}"
    );
    let status = status.expect("retask serve did not exit after Ctrl-C");
    assert!(status.success(), "exit status {status}\n{}", server.log());
    assert!(server.log().contains("shutting down"), "{}", server.log());
}
