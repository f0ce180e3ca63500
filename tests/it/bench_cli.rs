//! `retask bench --json` on the real model: one object per model × thread count with the
//! measured rates and the decode ceiling of a read pass over the weights (issue 11 asks for
//! the bandwidth floor beside the figure). Speed is not asserted, only that the figures are
//! there and consistent; with `--json-schema`, that sparse logits gave the tokens full rows did.

use crate::support::cli::retask_ok;
use crate::support::models::{model_path, SMOLLM2};
use std::process::Command;

/// `retask bench --json` on SmolLM2 at one thread with `args`: its stdout's lines, parsed.
fn bench_rows(args: &[&str]) -> Vec<serde_json::Value> {
    model_path(SMOLLM2);
    let base = ["bench", "--json", "--model", SMOLLM2, "--threads", "1"];
    let sizes = ["--prompt-tokens", "16", "--repetitions", "1"];
    let out = retask_ok(base.iter().chain(&sizes).chain(args));
    let stdout = String::from_utf8(out.stdout).unwrap();
    stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn bench_json_reports_rates_and_the_bandwidth_ceiling_of_decoding() {
    let rows = bench_rows(&["--gen-tokens", "8"]);
    assert_eq!(rows.len(), 1, "{rows:?}");
    let row = &rows[0];
    assert_eq!(row["threads"], 1);
    let number = |key: &str| {
        row[key]
            .as_f64()
            .unwrap_or_else(|| panic!("no {key} in {row}"))
    };
    assert!(number("prompt_tps") > 0.0 && number("decode_tps") > 0.0);
    let file_bytes = std::fs::metadata(model_path(SMOLLM2)).unwrap().len();
    assert_eq!(row["weight_bytes"], file_bytes);
    // The ceiling is one pass over the weights at the measured read bandwidth.
    let ceiling = number("read_gbps") * 1e9 / file_bytes as f64;
    assert!(
        (number("decode_ceiling_tps") / ceiling - 1.0).abs() < 1e-6,
        "{row}"
    );
    let share = number("decode_share_of_ceiling");
    assert!((share - number("decode_tps") / number("decode_ceiling_tps")).abs() < 1e-9);
}

/// `--json-schema` adds constrained decoding, and greedy constrained decoding with sparse
/// logits against full rows (the committed primitive-plan schema the README's figure uses):
/// both must give the same tokens, and some sampled tokens must come from sparse logits.
#[test]
fn bench_json_schema_compares_sparse_and_full_logits() {
    let schema = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/benches/schemas/primitive-plan.json"
    );
    let rows = bench_rows(&["--gen-tokens", "64", "--json-schema", schema]);
    let row = &rows[0];
    assert_eq!(row["greedy_same_tokens"], true, "{row}");
    let share = row["greedy_sparse_token_share"].as_f64().unwrap();
    assert!(share > 0.0 && share <= 1.0, "{row}");
    assert!(row["greedy_constrained_decode_tps"].as_f64().unwrap() > 0.0);
    assert!(row["greedy_full_logits_decode_tps"].as_f64().unwrap() > 0.0);
}

/// `--depth D` measures after D tokens in the cache, as `llama-bench -d` does, and the ceiling
/// then counts the keys and values a step reads besides the weights: SmolLM2's 30 layers × 3
/// KV heads × 64 dimensions, keys and values in f16, at the depth plus half the generation.
#[test]
fn bench_json_at_a_depth_counts_the_cache_in_the_ceiling() {
    let rows = bench_rows(&["--gen-tokens", "8", "--depth", "64"]);
    let row = &rows[0];
    assert_eq!(row["depth"], 64, "{row}");
    let kv_bytes = 30 * 3 * 64 * 2 * 2 * (64 + 8 / 2);
    assert_eq!(row["kv_bytes_read"], kv_bytes, "{row}");
    let number = |key: &str| {
        row[key]
            .as_f64()
            .unwrap_or_else(|| panic!("no {key} in {row}"))
    };
    assert!(
        number("prompt_tps") > 0.0 && number("decode_tps") > 0.0,
        "{row}"
    );
    let file_bytes = std::fs::metadata(model_path(SMOLLM2)).unwrap().len();
    let ceiling = number("read_gbps") * 1e9 / (file_bytes + kv_bytes as u64) as f64;
    assert!(
        (number("decode_ceiling_tps") / ceiling - 1.0).abs() < 1e-6,
        "{row}"
    );
}

/// A llama.cpp tool that cannot be started is named with the variable that pointed at it and
/// the command that builds it, for each of the two tools.
#[test]
fn a_missing_llama_cpp_tool_is_named_with_its_variable() {
    model_path(SMOLLM2);
    for (variable, tool, extra) in [
        ("LLAMA_BENCH", "llama-bench", &[][..]),
        (
            "LLAMA_BATCHED_BENCH",
            "llama-batched-bench",
            &["--batch", "1,2"][..],
        ),
    ] {
        let missing = std::env::temp_dir().join(format!("retask-no-{tool}"));
        let out = Command::new(env!("CARGO_BIN_EXE_retask"))
            .args(["bench", "--model", SMOLLM2, "--threads", "1"])
            .args([
                "--prompt-tokens",
                "16",
                "--gen-tokens",
                "4",
                "--repetitions",
                "1",
            ])
            .args(extra)
            .env_remove("LLAMA_BENCH")
            .env_remove("LLAMA_BATCHED_BENCH")
            .env(variable, &missing)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{stderr}");
        assert!(
            stderr.contains(&format!("set {variable} to a {tool} binary"))
                && stderr.contains(&format!("scripts/llama-cpp.sh {tool}"))
                && stderr.contains(&missing.display().to_string()),
            "{stderr}"
        );
    }
}
