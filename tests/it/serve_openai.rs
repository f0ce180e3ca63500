//! `retask serve` with real clients: the official `openai` Python package (from PyPI, in a
//! venv made by `scripts/openai-python.sh`, or `$OPENAI_PYTHON`) for chat, streaming,
//! JSON-schema output and embeddings; and this crate's own remote client, so both halves of
//! the HTTP support are checked against each other.

use crate::support::embed::{cosine, default_embedder};
use crate::support::http::retask_serve;
use crate::support::models::SMOLLM2;
use retask::engine::embed::Embedder;
use retask::engine::json::parse_json_generation;
use retask::engine::{GenerateOptions, GenerateRequest, Message, SamplingOptions, StopReason};
use retask::remote::{ApiKey, OpenAiChat, OpenAiEmbedder, RemoteConfig};
use retask::store::DEFAULT_EMBEDDER;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

const KEY: &str = "test-key-5d1c";

fn python() -> PathBuf {
    if let Some(path) = std::env::var_os("OPENAI_PYTHON") {
        return PathBuf::from(path);
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/openai-python.sh");
    let out = Command::new("bash")
        .arg(script)
        .stderr(Stdio::inherit())
        .output()
        .expect("run scripts/openai-python.sh");
    assert!(out.status.success(), "scripts/openai-python.sh failed");
    PathBuf::from(String::from_utf8(out.stdout).unwrap().trim())
}

#[test]
fn the_openai_python_client_chats_streams_gets_json_and_embeddings() {
    let server = retask_serve(&["--api-key", KEY]);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/it/serve_openai_client.py");
    let out = Command::new(python())
        .arg(&script)
        .args([SMOLLM2, DEFAULT_EMBEDDER])
        .env("OPENAI_BASE_URL", &server.base_url)
        .env("OPENAI_API_KEY", KEY)
        .output()
        .expect("run the Python client");
    assert!(
        out.status.success(),
        "the Python client failed:\n{}\nserver log:\n{}",
        String::from_utf8_lossy(&out.stderr),
        server.log()
    );
    let r: Value = serde_json::from_slice(&out.stdout).unwrap();

    assert_eq!(r["models"], json!([DEFAULT_EMBEDDER, SMOLLM2]));

    let chat = &r["chat"];
    assert_eq!(chat["object"], "chat.completion");
    assert_eq!(chat["role"], "assistant");
    assert!(!chat["content"].as_str().unwrap().trim().is_empty());
    assert!(["stop", "length"].contains(&chat["finish_reason"].as_str().unwrap()));
    let completion = chat["completion_tokens"].as_u64().unwrap();
    assert!((1..=32).contains(&completion));
    assert_eq!(
        chat["total_tokens"].as_u64().unwrap(),
        chat["prompt_tokens"].as_u64().unwrap() + completion
    );

    // Streamed as it was decoded: many deltas, then the finish reason and the usage.
    let stream = &r["stream"];
    let chunks = stream["chunks"].as_array().unwrap();
    assert!(chunks.len() > 3, "not streamed: {chunks:?}");
    assert!(["stop", "length"].contains(&stream["finish_reason"].as_str().unwrap()));
    assert!(stream["completion_tokens"].as_u64().unwrap() >= 1);

    let structured = &r["json_schema"];
    assert_eq!(structured["finish_reason"], "stop");
    assert!(
        jsonschema::is_valid(&structured["schema"], &structured["document"]),
        "{}",
        structured["document"]
    );
    assert!(r["json_object"].is_object());

    let embeddings = &r["embeddings"];
    let local = default_embedder(2);
    let texts: Vec<&str> = embeddings["texts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_str().unwrap())
        .collect();
    let expected = local.embed(&texts).unwrap();
    let vector = |v: &Value| -> Vec<f32> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap() as f32)
            .collect()
    };
    for (got, want) in embeddings["vectors"]
        .as_array()
        .unwrap()
        .iter()
        .zip(&expected)
    {
        let got = vector(got);
        assert_eq!(got.len(), want.len());
        assert!(cosine(&got, want) > 0.9999);
    }
    assert!(cosine(&vector(&embeddings["float_vector"]), &expected[0]) > 0.9999);
    assert!(embeddings["prompt_tokens"].as_u64().unwrap() > 4);

    let errors = &r["errors"];
    assert_eq!(errors["unknown_model"]["status"], 400);
    assert!(errors["unknown_model"]["message"]
        .as_str()
        .unwrap()
        .contains("no-such-model"));
    assert_eq!(errors["wrong_key"]["status"], 401);
}

#[test]
fn the_crates_own_client_runs_constrained_generations_and_embeddings_on_retask_serve() {
    let server = retask_serve(&["--api-key", KEY]);
    let config = RemoteConfig {
        base_url: server.base_url.clone(),
        api_key: ApiKey::new(KEY),
        parallel: 4,
        ..RemoteConfig::default()
    };
    let mut model = OpenAiChat::new(SMOLLM2, config.clone()).unwrap();
    let schema = json!({
        "type": "object",
        "properties": {
            "object": {"type": "string", "enum": ["cup", "plate", "bowl"]},
            "clean": {"type": "boolean"}
        },
        "required": ["object", "clean"]
    });
    let requests: Vec<GenerateRequest> = (0..4)
        .map(|seed| {
            GenerateRequest::chat(
                vec![Message::user(
                    "Which dish is on the table, and is it clean?",
                )],
                GenerateOptions {
                    max_tokens: 60,
                    sampling: SamplingOptions {
                        seed,
                        ..SamplingOptions::default()
                    },
                    json_schema: Some(schema.clone()),
                    ..GenerateOptions::default()
                },
            )
        })
        .collect();
    let generations = retask::engine::TextGenerator::generate_batch(&mut model, &requests)
        .unwrap_or_else(|e| panic!("{e}\n{}", server.log()));
    for generation in &generations {
        assert_eq!(generation.stats.stop_reason, StopReason::ConstraintComplete);
        let document = parse_json_generation(generation).unwrap();
        assert!(["cup", "plate", "bowl"].contains(&document["object"].as_str().unwrap()));
        assert!(document["clean"].is_boolean());
    }
    let usage = model.usage();
    assert_eq!((usage.requests, usage.invalid_replies), (4, 0));

    let remote = OpenAiEmbedder::new(DEFAULT_EMBEDDER, config).unwrap();
    assert_eq!(remote.model_id(), format!("openai:{DEFAULT_EMBEDDER}"));
    assert_eq!(remote.dim(), 384);
    let texts: Vec<String> = (0..300)
        .map(|i| format!("put cup {i} in the sink"))
        .collect();
    let refs: Vec<&str> = texts.iter().map(String::as_str).collect();
    let got = remote.embed(&refs).unwrap();
    let want = default_embedder(2).embed(&refs).unwrap();
    assert_eq!(got.len(), 300);
    for (g, w) in got.iter().zip(&want) {
        assert!(cosine(g, w) > 0.9999);
    }
}
