//! `retask bench`: prompt-processing and decode speed per model and thread count, optionally
//! side by side with llama.cpp's `llama-bench` on the same file (set `LLAMA_BENCH` to its path).
//! A shell over [`retask::bench`].

use super::common::{read_json_schema, StoreArgs};
use retask::backend::{default_threads, ModelSpec};
use retask::bench::{self, BenchPlan};
use retask::engine::bench::BenchConfig;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Models to measure (ids or .gguf paths), comma-separated or repeated.
    #[arg(long, short, value_delimiter = ',', default_value = retask::store::DEFAULT_LLM)]
    pub model: Vec<String>,
    /// Thread counts to measure, comma-separated (default: every core).
    #[arg(long, short, value_delimiter = ',')]
    pub threads: Vec<usize>,
    /// Prompt length for the prompt-processing test.
    #[arg(long, default_value_t = 300)]
    pub prompt_tokens: usize,
    /// Tokens already in the KV cache (untimed) before the prompt-processing and decode
    /// tests, as llama-bench -d does: decoding after a long prompt, where attention reads the
    /// cache besides the weights (the ceiling then counts both). The batched test keeps its
    /// own prompts, as llama-batched-bench does.
    #[arg(long, default_value_t = 0)]
    pub depth: usize,
    /// Tokens to generate for the decode test.
    #[arg(long, default_value_t = 128)]
    pub gen_tokens: usize,
    /// Repetitions of each test.
    #[arg(long, short, default_value_t = 3)]
    pub repetitions: usize,
    /// Also measure decoding constrained by this JSON Schema file ('-': stdin).
    #[arg(long, value_name = "FILE")]
    pub json_schema: Option<PathBuf>,
    /// Also measure batched decoding of this many independent sequences at once (each with
    /// its own prompt), comma-separated, as llama-batched-bench -npl does; set
    /// LLAMA_BATCHED_BENCH to a llama-batched-bench binary to measure it alongside.
    #[arg(long, value_delimiter = ',')]
    pub batch: Vec<usize>,
    /// Print one JSON object per model and thread count (and per batch size) instead of a
    /// table.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub store: StoreArgs,
    /// Internal: measure one model at one thread count in this process.
    #[arg(long, hide = true)]
    pub child: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let config = BenchConfig {
        prompt_tokens: args.prompt_tokens,
        depth: args.depth,
        gen_tokens: args.gen_tokens,
        repetitions: args.repetitions.max(1),
        json_schema: args
            .json_schema
            .as_deref()
            .map(read_json_schema)
            .transpose()?,
        batch_sizes: args.batch.iter().map(|&b| b.max(1)).collect(),
    };
    let threads = if args.threads.is_empty() {
        vec![default_threads()]
    } else {
        args.threads.clone()
    };
    if args.child {
        let spec = ModelSpec {
            home: args.store.home.clone(),
            threads: Some(threads[0]),
            ..ModelSpec::new(&args.model[0])
        };
        let result = bench::run_in_process(&spec, &config)?;
        println!("{}", serde_json::to_string(&result)?);
        return Ok(());
    }
    eprintln!("bench: {}", retask::engine::simd_report());
    let plan = BenchPlan {
        models: args.model.clone(),
        threads,
        config,
        home: args.store.home.clone(),
        llama_bench: std::env::var_os("LLAMA_BENCH").map(PathBuf::from),
        llama_batched_bench: std::env::var_os("LLAMA_BATCHED_BENCH").map(PathBuf::from),
    };
    let rows = bench::run_plan(&plan, &std::env::current_exe()?, &mut |what| {
        eprintln!("bench: {what}...")
    })?;
    if args.json {
        for row in &rows {
            println!("{}", serde_json::to_string(&bench::json_row(row))?);
            for value in bench::json_batch_rows(row) {
                println!("{}", serde_json::to_string(&value)?);
            }
        }
    } else {
        print!("{}", bench::table(&rows));
        print!("{}", bench::batch_table(&rows));
    }
    Ok(())
}
