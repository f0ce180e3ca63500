//! `retask index build|query`: a thin shell over [`retask::retrieval`].

use super::common::{DataArgs, StoreArgs, ThreadArgs};
use anyhow::{bail, Context};
use indicatif::{ProgressBar, ProgressStyle};
use retask::backend;
use retask::data::scene::read_scene_file;
use retask::engine::embed::Embedder;
use retask::retrieval::{
    self, parse_action_list, BuildProgress, Database, RetrievalDatabases, Retrieved, DEFAULT_K,
};
use retask::store::DEFAULT_EMBEDDER;
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[derive(clap::Args)]
pub struct Args {
    /// Sentence embedder: a model-store id or a directory with model.safetensors,
    /// tokenizer.json and config.json.
    #[arg(long, global = true, default_value = DEFAULT_EMBEDDER, value_name = "ID|DIR")]
    embedder: String,

    /// Where the databases live. Default: <model store>/indexes/<embedder id>/.
    #[arg(long, global = true, value_name = "DIR")]
    dir: Option<PathBuf>,

    #[command(flatten)]
    store: StoreArgs,
    #[command(flatten)]
    threads: ThreadArgs,
    #[command(flatten)]
    data: DataArgs,

    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Subcommand)]
enum Command {
    /// Embed the dataset's retrieval records into the goal-step and spatial databases.
    ///
    /// Evaluation records never enter them. Loads and keeps existing databases when they
    /// already hold exactly the current documents (so re-running is cheap); --force rebuilds.
    Build {
        /// Rebuild even when the saved databases are current.
        #[arg(long)]
        force: bool,
    },
    /// Print the top-k documents of one database for a query.
    Query(QueryArgs),
}

#[derive(clap::Args)]
#[command(group(clap::ArgGroup::new("query").required(true).args(["text", "scene", "video"])))]
struct QueryArgs {
    /// Which database: `goalstep` (f_gs, queried with an action sequence) or `spatial` (f_s,
    /// queried with an initial scene graph).
    #[arg(long, value_parser = ["goalstep", "spatial"])]
    db: String,
    /// Query text. For goalstep, the actions of S separated by `;` or new lines; for spatial,
    /// any description of a scene.
    #[arg(long)]
    text: Option<String>,
    /// A scene-graph JSON file (`{"nodes": [...], "edges": [...]}`, or a spatial annotation
    /// whose `initial` graph is used); spatial only.
    #[arg(long, value_name = "FILE")]
    scene: Option<PathBuf>,
    /// Query with a dataset video's own S (goalstep) or initial graph G (spatial).
    #[arg(long, value_name = "VIDEO_ID")]
    video: Option<String>,
    /// How many documents to return.
    #[arg(short, default_value_t = DEFAULT_K)]
    k: usize,
    /// Print the retrieved documents as JSON lines instead of a summary.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let home = args.store.home.as_deref();
    let threads = args
        .threads
        .threads
        .unwrap_or_else(backend::default_threads);
    let embedder = backend::load_embedder(&args.embedder, home, threads)?;
    let store = backend::open_store(home).context("cannot open the model store")?;
    let dir = args
        .dir
        .unwrap_or_else(|| retrieval::default_dir(store.root(), embedder.model_id()));
    match args.command {
        Command::Build { force } => build(&dir, &args.data, embedder, force),
        Command::Query(query) => run_query(&dir, embedder, &args.data, query),
    }
}

fn build(
    dir: &Path,
    data: &DataArgs,
    embedder: Arc<dyn Embedder>,
    force: bool,
) -> anyhow::Result<()> {
    let dataset = data.load()?;
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template("{msg:>9} [{bar:30}] {pos}/{len} documents ({elapsed})")?
            .progress_chars("=> "),
    );
    let mut truncated = [0usize; 2];
    let mut progress = |p: BuildProgress| {
        bar.set_message(p.database.as_str());
        bar.set_length(p.total as u64);
        bar.set_position(p.done as u64);
        truncated[p.database as usize] = p.truncated;
    };
    let (databases, built) = if force {
        let databases = RetrievalDatabases::build_and_save(dir, &dataset, embedder, &mut progress)?;
        (databases, true)
    } else {
        RetrievalDatabases::open_or_build(dir, &dataset, embedder, &mut progress)?
    };
    bar.finish_and_clear();
    for (database, count) in [Database::GoalStep, Database::Spatial]
        .into_iter()
        .zip(truncated)
    {
        if count > 0 {
            println!(
                "note: {count} {} documents exceed the embedder's token limit; only their \
                 leading part is embedded",
                database.as_str()
            );
        }
    }
    println!(
        "{} {} goal-step and {} spatial documents ({}) in {}",
        if built { "built" } else { "up to date:" },
        databases.goal_step().len(),
        databases.spatial().len(),
        databases.embedder().model_id(),
        dir.display()
    );
    Ok(())
}

fn run_query(
    dir: &Path,
    embedder: Arc<dyn Embedder>,
    data: &DataArgs,
    query: QueryArgs,
) -> anyhow::Result<()> {
    let databases = RetrievalDatabases::load(dir, embedder)?;
    let dataset = match &query.video {
        Some(_) => Some(data.load()?),
        None => None,
    };
    let dataset = dataset.as_ref();
    match query.db.as_str() {
        "goalstep" => {
            let actions: Vec<String> = match (&query.text, &query.video) {
                (Some(text), _) => parse_action_list(text),
                (_, Some(id)) => dataset
                    .and_then(|d| d.record(id))
                    .with_context(|| format!("no record with video id {id}"))?
                    .action_sequence(),
                _ => bail!(
                    "--scene queries the spatial database; give the goal-step database --text \
                     or --video"
                ),
            };
            print_hits(&databases.f_gs(&actions, query.k)?, query.json, |d| {
                format!(
                    "{}  {} | {} | {}",
                    d.video_id,
                    d.goal_category,
                    d.goal_description,
                    summary(d.steps.iter().map(|s| s.description.as_str()))
                )
            })
        }
        _ => {
            let hits = match (&query.text, &query.scene, &query.video) {
                (Some(text), _, _) => databases.query_spatial(text, query.k)?,
                (_, Some(file), _) => databases.f_s(&read_scene_file(file)?, query.k)?,
                (_, _, Some(id)) => {
                    let annotation = dataset
                        .and_then(|d| d.spatial(id))
                        .with_context(|| format!("video {id} has no spatial annotation"))?;
                    databases.f_s(&annotation.initial, query.k)?
                }
                _ => bail!("give --text, --scene or --video"),
            };
            print_hits(&hits, query.json, |d| {
                format!(
                    "{}  {} objects, {} changes | {}",
                    d.video_id,
                    d.initial.nodes.len(),
                    d.changes.len(),
                    summary(d.initial.nodes.iter().map(|n| n.name.as_str()))
                )
            })
        }
    }
}

fn print_hits<D: serde::Serialize>(
    hits: &[Retrieved<D>],
    json: bool,
    describe: impl Fn(&D) -> String,
) -> anyhow::Result<()> {
    for (rank, hit) in hits.iter().enumerate() {
        if json {
            println!(
                "{}",
                serde_json::json!({ "rank": rank + 1, "score": hit.score, "document": hit.document })
            );
        } else {
            println!(
                "{}. {:.4}  {}",
                rank + 1,
                hit.score,
                describe(&hit.document)
            );
        }
    }
    Ok(())
}

/// The first few items, then how many more.
fn summary<'a>(items: impl Iterator<Item = &'a str>) -> String {
    let items: Vec<&str> = items.collect();
    const SHOWN: usize = 4;
    let mut text = items
        .iter()
        .take(SHOWN)
        .copied()
        .collect::<Vec<_>>()
        .join("; ");
    if items.len() > SHOWN {
        text.push_str(&format!("; … (+{})", items.len() - SHOWN));
    }
    text
}
