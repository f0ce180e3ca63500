//! `retask bench`: prompt-processing and decode speed per model and thread count, optionally
//! side by side with llama.cpp's `llama-bench` on the same file (set `LLAMA_BENCH` to its path).
//!
//! Thread pools are sized once per process, so every (model, threads) pair runs in a child
//! process of this binary.

use super::common::{default_threads, load_llm, open_store, ModelArgs};
use anyhow::{bail, Context};
use retask::engine::bench::{self, BenchConfig, BenchResult};
use serde_json::{json, Value};
use std::path::PathBuf;
use std::process::Command;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Models to measure (ids or .gguf paths), comma-separated or repeated.
    #[arg(long, short, value_delimiter = ',', default_value = retask::store::DEFAULT_LLM)]
    pub model: Vec<String>,
    /// Thread counts to measure, comma-separated (default: all cores).
    #[arg(long, short, value_delimiter = ',')]
    pub threads: Vec<usize>,
    /// Prompt length for the prompt-processing test.
    #[arg(long, default_value_t = 300)]
    pub prompt_tokens: usize,
    /// Tokens to generate for the decode test.
    #[arg(long, default_value_t = 128)]
    pub gen_tokens: usize,
    /// Repetitions of each test.
    #[arg(long, short, default_value_t = 3)]
    pub repetitions: usize,
    /// Also measure decoding constrained by this JSON Schema.
    #[arg(long)]
    pub json_schema: Option<PathBuf>,
    /// Print one JSON object per model and thread count instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Model store directory (default: $RETASK_HOME, else ~/.cache/retask).
    #[arg(long, env = "RETASK_HOME")]
    pub home: Option<PathBuf>,
    /// Internal: measure one model at one thread count in this process.
    #[arg(long, hide = true)]
    pub child: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let schema = match &args.json_schema {
        Some(p) => Some(serde_json::from_str::<Value>(
            &std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?,
        )?),
        None => None,
    };
    let config = BenchConfig {
        prompt_tokens: args.prompt_tokens,
        gen_tokens: args.gen_tokens,
        repetitions: args.repetitions.max(1),
        json_schema: schema,
    };
    if args.child {
        let threads = args
            .threads
            .first()
            .copied()
            .unwrap_or_else(default_threads);
        let model = ModelArgs {
            model: args.model[0].clone(),
            home: args.home.clone(),
            tokenizer: None,
            threads: Some(threads),
        };
        let mut llm = load_llm(&model)?;
        let result = bench::run(&mut llm, threads, &config)?;
        println!("{}", serde_json::to_string(&result)?);
        return Ok(());
    }
    let threads = if args.threads.is_empty() {
        vec![default_threads()]
    } else {
        args.threads.clone()
    };
    eprintln!("bench: {}", retask::engine::simd_report());
    let llama_bench = std::env::var_os("LLAMA_BENCH").map(PathBuf::from);
    let store = open_store(args.home.as_ref())?;
    let exe = std::env::current_exe()?;
    let mut rows = Vec::new();
    for model in &args.model {
        let resolved = store.ensure(model)?;
        for &t in &threads {
            eprintln!("bench: {model} at {t} thread(s)...");
            let mut cmd = Command::new(&exe);
            cmd.args([
                "bench",
                "--child",
                "--model",
                model,
                "--threads",
                &t.to_string(),
            ])
            .args(["--prompt-tokens", &args.prompt_tokens.to_string()])
            .args(["--gen-tokens", &args.gen_tokens.to_string()])
            .args(["--repetitions", &args.repetitions.to_string()]);
            if let Some(p) = &args.json_schema {
                cmd.arg("--json-schema").arg(p);
            }
            if let Some(h) = &args.home {
                cmd.arg("--home").arg(h);
            }
            let out = cmd
                .output()
                .context("cannot run the benchmark child process")?;
            if !out.status.success() {
                bail!(
                    "benchmark of {model} at {t} threads failed:\n{}",
                    String::from_utf8_lossy(&out.stderr)
                );
            }
            let result: BenchResult = serde_json::from_slice(
                out.stdout
                    .split(|&b| b == b'\n')
                    .rfind(|l| !l.is_empty())
                    .unwrap_or(&[]),
            )
            .context("cannot parse the benchmark child's output")?;
            let reference = match &llama_bench {
                Some(bin) => Some(run_llama_bench(bin, &resolved.path, t, &args)?),
                None => None,
            };
            rows.push((result, reference));
        }
    }
    if args.json {
        for (r, reference) in &rows {
            println!(
                "{}",
                serde_json::to_string(&json_row(r, reference.as_ref()))?
            );
        }
    } else {
        print_table(&rows);
    }
    Ok(())
}

/// llama-bench's mean and sd tokens/s for pp and tg.
#[derive(Debug, Clone, Copy)]
struct Reference {
    prompt_tps: (f64, f64),
    decode_tps: (f64, f64),
}

fn run_llama_bench(
    bin: &PathBuf,
    model: &std::path::Path,
    threads: usize,
    args: &Args,
) -> anyhow::Result<Reference> {
    eprintln!("bench: llama-bench at {threads} thread(s)...");
    let out = Command::new(bin)
        .arg("-m")
        .arg(model)
        .args([
            "-t",
            &threads.to_string(),
            "-p",
            &args.prompt_tokens.to_string(),
        ])
        .args([
            "-n",
            &args.gen_tokens.to_string(),
            "-r",
            &args.repetitions.to_string(),
            "-o",
            "json",
        ])
        .output()
        .with_context(|| format!("cannot run LLAMA_BENCH={}", bin.display()))?;
    if !out.status.success() {
        bail!(
            "llama-bench failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let rows: Vec<Value> =
        serde_json::from_slice(&out.stdout).context("cannot parse llama-bench's JSON")?;
    let pick = |prompt: bool| -> anyhow::Result<(f64, f64)> {
        let row = rows
            .iter()
            .find(|r| (r["n_prompt"].as_u64().unwrap_or(0) > 0) == prompt)
            .context("llama-bench printed no such test")?;
        Ok((
            row["avg_ts"].as_f64().unwrap_or(0.0),
            row["stddev_ts"].as_f64().unwrap_or(0.0),
        ))
    };
    Ok(Reference {
        prompt_tps: pick(true)?,
        decode_tps: pick(false)?,
    })
}

fn json_row(r: &BenchResult, reference: Option<&Reference>) -> Value {
    let mut row = json!({
        "model": r.model,
        "threads": r.threads,
        "prompt_tps": r.prompt_tps.mean,
        "prompt_tps_sd": r.prompt_tps.sd,
        "decode_tps": r.decode_tps.mean,
        "decode_tps_sd": r.decode_tps.sd,
    });
    if let Some(c) = &r.constrained {
        row["unconstrained_chat_decode_tps"] = json!(c.unconstrained_decode_tps.mean);
        row["constrained_decode_tps"] = json!(c.constrained_decode_tps.mean);
        row["mask_us_mean"] = json!(c.mask_us_mean);
        row["mask_us_p99"] = json!(c.mask_us_p99);
        row["constraint_share_of_decode"] = json!(c.constraint_share);
    }
    if let Some(x) = reference {
        row["llama_cpp_prompt_tps"] = json!(x.prompt_tps.0);
        row["llama_cpp_decode_tps"] = json!(x.decode_tps.0);
    }
    row
}

fn print_table(rows: &[(BenchResult, Option<Reference>)]) {
    let with_ref = rows.iter().any(|(_, r)| r.is_some());
    let with_json = rows.iter().any(|(r, _)| r.constrained.is_some());
    let mut header = format!(
        "{:<28} {:>7} {:>18} {:>18}",
        "model", "threads", "pp tok/s", "tg tok/s"
    );
    if with_ref {
        header += &format!(
            " {:>18} {:>18} {:>7} {:>7}",
            "llama.cpp pp", "llama.cpp tg", "pp x", "tg x"
        );
    }
    if with_json {
        header += &format!(
            " {:>12} {:>12} {:>9} {:>9} {:>9}",
            "chat tg", "json tg", "mask µs", "p99 µs", "overhead"
        );
    }
    println!("{header}");
    for (r, reference) in rows {
        let mut line = format!(
            "{:<28} {:>7} {:>10.1} ± {:>5.1} {:>10.1} ± {:>5.1}",
            r.model,
            r.threads,
            r.prompt_tps.mean,
            r.prompt_tps.sd,
            r.decode_tps.mean,
            r.decode_tps.sd
        );
        if let Some(x) = reference {
            line += &format!(
                " {:>10.1} ± {:>5.1} {:>10.1} ± {:>5.1} {:>7.2} {:>7.2}",
                x.prompt_tps.0,
                x.prompt_tps.1,
                x.decode_tps.0,
                x.decode_tps.1,
                r.prompt_tps.mean / x.prompt_tps.0,
                r.decode_tps.mean / x.decode_tps.0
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
        }
        println!("{line}");
    }
}
