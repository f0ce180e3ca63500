//! The CLI on an OpenAI-compatible server: `retask transfer` and `retask eval` with
//! `--model openai:NAME --base-url URL` against a real llama.cpp `llama-server` on 127.0.0.1
//! serving SmolLM2 135M (`support::http::llama_server`, started and stopped here). Kept small
//! (one variant, no rewrite, two pairs): the outputs validate against their JSON Schemas, and
//! the token usage the server reported reaches the evaluation summary.

use crate::support::http::{llama_server, ChildServer};
use crate::support::models::{model_path, SMOLLM2};
use retask::eval::record::EvalRecord;
use retask::eval::summary::Summary;
use retask::transfer::TransferResult;
use serde_json::Value;
use std::process::{Command, Output};

fn retask(server: &ChildServer, args: &[&str]) -> Output {
    let out = Command::new(env!("CARGO_BIN_EXE_retask"))
        .args(args)
        .args(["--model", "openai:smollm2", "--base-url", &server.base_url])
        .args(["--parallel", "2"])
        .env_remove("OPENAI_API_KEY")
        .output()
        .expect("run retask");
    assert!(
        out.status.success(),
        "retask {args:?} failed: {}\nserver log:\n{}",
        String::from_utf8_lossy(&out.stderr),
        server.log()
    );
    out
}

/// A counter of llama-server's Prometheus `/metrics` (`llamacpp:NAME`).
fn server_metric(server: &ChildServer, name: &str) -> f64 {
    let url = server.base_url.trim_end_matches("/v1").to_owned() + "/metrics";
    let text = ureq::get(&url).call().unwrap().into_string().unwrap();
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .find_map(|l| l.strip_prefix(&format!("llamacpp:{name} ")))
        .unwrap_or_else(|| panic!("no llamacpp:{name} in /metrics:\n{text}"))
        .trim()
        .parse()
        .unwrap()
}

#[test]
fn transfer_and_eval_run_on_llama_server_and_validate() {
    let server = llama_server(&model_path(SMOLLM2), 2);

    // One transfer of an example task.
    let out = retask(
        &server,
        &[
            "transfer",
            "--task",
            "examples/tasks/wash-vegetables.json",
            "--variant",
            "direct",
            "--rounds",
            "0",
            "--json",
        ],
    );
    let value: Value = serde_json::from_slice(&out.stdout).expect("--json prints one result");
    let schema = TransferResult::json_schema();
    let validator = jsonschema::validator_for(&schema).unwrap();
    if let Err(e) = validator.validate(&value) {
        panic!("the transfer's result does not validate: {e}\n{value}");
    }
    let result: TransferResult = serde_json::from_value(value).unwrap();
    assert_eq!(result.model, "openai:smollm2");
    assert!(!result.target_sequence.steps.is_empty(), "no S_t");
    assert!(
        result.calls.iter().all(|c| c.prompt_tokens > 0),
        "{:?}",
        result.calls
    );

    // A two-pair evaluation of one variant.
    let dir = tempfile::tempdir().unwrap();
    let predicted_before = server_metric(&server, "tokens_predicted_total");
    retask(
        &server,
        &[
            "eval",
            "--variants",
            "direct",
            "--limit",
            "2",
            "--rounds",
            "0",
            "--out",
            dir.path().to_str().unwrap(),
        ],
    );
    let predicted = server_metric(&server, "tokens_predicted_total") - predicted_before;
    let schema = EvalRecord::json_schema();
    let validator = jsonschema::validator_for(&schema).unwrap();
    let text =
        std::fs::read_to_string(dir.path().join(retask::eval::results::RESULTS_FILE)).unwrap();
    let mut records = Vec::new();
    for line in text.lines() {
        let value: Value = serde_json::from_str(line).unwrap();
        if let Err(e) = validator.validate(&value) {
            panic!("a record does not validate: {e}\n{value}");
        }
        records.push(serde_json::from_value::<EvalRecord>(value).unwrap());
    }
    assert_eq!(records.len(), 2, "two pairs × one variant");
    assert!(records.iter().all(|r| r.model == "openai:smollm2"));

    // The server's usage reaches the summary: every record counts the tokens of its calls,
    // the summary adds them up, and the decoded tokens are the ones the server decoded.
    let summary: Summary = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join(retask::eval::SUMMARY_JSON)).unwrap(),
    )
    .unwrap();
    let usage = &summary.usage;
    let prompt: usize = records.iter().map(|r| r.tokens.prompt).sum();
    let generated: usize = records.iter().map(|r| r.tokens.generated).sum();
    assert!(prompt > 0 && generated > 0, "{:?}", usage);
    assert_eq!(
        (usage.prompt_tokens, usage.generated_tokens),
        (prompt, generated)
    );
    // The server also decoded what no record keeps: the calls of a transfer that failed
    // (records keep the error, not the calls). So the summary's count is at most the server's,
    // and equal to it when every transfer succeeded.
    let failed: Vec<&str> = records.iter().filter_map(|r| r.error.as_deref()).collect();
    if failed.is_empty() {
        assert_eq!(
            usage.generated_tokens as f64, predicted,
            "decoded tokens in the summary and on the server"
        );
    } else {
        eprintln!("failed transfers: {failed:?}");
        assert!(usage.generated_tokens as f64 <= predicted);
    }
    let md = std::fs::read_to_string(dir.path().join(retask::eval::SUMMARY_MD)).unwrap();
    let line = md
        .lines()
        .find(|l| l.starts_with("| decoded tokens"))
        .unwrap_or_else(|| panic!("summary.md has no decoded-tokens line:\n{md}"));
    assert!(line.contains(&format!("| {generated} (")), "{line}");
    let line = md
        .lines()
        .find(|l| l.starts_with("| prompt tokens"))
        .unwrap();
    assert!(line.contains(&format!("| {prompt} (")), "{line}");
}
