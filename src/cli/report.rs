//! `retask report`: a thin shell over [`retask::report::run_html`].

use super::common::DataArgs;
use anyhow::Context;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// An evaluation run directory (`retask eval --out DIR`): its results.jsonl and
    /// summary.json.
    #[arg(value_name = "RUN_DIR")]
    run_dir: PathBuf,
    /// Where to write the page (default: RUN_DIR/report.html). One self-contained file: it
    /// opens from disk on an offline machine.
    #[arg(long, value_name = "FILE.html")]
    out: Option<PathBuf>,
    #[command(flatten)]
    data: DataArgs,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let dataset = args.data.load()?;
    let html = retask::report::run_html(&args.run_dir, &dataset)
        .with_context(|| format!("cannot make a report of {}", args.run_dir.display()))?;
    let out = args.out.unwrap_or_else(|| args.run_dir.join("report.html"));
    retask::report::write_html(&out, &html)?;
    println!(
        "{} ({:.1} MiB)",
        out.display(),
        html.len() as f64 / (1 << 20) as f64
    );
    Ok(())
}
