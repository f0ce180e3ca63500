//! `retask transfer`: a thin shell over [`retask::transfer::transfer_many`].

use super::common::{load_llm, open_store, ModelArgs};
use anyhow::{bail, Context};
use indicatif::{ProgressBar, ProgressStyle};
use retask::data::Dataset;
use retask::engine::{SamplingOptions, TextGenerator};
use retask::retrieval::{self, BuildProgress, RetrievalDatabases};
use retask::store::DEFAULT_EMBEDDER;
use retask::transfer::display::render_text;
use retask::transfer::rag::RetrievalOptions;
use retask::transfer::{transfer_many, TransferOptions, TransferTask, Variant};
use std::io::Write;
use std::path::PathBuf;

#[derive(clap::Args)]
#[command(group(clap::ArgGroup::new("input").required(true).args(["pair", "task", "task_schema"])))]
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
    /// Write every model call as one JSON line to this file.
    #[arg(long, value_name = "FILE")]
    trace: Option<PathBuf>,
    /// Dataset directory (for --pair and for the retrieval databases).
    #[arg(long, value_name = "DIR")]
    data: Option<PathBuf>,
    /// Sentence embedder of the retrieval databases (built on first use).
    #[arg(long, default_value = DEFAULT_EMBEDDER, value_name = "ID|DIR")]
    embedder: String,
    /// Tokens the retrieved documents may take in the Φc and Φp prompts.
    #[arg(long, default_value_t = retask::transfer::rag::DEFAULT_TOKEN_BUDGET)]
    retrieval_budget: usize,
    /// Sampling temperature (0: greedy, the default, which makes runs reproducible).
    #[arg(long, default_value_t = 0.0)]
    temperature: f32,
    /// Seed for sampling (with --temperature above 0).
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

fn load_dataset(dir: Option<&PathBuf>) -> anyhow::Result<Dataset> {
    let dir = dir.cloned().unwrap_or_else(Dataset::default_dir);
    Dataset::load(&dir).with_context(|| format!("cannot load the dataset in {}", dir.display()))
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.task_schema {
        println!(
            "{}",
            serde_json::to_string_pretty(&TransferTask::json_schema())?
        );
        return Ok(());
    }
    let variants = parse_variants(&args.variant)?;
    let mut dataset = None;
    let task = match (&args.pair, &args.task) {
        (Some(pair), _) => {
            let data = dataset.insert(load_dataset(args.data.as_ref())?);
            TransferTask::from_pair(data, pair)?
        }
        (None, Some(path)) => TransferTask::load(path)?,
        (None, None) => bail!("give --pair ID or --task FILE"),
    };
    let databases = if variants.iter().any(|v| v.uses_retrieval()) {
        let data = match dataset.take() {
            Some(d) => d,
            None => load_dataset(args.data.as_ref())?,
        };
        Some(open_databases(&args, &data)?)
    } else {
        None
    };
    let mut llm = load_llm(&args.model)?;
    let options = TransferOptions {
        sampling: SamplingOptions {
            temperature: args.temperature,
            seed: args.seed,
            ..SamplingOptions::greedy()
        },
        retrieval: RetrievalOptions {
            token_budget: args.retrieval_budget,
            ..RetrievalOptions::default()
        },
    };
    let spinner = ProgressBar::new_spinner();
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
    let outcome = transfer_many(
        &mut llm,
        databases.as_ref(),
        std::slice::from_ref(&task),
        &variants,
        &options,
    );
    spinner.finish_and_clear();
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
    for (variant, result) in results {
        match result {
            Ok(result) if args.json => println!("{}", serde_json::to_string(&result)?),
            Ok(result) => println!("{}", render_text(&result, &task)),
            Err(e) => {
                failed += 1;
                eprintln!("error: variant {variant}: {e}");
            }
        }
    }
    if failed > 0 {
        bail!("{failed} variant(s) failed");
    }
    Ok(())
}

/// The retrieval databases of the chosen embedder, built on first use with a progress bar.
fn open_databases(args: &Args, dataset: &Dataset) -> anyhow::Result<RetrievalDatabases> {
    let store = open_store(args.model.home.as_ref())?;
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(
            "building the retrieval databases: {msg:>9} [{bar:30}] {pos}/{len}",
        )?
        .progress_chars("=> "),
    );
    let threads = args
        .model
        .threads
        .unwrap_or_else(super::common::default_threads);
    let (databases, _) = retrieval::open_in_store(
        &store,
        &args.embedder,
        dataset,
        threads,
        &mut |p: BuildProgress| {
            bar.set_message(p.database.as_str());
            bar.set_length(p.total as u64);
            bar.set_position(p.done as u64);
        },
    )
    .context("cannot open the retrieval databases")?;
    bar.finish_and_clear();
    Ok(databases)
}
