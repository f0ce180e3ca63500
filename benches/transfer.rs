//! Seconds per pair per variant of the transfer pipeline on SmolLM2 (the default model), split
//! into prompt processing, decoding, retrieval and the executor, with the prompt tokens
//! processed and reused from the prefix cache; then all five variants together on the same
//! pairs (identical calls computed once per pair, one batch per round).
//!
//! `cargo bench --bench transfer` (the model and the embedder come from the store; the
//! retrieval databases are opened or built where `retask index build` keeps them).
//! `RETASK_BENCH_PAIRS` (default 3) sets how many evaluation pairs run, taken evenly over the
//! 600; `RETASK_BENCH_THREADS` (default 2) the thread count; `RETASK_BENCH_MODEL` the model.

mod common;

use retask::engine::Llm;
use retask::transfer::{transfer_many, TransferOptions, TransferResult, TransferTask, Variant};
use std::time::Instant;

#[derive(Default)]
struct Totals {
    wall: f64,
    prompt: f64,
    decode: f64,
    retrieval: f64,
    executor: f64,
    prompt_tokens: usize,
    reused_tokens: usize,
    calls: usize,
    executable: usize,
    results: usize,
    failed: usize,
}

impl Totals {
    fn add(&mut self, result: &TransferResult) {
        for call in result.calls.iter().filter(|c| c.computed) {
            self.prompt += call.prompt_seconds;
            self.decode += call.decode_seconds;
            self.prompt_tokens += call.prompt_tokens;
            self.reused_tokens += call.reused_prompt_tokens;
            self.calls += 1;
        }
        self.retrieval += result.retrieval_seconds;
        self.executor += result.executor_seconds;
        self.executable += usize::from(result.execution.executable);
        self.results += 1;
    }

    fn row(&self, name: &str, pairs: usize) {
        let per = |x: f64| x / pairs as f64;
        println!(
            "| {name} | {:.1} | {:.1} | {:.1} | {:.3} | {:.4} | {:.0} | {:.0} | {:.1} | {}/{} | {} |",
            per(self.wall),
            per(self.prompt),
            per(self.decode),
            per(self.retrieval),
            per(self.executor),
            self.prompt_tokens as f64 / pairs as f64,
            self.reused_tokens as f64 / pairs as f64,
            self.calls as f64 / pairs as f64,
            self.executable,
            self.results,
            self.failed,
        );
    }
}

fn env_usize(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn main() {
    let pairs = env_usize("RETASK_BENCH_PAIRS", 3).max(1);
    let threads = env_usize("RETASK_BENCH_THREADS", 2);
    let model = std::env::var("RETASK_BENCH_MODEL")
        .unwrap_or_else(|_| retask::store::DEFAULT_LLM.to_owned());
    let mut llm: Llm = common::model(&model, threads);
    let (dataset, databases) = common::dataset_and_databases(threads);
    let step = (dataset.pairs.len() / pairs).max(1);
    let tasks: Vec<TransferTask> = dataset
        .pairs
        .iter()
        .step_by(step)
        .take(pairs)
        .map(|p| TransferTask::from_eval_pair(&dataset, p).expect("a sound pair"))
        .collect();
    let options = TransferOptions::default();
    println!(
        "{model}, {threads} threads, {} pairs ({}), refinement rounds {}",
        tasks.len(),
        tasks
            .iter()
            .map(|t| t.id.clone().unwrap_or_default())
            .collect::<Vec<_>>()
            .join(", "),
        options.refinement_rounds
    );
    println!(
        "\n| variant | s/pair | prompt s | decode s | retrieval s | executor s | prompt tok | \
         reused tok | calls | executable | failed |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    let mut run = |variants: &[Variant], name: &str| {
        let mut totals = Totals::default();
        for task in &tasks {
            llm.clear_prefix_cache();
            let started = Instant::now();
            let outcome = transfer_many(
                &mut llm,
                Some(&databases),
                std::slice::from_ref(task),
                variants,
                &options,
            );
            totals.wall += started.elapsed().as_secs_f64();
            match outcome.tasks.into_iter().next().expect("one task") {
                Ok(results) => {
                    for (variant, result) in results {
                        match result {
                            Ok(result) => totals.add(&result),
                            Err(e) => {
                                totals.failed += 1;
                                eprintln!("{variant}: {e}");
                            }
                        }
                    }
                }
                Err(e) => {
                    totals.failed += variants.len();
                    eprintln!("{}: {e}", task.id.as_deref().unwrap_or("task"));
                }
            }
        }
        totals.row(name, tasks.len());
    };
    for variant in Variant::ALL {
        run(&[variant], variant.as_str());
    }
    run(&Variant::ALL, "all five together");
    println!(
        "\nprompt/decode s and tokens count each computed call once; `all five together` \
         shares identical calls between variants and retrieval between the RAG variants."
    );
}
