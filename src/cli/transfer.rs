//! `retask transfer`: a thin shell over [`retask::transfer::transfer_many`].

use super::common::{open_databases, DataArgs, ModelArgs};
use anyhow::{bail, Context};
use indicatif::{ProgressBar, ProgressStyle};
use retask::backend;
use retask::engine::SamplingOptions;
use retask::store::DEFAULT_EMBEDDER;
use retask::transfer::display::render_text;
use retask::transfer::rag::RetrievalOptions;
use retask::transfer::{
    transfer_many_observed, TransferOptions, TransferResult, TransferTask, Variant,
};
use std::io::Write;
use std::path::PathBuf;

#[derive(clap::Args)]
#[command(group(clap::ArgGroup::new("input").required(true).args(["pair", "task", "task_schema", "result_schema"])))]
pub struct Args {
    /// An evaluation pair of the dataset, e.g. `002c3b5c-ed86-4af3-99a1-4b497b7c8a86@040`
    /// (ids in data/pairs.jsonl).
    #[arg(long, value_name = "ID")]
    pair: Option<String>,
    /// A task file: S, G and G_t as JSON (see --task-schema and examples/tasks/).
    #[arg(long, value_name = "FILE")]
    task: Option<PathBuf>,
    /// Print the JSON Schema of task files and exit.
    #[arg(long)]
    task_schema: bool,
    /// Print the JSON Schema of the results that --json prints and exit.
    #[arg(long)]
    result_schema: bool,
    /// Print the task (S, G and G_t) of --pair or --task as a task file and exit, without
    /// loading a model: to read a pair before labelling it, or to edit it into a new task.
    #[arg(long)]
    print_task: bool,
    /// Which architectures to run: direct, goal, goal-rag, property, property-rag, or `all`;
    /// repeat or separate with commas. Variants of one task share identical calls.
    #[arg(
        long,
        short = 'V',
        value_delimiter = ',',
        default_value = "property-rag"
    )]
    variant: Vec<String>,
    /// Print each variant's whole result as one JSON document per line.
    #[arg(long)]
    json: bool,
    /// Also write the result as one self-contained HTML page: the transfer view (P → P_cp →
    /// P_t, S beside S_t, both scene graphs, the plan stepped through with the executor's
    /// verdict), one per variant.
    #[arg(long, value_name = "FILE.html")]
    html: Option<PathBuf>,
    /// Write every model call as one JSON line to this file.
    #[arg(long, value_name = "FILE")]
    trace: Option<PathBuf>,
    #[command(flatten)]
    data: DataArgs,
    /// Sentence embedder of the retrieval databases (built on first use).
    #[arg(long, default_value = DEFAULT_EMBEDDER, value_name = "ID|DIR")]
    embedder: String,
    /// Tokens the retrieved documents may take in the Φc and Φp prompts.
    #[arg(long, default_value_t = retask::transfer::rag::DEFAULT_TOKEN_BUDGET)]
    retrieval_budget: usize,
    /// How many times Φts may rewrite S_t after the executor finds a failure.
    #[arg(long, default_value_t = retask::transfer::pipeline::DEFAULT_REFINEMENT_ROUNDS)]
    rounds: usize,
    /// Sampling temperature (0: greedy, the default, which makes runs reproducible).
    #[arg(long, default_value_t = 0.0)]
    temperature: f32,
    /// Repetition penalty (1: none; the default 1.2 keeps a small model from listing one
    /// object four times).
    #[arg(long, default_value_t = 1.2)]
    repeat_penalty: f32,
    /// Seed for sampling (with --temperature above 0, and for the rewrites).
    #[arg(long, default_value_t = 42)]
    seed: u64,
    #[command(flatten)]
    model: ModelArgs,
}

fn parse_variants(names: &[String]) -> anyhow::Result<Vec<Variant>> {
    let mut variants = Vec::new();
    for name in names {
        if name.trim() == "all" {
            variants.extend(Variant::ALL);
            continue;
        }
        variants.push(name.parse::<Variant>()?);
    }
    variants.dedup();
    Ok(variants)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.task_schema {
        println!(
            "{}",
            serde_json::to_string_pretty(&TransferTask::json_schema())?
        );
        return Ok(());
    }
    if args.result_schema {
        println!(
            "{}",
            serde_json::to_string_pretty(&TransferResult::json_schema())?
        );
        return Ok(());
    }
    let variants = parse_variants(&args.variant)?;
    let mut dataset = None;
    let task = match (&args.pair, &args.task) {
        (Some(pair), _) => {
            let data = dataset.insert(args.data.load()?);
            TransferTask::from_pair(data, pair)?
        }
        (None, Some(path)) => TransferTask::load(path)?,
        (None, None) => bail!("give --pair ID or --task FILE"),
    };
    if args.print_task {
        println!("{}", serde_json::to_string_pretty(&task)?);
        return Ok(());
    }
    let databases = if variants.iter().any(|v| v.uses_retrieval()) {
        let data = match dataset.take() {
            Some(d) => d,
            None => args.data.load()?,
        };
        Some(open_databases(
            &args.embedder,
            args.model.store.home.as_deref(),
            &data,
            args.model.spec().thread_count(),
        )?)
    } else {
        None
    };
    let mut llm = backend::load_generator(&args.model.spec())?;
    let options = TransferOptions {
        sampling: SamplingOptions {
            temperature: args.temperature,
            seed: args.seed,
            repetition_penalty: args.repeat_penalty,
            ..SamplingOptions::greedy()
        },
        retrieval: RetrievalOptions {
            token_budget: args.retrieval_budget,
            ..RetrievalOptions::default()
        },
        refinement_rounds: args.rounds,
        ..TransferOptions::default()
    };
    let spinner = ProgressBar::new_spinner();
    spinner.set_style(ProgressStyle::with_template("{spinner} [{elapsed}] {msg}")?);
    spinner.set_message(format!(
        "transferring with {} ({})",
        llm.model_id(),
        variants
            .iter()
            .map(|v| v.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    ));
    spinner.enable_steady_tick(std::time::Duration::from_millis(200));
    let started = std::time::Instant::now();
    let outcome = transfer_many_observed(
        llm.as_mut(),
        databases.as_ref(),
        std::slice::from_ref(&task),
        &variants,
        &options,
        &mut |progress| spinner.set_message(progress.to_string()),
    );
    spinner.finish_and_clear();
    eprintln!(
        "{} variant(s) with {} in {:.1} s: {} model calls",
        variants.len(),
        llm.model_id(),
        started.elapsed().as_secs_f64(),
        outcome.calls.len()
    );
    if let Some(path) = &args.trace {
        let mut file = std::io::BufWriter::new(
            std::fs::File::create(path)
                .with_context(|| format!("cannot create the trace file {}", path.display()))?,
        );
        for call in &outcome.calls {
            serde_json::to_writer(&mut file, call)?;
            writeln!(file)?;
        }
        file.flush()?;
    }
    let results = outcome
        .tasks
        .into_iter()
        .next()
        .expect("one task")
        .map_err(anyhow::Error::from)?;
    let mut failed = 0;
    let mut done = Vec::new();
    for (variant, result) in results {
        match result {
            Ok(result) => {
                if args.json {
                    println!("{}", serde_json::to_string(&result)?);
                } else {
                    println!("{}", render_text(&result, &task));
                }
                done.push(result);
            }
            Err(e) => {
                failed += 1;
                eprintln!("error: variant {variant}: {e}");
            }
        }
    }
    if let (Some(path), false) = (&args.html, done.is_empty()) {
        let html = retask::report::transfer_html(&task, &done)?;
        retask::report::write_html(path, &html)?;
        eprintln!("wrote {}", path.display());
    }
    if failed > 0 {
        bail!("{failed} variant(s) failed");
    }
    Ok(())
}
