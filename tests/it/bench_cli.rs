//! `retask bench --json` on the real model: one object per model × thread count with the
//! measured rates and the decode ceiling of a read pass over the weights (issue 11 asks for
//! the bandwidth floor beside the figure). Speed is not asserted, only that the figures are
//! there and consistent.

use crate::support::models::{model_path, SMOLLM2};
use std::process::Command;

#[test]
fn bench_json_reports_rates_and_the_bandwidth_ceiling_of_decoding() {
    model_path(SMOLLM2);
    let out = Command::new(env!("CARGO_BIN_EXE_retask"))
        .args(["bench", "--json", "--model", SMOLLM2, "--threads", "1"])
        .args([
            "--prompt-tokens",
            "16",
            "--gen-tokens",
            "8",
            "--repetitions",
            "1",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout).unwrap();
    let rows: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(rows.len(), 1, "{stdout}");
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
