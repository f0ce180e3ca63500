//! `retask bench` as a library: measure models × thread counts, each in a child process of the
//! `retask` binary (thread pools are sized once per process), optionally beside llama.cpp's
//! `llama-bench` on the same file, with the decode ceiling a read pass over the weights allows
//! ([`floor`]), and format the rows as a table or JSON lines.
//!
//! The in-process measurement itself is [`crate::engine::bench`]; this module only plans the
//! runs, starts the child processes and collects their results.

pub mod floor;
pub mod llama_cpp;

use crate::backend::{self, ModelSpec};
use crate::engine::bench::{BenchConfig, BenchResult};
use serde_json::{json, Value};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

pub use llama_cpp::{LlamaBatchedFigures, LlamaBenchFigures};

/// What `retask bench` measures.
#[derive(Debug, Clone)]
pub struct BenchPlan {
    /// Model specs (ids or `.gguf` paths).
    pub models: Vec<String>,
    /// Thread counts; each model is measured at each.
    pub threads: Vec<usize>,
    pub config: BenchConfig,
    /// The model store directory (`None`: the default store).
    pub home: Option<PathBuf>,
    /// A `llama-bench` binary to measure beside each row.
    pub llama_bench: Option<PathBuf>,
    /// A `llama-batched-bench` binary to measure beside the batched figures.
    pub llama_batched_bench: Option<PathBuf>,
}

/// One measured model × thread count.
#[derive(Debug, Clone)]
pub struct BenchRow {
    pub result: BenchResult,
    pub llama_cpp: Option<LlamaBenchFigures>,
    /// llama-batched-bench at the same batch sizes (empty when it did not run).
    pub llama_cpp_batched: Vec<LlamaBatchedFigures>,
    /// The decode ceiling a read pass over the weights allows at this thread count.
    pub floor: Option<floor::DecodeFloor>,
}

/// Why a benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Backend(Box<backend::BackendError>),
    #[error(transparent)]
    Engine(#[from] crate::engine::EngineError),
    #[error("cannot run the benchmark child process {}: {cause}", exe.display())]
    Spawn { exe: PathBuf, cause: std::io::Error },
    #[error("the benchmark of {model} at {threads} thread(s) failed:\n{stderr}")]
    Child {
        model: String,
        threads: usize,
        stderr: String,
    },
    #[error("the benchmark child printed no result ({cause}); its output was:\n{stdout}")]
    ChildOutput { cause: String, stdout: String },
    #[error(transparent)]
    LlamaBench(#[from] llama_cpp::LlamaCppError),
}

impl From<backend::BackendError> for BenchError {
    fn from(e: backend::BackendError) -> Self {
        BenchError::Backend(Box::new(e))
    }
}

/// Measures one model at one thread count in this process (the child side of [`run_plan`]).
pub fn run_in_process(spec: &ModelSpec, config: &BenchConfig) -> Result<BenchResult, BenchError> {
    let mut llm = backend::load_llm(spec)?;
    Ok(crate::engine::bench::run(
        &mut llm,
        spec.thread_count(),
        config,
    )?)
}

/// Runs every model × thread count of `plan`, each in a child process `exe bench --child ...`
/// (`exe` is the `retask` binary). `progress` hears what starts.
pub fn run_plan(
    plan: &BenchPlan,
    exe: &Path,
    progress: &mut dyn FnMut(&str),
) -> Result<Vec<BenchRow>, BenchError> {
    let store = backend::open_store(plan.home.as_deref()).map_err(backend::BackendError::from)?;
    let mut rows = Vec::new();
    for model in &plan.models {
        let resolved = store.ensure(model).map_err(backend::BackendError::from)?;
        for &threads in &plan.threads {
            progress(&format!("{model} at {threads} thread(s)"));
            let result = run_child(exe, plan, model, threads)?;
            let llama_cpp = match &plan.llama_bench {
                Some(bin) => {
                    progress(&format!("llama-bench on {model} at {threads} thread(s)"));
                    Some(llama_cpp::run_llama_bench(
                        bin,
                        &resolved.path,
                        threads,
                        &plan.config,
                    )?)
                }
                None => None,
            };
            let llama_cpp_batched = match &plan.llama_batched_bench {
                Some(bin) if !plan.config.batch_sizes.is_empty() => {
                    progress(&format!(
                        "llama-batched-bench on {model} at {threads} thread(s)"
                    ));
                    llama_cpp::run_llama_batched_bench(bin, &resolved.path, threads, &plan.config)?
                }
                _ => Vec::new(),
            };
            progress(&format!(
                "read bandwidth over {model}'s size at {threads} thread(s)"
            ));
            let floor = std::fs::metadata(&resolved.path)
                .ok()
                .map(|m| floor::measure(m.len(), threads))
                .map(|f| f.at_depth(result.kv_bytes_read as u64));
            rows.push(BenchRow {
                result,
                llama_cpp,
                llama_cpp_batched,
                floor,
            });
        }
    }
    Ok(rows)
}

/// Starts `exe bench --child` for one model and thread count; the schema, if any, goes to the
/// child's stdin so that it need not be a file.
fn run_child(
    exe: &Path,
    plan: &BenchPlan,
    model: &str,
    threads: usize,
) -> Result<BenchResult, BenchError> {
    let config = &plan.config;
    let mut cmd = Command::new(exe);
    cmd.args(["bench", "--child", "--model", model])
        .args(["--threads", &threads.to_string()])
        .args(["--prompt-tokens", &config.prompt_tokens.to_string()])
        .args(["--depth", &config.depth.to_string()])
        .args(["--gen-tokens", &config.gen_tokens.to_string()])
        .args(["--repetitions", &config.repetitions.to_string()])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    if config.json_schema.is_some() {
        cmd.args(["--json-schema", "-"]);
    }
    if !config.batch_sizes.is_empty() {
        let sizes: Vec<String> = config.batch_sizes.iter().map(|b| b.to_string()).collect();
        cmd.args(["--batch", &sizes.join(",")]);
    }
    if let Some(home) = &plan.home {
        cmd.arg("--home").arg(home);
    }
    let spawn_error = |cause| BenchError::Spawn {
        exe: exe.to_path_buf(),
        cause,
    };
    let mut child = cmd.spawn().map_err(spawn_error)?;
    if let (Some(schema), Some(mut stdin)) = (&config.json_schema, child.stdin.take()) {
        stdin
            .write_all(schema.to_string().as_bytes())
            .map_err(spawn_error)?;
    }
    let out = child.wait_with_output().map_err(spawn_error)?;
    if !out.status.success() {
        return Err(BenchError::Child {
            model: model.to_owned(),
            threads,
            stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
        });
    }
    let last_line = out
        .stdout
        .split(|&b| b == b'\n')
        .rfind(|l| !l.is_empty())
        .unwrap_or(&[]);
    serde_json::from_slice(last_line).map_err(|e| BenchError::ChildOutput {
        cause: e.to_string(),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
    })
}

/// One row as a JSON object (`retask bench --json` prints one per line).
pub fn json_row(row: &BenchRow) -> Value {
    let r = &row.result;
    let mut value = json!({
        "model": r.model,
        "threads": r.threads,
        "depth": r.depth,
        "prompt_tps": r.prompt_tps.mean,
        "prompt_tps_sd": r.prompt_tps.sd,
        "decode_tps": r.decode_tps.mean,
        "decode_tps_sd": r.decode_tps.sd,
    });
    if let Some(c) = &r.constrained {
        value["unconstrained_chat_decode_tps"] = json!(c.unconstrained_decode_tps.mean);
        value["constrained_decode_tps"] = json!(c.constrained_decode_tps.mean);
        if let Some(g) = &c.greedy {
            value["greedy_constrained_decode_tps"] = json!(g.sparse_decode_tps.mean);
            value["greedy_full_logits_decode_tps"] = json!(g.full_decode_tps.mean);
            value["greedy_sparse_token_share"] = json!(g.sparse_token_share);
            value["greedy_same_tokens"] = json!(g.same_tokens);
        }
        value["mask_us_mean"] = json!(c.mask_us_mean);
        value["mask_us_p99"] = json!(c.mask_us_p99);
        value["constraint_share_of_decode"] = json!(c.constraint_share);
    }
    if let Some(x) = &row.llama_cpp {
        value["llama_cpp_prompt_tps"] = json!(x.prompt_tps.mean);
        value["llama_cpp_decode_tps"] = json!(x.decode_tps.mean);
    }
    if let Some(f) = &row.floor {
        value["weight_bytes"] = json!(f.weight_bytes);
        value["kv_bytes_read"] = json!(f.kv_bytes);
        value["read_gbps"] = json!(f.read_gbps);
        value["decode_ceiling_tps"] = json!(f.ceiling_tps);
        value["decode_share_of_ceiling"] = json!(r.decode_tps.mean / f.ceiling_tps);
    }
    value
}

/// One JSON object per batch size of a row (`retask bench --batch ... --json`), like
/// llama-batched-bench's jsonl: aggregate prompt and decode tokens/s over the batch.
pub fn json_batch_rows(row: &BenchRow) -> Vec<Value> {
    let r = &row.result;
    r.batched
        .iter()
        .map(|b| {
            let mut value = json!({
                "model": r.model,
                "threads": r.threads,
                "batch": b.batch,
                "prompt_tokens": r.prompt_tokens,
                "gen_tokens": r.gen_tokens,
                "prompt_tps": b.prompt_tps.mean,
                "decode_tps": b.decode_tps.mean,
                "decode_tps_sd": b.decode_tps.sd,
            });
            if let Some(x) = row.llama_cpp_batched.iter().find(|x| x.batch == b.batch) {
                value["llama_cpp_prompt_tps"] = json!(x.prompt_tps);
                value["llama_cpp_decode_tps"] = json!(x.decode_tps);
            }
            value
        })
        .collect()
}

/// The batched figures as a table (empty when no batch sizes were measured).
pub fn batch_table(rows: &[BenchRow]) -> String {
    let mut out = String::new();
    if rows.iter().all(|r| r.result.batched.is_empty()) {
        return out;
    }
    out += &format!(
        "\n{:<28} {:>7} {:>5} {:>14} {:>18} {:>18} {:>7}\n",
        "model", "threads", "batch", "pp tok/s", "tg tok/s (all)", "llama.cpp tg", "tg x"
    );
    for row in rows {
        let r = &row.result;
        for b in &r.batched {
            let theirs = row.llama_cpp_batched.iter().find(|x| x.batch == b.batch);
            let (reference, ratio) = match theirs {
                Some(x) => (
                    format!("{:.1}", x.decode_tps),
                    format!("{:.2}", b.decode_tps.mean / x.decode_tps.max(1e-9)),
                ),
                None => ("-".into(), "-".into()),
            };
            out += &format!(
                "{:<28} {:>7} {:>5} {:>14.1} {:>18} {:>18} {:>7}\n",
                r.model,
                r.threads,
                b.batch,
                b.prompt_tps.mean,
                format!("{:.1} ± {:.1}", b.decode_tps.mean, b.decode_tps.sd),
                reference,
                ratio
            );
        }
    }
    out
}

/// The rows as a fixed-width table, like llama-bench's, with ratios when llama.cpp ran.
pub fn table(rows: &[BenchRow]) -> String {
    let with_ref = rows.iter().any(|r| r.llama_cpp.is_some());
    let with_json = rows.iter().any(|r| r.result.constrained.is_some());
    let with_floor = rows.iter().any(|r| r.floor.is_some());
    let with_depth = rows.iter().any(|r| r.result.depth > 0);
    let mut header = format!("{:<28} {:>7}", "model", "threads");
    if with_depth {
        header += &format!(" {:>6}", "depth");
    }
    header += &format!(" {:>18} {:>18}", "pp tok/s", "tg tok/s");
    if with_ref {
        header += &format!(
            " {:>18} {:>18} {:>7} {:>7}",
            "llama.cpp pp", "llama.cpp tg", "pp x", "tg x"
        );
    }
    if with_json {
        header += &format!(
            " {:>12} {:>12} {:>9} {:>9} {:>9} {:>12} {:>12} {:>7} {:>7}",
            "chat tg",
            "json tg",
            "mask µs",
            "p99 µs",
            "overhead",
            "greedy tg",
            "full-row tg",
            "x",
            "sparse"
        );
    }
    if with_floor {
        header += &format!(
            " {:>10} {:>12} {:>9}",
            "read GB/s", "tg ceiling", "of ceil."
        );
    }
    let mut out = header + "\n";
    for row in rows {
        let r = &row.result;
        let mut line = format!("{:<28} {:>7}", r.model, r.threads);
        if with_depth {
            line += &format!(" {:>6}", r.depth);
        }
        line += &format!(
            " {:>10.1} ± {:>5.1} {:>10.1} ± {:>5.1}",
            r.prompt_tps.mean, r.prompt_tps.sd, r.decode_tps.mean, r.decode_tps.sd
        );
        if let Some(x) = &row.llama_cpp {
            line += &format!(
                " {:>10.1} ± {:>5.1} {:>10.1} ± {:>5.1} {:>7.2} {:>7.2}",
                x.prompt_tps.mean,
                x.prompt_tps.sd,
                x.decode_tps.mean,
                x.decode_tps.sd,
                r.prompt_tps.mean / x.prompt_tps.mean,
                r.decode_tps.mean / x.decode_tps.mean
            );
        } else if with_ref {
            line += &format!(" {:>18} {:>18} {:>7} {:>7}", "-", "-", "-", "-");
        }
        if let Some(c) = &r.constrained {
            line += &format!(
                " {:>12.1} {:>12.1} {:>9.1} {:>9.1} {:>8.2}%",
                c.unconstrained_decode_tps.mean,
                c.constrained_decode_tps.mean,
                c.mask_us_mean,
                c.mask_us_p99,
                c.constraint_share * 100.0
            );
            match &c.greedy {
                Some(g) => {
                    line += &format!(
                        " {:>12.1} {:>12.1} {:>7.2} {:>6.0}%",
                        g.sparse_decode_tps.mean,
                        g.full_decode_tps.mean,
                        g.sparse_decode_tps.mean / g.full_decode_tps.mean,
                        g.sparse_token_share * 100.0
                    );
                    if !g.same_tokens {
                        line += " (TOKENS DIFFER: a bug)";
                    }
                }
                None => line += &format!(" {:>12} {:>12} {:>7} {:>7}", "-", "-", "-", "-"),
            }
        } else if with_json {
            line += &format!(
                " {:>12} {:>12} {:>9} {:>9} {:>9} {:>12} {:>12} {:>7} {:>7}",
                "-", "-", "-", "-", "-", "-", "-", "-", "-"
            );
        }
        if let Some(f) = &row.floor {
            line += &format!(
                " {:>10.1} {:>12.1} {:>8.0}%",
                f.read_gbps,
                f.ceiling_tps,
                100.0 * r.decode_tps.mean / f.ceiling_tps
            );
        }
        out += &line;
        out.push('\n');
    }
    out
}
