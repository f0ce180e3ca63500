//! The `retask` command line: a thin shell over the library. Each subcommand lives in
//! `src/cli/<name>.rs` as an `Args` struct (its flags are its manual) and a `run` function.

mod cli;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Transfer household action sequences between heterogeneous spaces with local models.
#[derive(Parser)]
#[command(name = "retask", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// List, pull and verify models in the local model store.
    Models(cli::models::Args),
    /// Generate text (or a JSON document) with a local GGUF model.
    Generate(cli::generate::Args),
    /// Measure prompt-processing and decode speed, like llama-bench.
    Bench(cli::bench::Args),
    /// Build, check and summarise the Goalstep-Spatial dataset.
    Data(cli::data::Args),
    /// Build and query the goal-step and spatial vector databases.
    Index(cli::index::Args),
    /// Serve the local model and embedder over an OpenAI-compatible HTTP API.
    Serve(cli::serve::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Models(args) => cli::models::run(args),
        Command::Generate(args) => cli::generate::run(args),
        Command::Bench(args) => cli::bench::run(args),
        Command::Data(args) => cli::data::run(args),
        Command::Index(args) => cli::index::run(args),
        Command::Serve(args) => cli::serve::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}
