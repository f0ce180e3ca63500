//! `retask data`: build, check and summarise the Goalstep-Spatial dataset. The work is done by
//! `retask::data::{build, check, stats}`; this file parses flags and prints.

use super::common::DataArgs;
use anyhow::Context;
use retask::data::build::{build, BuildConfig, DEFAULT_PAIRS_SEED, DEFAULT_SPLIT_SEED};
use retask::data::check::check_dataset;
use retask::data::layout::Layout;
use retask::data::stats::render_stats;
use retask::data::Dataset;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    data: DataArgs,
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Subcommand)]
enum Command {
    /// Regenerate every derived file (records, split, silver graphs, lexicon, pairs, schemas)
    /// from the sources. Never writes gold graphs, requirements or knowledge files.
    Build {
        /// Seed of the evaluation / retrieval split.
        #[arg(long, default_value_t = DEFAULT_SPLIT_SEED)]
        split_seed: u64,
        /// Seed of the target-scene augmentation.
        #[arg(long, default_value_t = DEFAULT_PAIRS_SEED)]
        pairs_seed: u64,
    },
    /// Validate every file against its JSON Schema and the semantic rules; exits non-zero and
    /// lists every problem (file, JSON path, what is wrong) when any is found.
    Check,
    /// Print Table I-style scenario counts, the length of S, object-count and inclusion-ratio
    /// histograms, and feasibility per level.
    Stats,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let dir = args.data.resolve()?;
    match args.command {
        Command::Build {
            split_seed,
            pairs_seed,
        } => {
            let config = BuildConfig {
                split_seed,
                pairs_seed,
            };
            let report = build(&Layout::new(&dir), &config)
                .with_context(|| format!("building the dataset in {}", dir.display()))?;
            println!(
                "records {} ({} re-sorted, {} segments without relevance), split {} eval / {} retrieval",
                report.records,
                report.resorted_videos,
                report.missing_relevance,
                report.eval_videos,
                report.retrieval_videos
            );
            println!(
                "silver {}, gold {} (read only), requirements {} (read only), lexicon {} kinds",
                report.silver, report.gold, report.requirements, report.lexicon_entries
            );
            match &report.pairs_skipped {
                None => println!("pairs {}", report.pairs),
                Some(why) => println!("pairs not rebuilt: {why}"),
            }
            println!("{} file(s) changed", report.files_changed);
            Ok(())
        }
        Command::Check => {
            let report = check_dataset(&dir);
            if report.is_ok() {
                println!(
                    "ok: {} files, {} documents valid against their schemas and the semantic rules",
                    report.files, report.documents
                );
                Ok(())
            } else {
                for error in &report.errors {
                    eprintln!("{error}");
                }
                anyhow::bail!("{} problem(s) in {}", report.errors.len(), dir.display())
            }
        }
        Command::Stats => {
            let dataset = Dataset::load(&dir)
                .with_context(|| format!("loading the dataset in {}", dir.display()))?;
            print!("{}", render_stats(&dataset));
            Ok(())
        }
    }
}
