//! `retask eval`: a thin shell over [`retask::eval`].

use super::common::{open_databases, DataArgs, ModelArgs};
use anyhow::{bail, Context};
use indicatif::{ProgressBar, ProgressStyle};
use retask::backend::{self, ModelSpec};
use retask::engine::{SamplingOptions, TextGenerator};
use retask::eval::runner::read_pair_list;
use retask::eval::{
    self, EvalConfig, ModelIdentity, Models, Progress, RunInfo, Selection, Shard, System,
};
use retask::store::DEFAULT_EMBEDDER;
use retask::transfer::pipeline::TransferOptions;
use retask::transfer::rag::RetrievalOptions;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct Args {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(clap::Subcommand)]
enum Command {
    /// Print one table across runs (models × variants), with the paper's GPT-4o rows.
    Compare {
        /// Output directories of `retask eval`.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
    },
    /// Join the outputs of shards (`--shard K/N`) into one results.jsonl and summary.
    Merge {
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Where the merged output goes.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
    },
    /// Recompute summary.json, summary.md and the figure of an output directory (after
    /// adding hand labels, say).
    Summarize {
        dir: PathBuf,
        /// Hand labels for judge agreement.
        #[arg(long, value_name = "DIR", default_value = "results/labels")]
        labels: PathBuf,
        /// First judge every record again with this build's judge (after a judge fix; the
        /// model's outputs, tokens and any procedure verdict are kept) and rewrite results.jsonl.
        #[arg(long)]
        rejudge: bool,
        /// Judge the procedure of every record with an S_t with this language model (a
        /// manifest id, a .gguf file or `openai:NAME`), replacing any earlier procedure
        /// verdict, and fold it into success as a run with `--judge-model` does; implies
        /// --rejudge. `--threads` and `--home` apply to it.
        #[arg(long, value_name = "ID|FILE")]
        judge_model: Option<String>,
        /// API root of the server an `openai:NAME` judge model runs on.
        #[arg(
            long,
            env = "OPENAI_BASE_URL",
            value_name = "URL",
            default_value = retask::remote::DEFAULT_BASE_URL
        )]
        base_url: String,
        /// Seed of the judge's decoding (greedy; kept for the record).
        #[arg(long, default_value_t = 42)]
        seed: u64,
        #[command(flatten)]
        data: DataArgs,
    },
    /// Print the JSON Schema of results.jsonl lines (`results`) or summary.json (`summary`).
    Schema {
        #[arg(value_parser = ["results", "summary", "labels"])]
        which: String,
    },
}

#[derive(clap::Args)]
struct RunArgs {
    /// Which systems to run: direct, goal, goal-rag, property, property-rag, rule-baseline,
    /// or `all` (the five and the baseline); repeat or separate with commas.
    #[arg(long, short = 'V', value_delimiter = ',', default_value = "all")]
    variants: Vec<String>,
    /// Only these pairs: a file of pair ids, one a line (or a JSON array).
    #[arg(long, value_name = "FILE")]
    pairs: Option<PathBuf>,
    /// Only the first N selected pairs (dataset order: by source video, then level).
    #[arg(long, value_name = "N")]
    limit: Option<usize>,
    /// Only pairs whose task requirements can be met in the target (filter (a)).
    #[arg(long)]
    feasible_only: bool,
    /// Run part K of N of the pairs (for N machines; join with `retask eval merge`).
    #[arg(long, value_name = "K/N")]
    shard: Option<String>,
    /// Seed of every sampled token (the default decoding is greedy).
    #[arg(long, default_value_t = 42)]
    seed: u64,
    /// Output directory: results.jsonl, summary.json, summary.md, the figure. A run resumes
    /// from the results.jsonl it finds there.
    #[arg(long, value_name = "DIR", default_value = "eval-out")]
    out: PathBuf,
    /// Pairs per batched pipeline call.
    #[arg(long, default_value_t = 4, value_name = "N")]
    batch: usize,
    /// A language model that judges the procedure (optional; its verdict is its own column
    /// and joins success only when given).
    #[arg(long, value_name = "ID|FILE")]
    judge_model: Option<String>,
    /// Hand labels for judge agreement.
    #[arg(long, value_name = "DIR", default_value = "results/labels")]
    labels: PathBuf,
    /// Sentence embedder of the retrieval databases (built on first use).
    #[arg(long, default_value = DEFAULT_EMBEDDER, value_name = "ID|DIR")]
    embedder: String,
    /// How many times Φts may rewrite S_t after the executor finds a failure.
    #[arg(long, default_value_t = retask::transfer::pipeline::DEFAULT_REFINEMENT_ROUNDS)]
    rounds: usize,
    #[command(flatten)]
    data: DataArgs,
    #[command(flatten)]
    model: ModelArgs,
}

fn parse_systems(names: &[String]) -> anyhow::Result<Vec<System>> {
    let mut systems = Vec::new();
    for name in names {
        if name.trim() == "all" {
            systems.extend(System::ALL);
        } else {
            systems.push(name.parse::<System>()?);
        }
    }
    systems.sort();
    systems.dedup();
    Ok(systems)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    match args.command {
        Some(Command::Compare { dirs }) => {
            print!("{}", eval::compare(&dirs)?);
            Ok(())
        }
        Some(Command::Merge { dirs, out }) => {
            let summary = eval::merge(&dirs, &out, &command_line())?;
            println!("{}", summary.to_markdown());
            Ok(())
        }
        Some(Command::Summarize {
            dir,
            labels,
            rejudge,
            judge_model,
            base_url,
            seed,
            data,
        }) => {
            let mut run = eval::read_run(&dir)?
                .with_context(|| format!("{} has no run.json", dir.display()))?;
            if let Some(id) = judge_model {
                let (mut generator, identity) = load(&ModelSpec {
                    model: id,
                    base_url: Some(base_url),
                    ..args.run.model.spec()
                })?;
                let bar = ProgressBar::new(0);
                bar.set_style(ProgressStyle::with_template(
                    "{elapsed_precise} [{bar:30}] {pos}/{len} records judged, ETA {eta}",
                )?);
                let plain_progress = !std::io::stderr().is_terminal();
                let judged = eval::judge_procedures_dir(
                    &data.load()?,
                    &dir,
                    generator.as_mut(),
                    &identity,
                    seed,
                    &mut |done, total| {
                        bar.set_length(total as u64);
                        bar.set_position(done as u64);
                        if plain_progress {
                            eprintln!("judge: {done}/{total} records");
                        }
                    },
                )?;
                bar.finish_and_clear();
                eprintln!(
                    "judged the procedure of {judged} records in {} with {}",
                    dir.display(),
                    identity.id
                );
                run.judge_model = Some(identity.id);
                // The records now come from two commands: say both.
                run.command = format!("{}; then {}", run.command, command_line());
            } else if rejudge {
                let changed = eval::rejudge_dir(&data.load()?, &dir)?;
                eprintln!("re-judged {}: {changed} verdicts changed", dir.display());
            }
            let summary = eval::write_summary(&dir, &run, Some(&labels))?;
            println!("{}", summary.to_markdown());
            Ok(())
        }
        Some(Command::Schema { which }) => {
            let schema = match which.as_str() {
                "results" => eval::EvalRecord::json_schema(),
                "summary" => eval::Summary::json_schema(),
                _ => schemars::schema_for!(eval::labels::HandLabel).to_value(),
            };
            println!("{}", serde_json::to_string_pretty(&schema)?);
            Ok(())
        }
        None => run_eval(args.run),
    }
}

fn command_line() -> String {
    std::env::args().collect::<Vec<_>>().join(" ")
}

/// Resolves a model spec to its file and loads it, with its identity.
fn load(spec: &ModelSpec) -> anyhow::Result<(Box<dyn TextGenerator>, ModelIdentity)> {
    let sha256 = if spec.is_remote() {
        eval::remote_model_sha256(&spec.remote_config().base_url, &spec.model)
    } else {
        let store = backend::open_store(spec.home.as_deref())?;
        eval::sha256_file(&store.ensure(&spec.model)?.path)?
    };
    let generator = backend::load_generator(spec)?;
    let id = generator.model_id().to_owned();
    Ok((generator, ModelIdentity { id, sha256 }))
}

fn run_eval(args: RunArgs) -> anyhow::Result<()> {
    let systems = parse_systems(&args.variants)?;
    let dataset = args.data.load()?;
    let shard = args.shard.as_deref().map(str::parse::<Shard>).transpose()?;
    let selection = Selection {
        pairs: match &args.pairs {
            Some(path) => Some((path.clone(), read_pair_list(path)?)),
            None => None,
        },
        feasible_only: args.feasible_only,
        limit: args.limit,
        shard,
    };
    let spec = args.model.spec();
    let threads = spec.thread_count();
    let needs_model = systems.iter().any(|s| s.variant().is_some());
    let mut model = if needs_model {
        Some(load(&spec)?)
    } else {
        None
    };
    let databases = if systems
        .iter()
        .any(|s| s.variant().is_some_and(|v| v.uses_retrieval()))
    {
        Some(open_databases(
            &args.embedder,
            args.model.store.home.as_deref(),
            &dataset,
            threads,
        )?)
    } else {
        None
    };
    let mut judge = match &args.judge_model {
        Some(id) => Some(load(&ModelSpec {
            model: id.clone(),
            ..spec.clone()
        })?),
        None => None,
    };
    let prompt_hash = eval::prompt_hash();
    let config = EvalConfig {
        systems: systems.clone(),
        selection,
        seed: args.seed,
        out: args.out.clone(),
        batch_pairs: args.batch,
        transfer: TransferOptions {
            sampling: SamplingOptions {
                seed: args.seed,
                ..retask::transfer::pipeline::default_sampling()
            },
            retrieval: RetrievalOptions::default(),
            refinement_rounds: args.rounds,
            ..TransferOptions::default()
        },
        prompt_hash: prompt_hash.clone(),
    };
    let identity = model.as_ref().map(|(_, id)| id.clone());
    let previous = eval::read_run(&args.out)?;
    if let Some(prev) = &previous {
        let sha = identity
            .as_ref()
            .map_or(eval::runner::NO_MODEL, |i| i.sha256.as_str());
        if prev.model_sha256 != sha || prev.seed != args.seed || prev.prompt_hash != prompt_hash {
            bail!(
                "{} holds a run of model {} (sha256 {}), seed {}, prompt hash {}; this one \
                 differs: use another --out",
                args.out.display(),
                prev.model,
                prev.model_sha256,
                prev.seed,
                prev.prompt_hash
            );
        }
    }
    // run.json from the start, its wall time brought up to date after each batch: an
    // interrupted run keeps what it spent and can be summarized or merged as it is.
    let mut info = RunInfo {
        command: command_line(),
        model: identity
            .as_ref()
            .map_or(eval::runner::NO_MODEL.into(), |i| i.id.clone()),
        model_sha256: identity
            .as_ref()
            .map_or(eval::runner::NO_MODEL.into(), |i| i.sha256.clone()),
        judge_model: judge.as_ref().map(|(_, id)| id.id.clone()),
        seed: args.seed,
        prompt_hash,
        machine: eval::cpu_model(),
        threads,
        pairs: previous.as_ref().map_or(0, |p| p.pairs),
        systems: systems.clone(),
        wall_seconds: previous.as_ref().map_or(0.0, |p| p.wall_seconds),
        shard: shard.map(|s| s.to_string()),
    };
    let earlier_wall = info.wall_seconds;
    for s in previous.iter().flat_map(|p| &p.systems) {
        if !info.systems.contains(s) {
            info.systems.push(*s);
        }
    }
    info.systems.sort();
    eval::write_run(&args.out, &info)?;
    let (mut recorded_made, mut run_written) = (0, std::time::Instant::now());
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} records, ETA {eta} · {msg}",
        )?
        .progress_chars("=> "),
    );
    let started = std::time::Instant::now();
    let mut first_made: Option<(std::time::Instant, usize)> = None;
    // A bar draws nothing into a log file (nohup, CI, Slurm): there, a plain line at most
    // every 10 s (and at the end) says how far the run is.
    let plain_progress = !std::io::stderr().is_terminal();
    let mut last_logged: Option<std::time::Instant> = None;
    let outcome = eval::run(
        &dataset,
        &config,
        Models {
            generator: model
                .as_mut()
                .map(|(g, id)| (g.as_mut() as &mut dyn TextGenerator, id.clone())),
            databases: databases.as_ref(),
            judge: judge
                .as_mut()
                .map(|(g, id)| (g.as_mut() as &mut dyn TextGenerator, id.clone())),
        },
        &mut |p: Progress| {
            bar.set_length(p.total as u64);
            bar.set_position(p.done as u64);
            if p.made > 0 && first_made.is_none() {
                first_made = Some((std::time::Instant::now(), p.done));
            }
            let message = if p.feasible > 0 {
                format!(
                    "success {:.1}% of {} feasible",
                    100.0 * p.successes as f64 / p.feasible as f64,
                    p.feasible
                )
            } else {
                "no feasible pair judged yet".to_owned()
            };
            let due = last_logged.is_none_or(|t| t.elapsed().as_secs() >= 10);
            if plain_progress && (due || p.done == p.total) {
                last_logged = Some(std::time::Instant::now());
                eprintln!(
                    "eval: {}/{} records after {:.0} s, {message}",
                    p.done,
                    p.total,
                    started.elapsed().as_secs_f64()
                );
            }
            bar.set_message(message);
            // Records come in a batch's bursts (the baseline's all at once): at most one
            // write every 5 s, and the last.
            let run_due = run_written.elapsed().as_secs() >= 5 || p.done == p.total;
            if p.made > recorded_made && run_due {
                recorded_made = p.made;
                run_written = std::time::Instant::now();
                info.wall_seconds = earlier_wall + started.elapsed().as_secs_f64();
                info.pairs = info.pairs.max(p.total / systems.len().max(1));
                if let Err(e) = eval::write_run(&args.out, &info) {
                    bar.suspend(|| eprintln!("warning: {e:#} (the run goes on)"));
                }
            }
        },
    )?;
    bar.finish_and_clear();
    let wall = started.elapsed().as_secs_f64();
    info.wall_seconds = earlier_wall + wall;
    info.pairs = info.pairs.max(outcome.selected_pairs);
    let labels = Some(args.labels.as_path()).filter(|p| Path::new(p).exists());
    let summary = eval::write_summary(&args.out, &info, labels)?;
    let replayed = match outcome.replayed_calls {
        0 => String::new(),
        n => format!(", {n} model calls of an interrupted batch answered from its calls.jsonl"),
    };
    eprintln!(
        "{} records ({} resumed, {} made{replayed}) in {:.0} s; wrote {}",
        outcome.resumed + outcome.made,
        outcome.resumed,
        outcome.made,
        wall,
        args.out.display()
    );
    println!("{}", summary.to_markdown());
    Ok(())
}
