//! llama.cpp's `llama-bench` as a reference: run it on the same GGUF file and thread count as
//! our measurement and read its JSON output.

use crate::engine::bench::{BenchConfig, MeanSd};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

/// llama-bench's tokens/s (mean and sd over its repetitions) for pp and tg.
#[derive(Debug, Clone, Copy)]
pub struct LlamaBenchFigures {
    pub prompt_tps: MeanSd,
    pub decode_tps: MeanSd,
}

#[derive(Debug, thiserror::Error)]
pub enum LlamaCppError {
    #[error("cannot run {}: {cause}; set {variable} to a {tool} binary (`scripts/llama-cpp.sh {tool}` builds one and prints its path)", bin.display())]
    Spawn {
        bin: PathBuf,
        /// The environment variable that named `bin`.
        variable: &'static str,
        /// The llama.cpp tool it should be.
        tool: &'static str,
        cause: std::io::Error,
    },
    #[error("{} failed:\n{stderr}", bin.display())]
    Failed { bin: PathBuf, stderr: String },
    #[error("cannot read llama-bench's JSON output: {0}")]
    Output(String),
}

/// Runs `bin` (llama-bench) with the same prompt length, depth, generation length and
/// repetitions.
pub fn run_llama_bench(
    bin: &Path,
    model: &Path,
    threads: usize,
    config: &BenchConfig,
) -> Result<LlamaBenchFigures, LlamaCppError> {
    let out = Command::new(bin)
        .arg("-m")
        .arg(model)
        .args(["-t", &threads.to_string()])
        .args(["-p", &config.prompt_tokens.to_string()])
        .args(["-n", &config.gen_tokens.to_string()])
        .args(["-r", &config.repetitions.to_string()])
        .args(["-d", &config.depth.to_string()])
        .args(["-o", "json"])
        .output()
        .map_err(|cause| LlamaCppError::Spawn {
            bin: bin.to_path_buf(),
            variable: "LLAMA_BENCH",
            tool: "llama-bench",
            cause,
        })?;
    if !out.status.success() {
        return Err(LlamaCppError::Failed {
            bin: bin.to_path_buf(),
            stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
        });
    }
    parse_llama_bench_json(&out.stdout)
}

/// Reads llama-bench's `-o json` output: one object per test, the prompt test with
/// `n_prompt > 0`, the generation test with `n_prompt == 0`.
pub fn parse_llama_bench_json(stdout: &[u8]) -> Result<LlamaBenchFigures, LlamaCppError> {
    let rows: Vec<Value> =
        serde_json::from_slice(stdout).map_err(|e| LlamaCppError::Output(e.to_string()))?;
    let pick = |prompt: bool| -> Result<MeanSd, LlamaCppError> {
        let row = rows
            .iter()
            .find(|r| (r["n_prompt"].as_u64().unwrap_or(0) > 0) == prompt)
            .ok_or_else(|| {
                LlamaCppError::Output(format!(
                    "no {} test in the output",
                    if prompt {
                        "prompt (pp)"
                    } else {
                        "generation (tg)"
                    }
                ))
            })?;
        let number = |key: &str| {
            row[key]
                .as_f64()
                .ok_or_else(|| LlamaCppError::Output(format!("a test has no number `{key}`")))
        };
        Ok(MeanSd {
            mean: number("avg_ts")?,
            sd: number("stddev_ts")?,
        })
    };
    Ok(LlamaBenchFigures {
        prompt_tps: pick(true)?,
        decode_tps: pick(false)?,
    })
}

/// llama-batched-bench's figures for one batch size (`pl`).
#[derive(Debug, Clone, Copy)]
pub struct LlamaBatchedFigures {
    pub batch: usize,
    pub prompt_tps: f64,
    pub decode_tps: f64,
}

/// Runs `bin` (llama-batched-bench) with `-npp prompt_tokens -ntg gen_tokens -npl B,...` and
/// a context that holds every sequence (not shared prompts: each sequence has its own).
pub fn run_llama_batched_bench(
    bin: &Path,
    model: &Path,
    threads: usize,
    config: &BenchConfig,
) -> Result<Vec<LlamaBatchedFigures>, LlamaCppError> {
    let most = config.batch_sizes.iter().copied().max().unwrap_or(1);
    let ctx = most * (config.prompt_tokens + config.gen_tokens) + 16;
    let npl: Vec<String> = config.batch_sizes.iter().map(|b| b.to_string()).collect();
    let out = Command::new(bin)
        .arg("-m")
        .arg(model)
        .args(["-t", &threads.to_string(), "-tb", &threads.to_string()])
        .args(["-c", &ctx.to_string()])
        .args(["-npp", &config.prompt_tokens.to_string()])
        .args(["-ntg", &config.gen_tokens.to_string()])
        .args(["-npl", &npl.join(",")])
        .args(["--output-format", "jsonl"])
        .output()
        .map_err(|cause| LlamaCppError::Spawn {
            bin: bin.to_path_buf(),
            variable: "LLAMA_BATCHED_BENCH",
            tool: "llama-batched-bench",
            cause,
        })?;
    if !out.status.success() {
        return Err(LlamaCppError::Failed {
            bin: bin.to_path_buf(),
            stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
        });
    }
    let mut text = String::from_utf8_lossy(&out.stdout).into_owned();
    text.push('\n');
    text.push_str(&String::from_utf8_lossy(&out.stderr));
    parse_llama_batched_bench_jsonl(&text)
}

/// Reads the `{"pl": .., "speed_pp": .., "speed_tg": ..}` lines of llama-batched-bench's
/// `--output-format jsonl` (other lines are its log).
pub fn parse_llama_batched_bench_jsonl(
    text: &str,
) -> Result<Vec<LlamaBatchedFigures>, LlamaCppError> {
    let rows: Vec<LlamaBatchedFigures> = text
        .lines()
        .filter(|l| l.trim_start().starts_with('{'))
        .filter_map(|l| serde_json::from_str::<Value>(l.trim()).ok())
        .filter_map(|v| {
            Some(LlamaBatchedFigures {
                batch: v["pl"].as_u64()? as usize,
                prompt_tps: v["speed_pp"].as_f64()?,
                decode_tps: v["speed_tg"].as_f64()?,
            })
        })
        .collect();
    if rows.is_empty() {
        return Err(LlamaCppError::Output(
            "llama-batched-bench printed no result line with pl, speed_pp and speed_tg".into(),
        ));
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_batched_bench_result_lines_among_its_log() {
        let text = "main: n_kv_max = 3440\n{\"n_kv_max\": 3440, \"pp\": 300, \"tg\": 128, \"pl\": 4, \"n_kv\": 1712, \"t_pp\": 5.0, \"speed_pp\": 240.0, \"t_tg\": 5.12, \"speed_tg\": 100.0, \"t\": 10.1, \"speed\": 169.5}\n";
        let rows = parse_llama_batched_bench_jsonl(text).unwrap();
        assert_eq!(rows.len(), 1);
        assert_eq!((rows[0].batch, rows[0].decode_tps), (4, 100.0));
        assert!(parse_llama_batched_bench_jsonl("no results").is_err());
    }

    #[test]
    fn reads_the_prompt_and_generation_tests() {
        let out = br#"[
          {"n_prompt": 300, "n_gen": 0, "avg_ts": 182.5, "stddev_ts": 6.0},
          {"n_prompt": 0, "n_gen": 128, "avg_ts": 88.1, "stddev_ts": 2.5}
        ]"#;
        let figures = parse_llama_bench_json(out).unwrap();
        assert_eq!(figures.prompt_tps.mean, 182.5);
        assert_eq!(figures.decode_tps.sd, 2.5);
    }

    #[test]
    fn a_missing_test_or_number_is_named() {
        let only_pp = br#"[{"n_prompt": 300, "n_gen": 0, "avg_ts": 1.0, "stddev_ts": 0.1}]"#;
        let err = parse_llama_bench_json(only_pp).unwrap_err().to_string();
        assert!(err.contains("generation (tg)"), "{err}");
        let no_sd = br#"[{"n_prompt": 1, "avg_ts": 1.0}, {"n_prompt": 0, "avg_ts": 1.0}]"#;
        let err = parse_llama_bench_json(no_sd).unwrap_err().to_string();
        assert!(err.contains("stddev_ts"), "{err}");
        assert!(parse_llama_bench_json(b"not json").is_err());
    }
}
