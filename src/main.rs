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
    /// Transfer an action sequence to a target space (the paper's pipeline).
    Transfer(Box<cli::transfer::Args>),
    /// Decompose a target sequence into move/take/drop/interact primitives and execute them.
    Decompose(cli::decompose::Args),
    /// Run the paper's benchmark on a local model, judged automatically (and compare, merge).
    Eval(Box<cli::eval::Args>),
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
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Transfer(args) => cli::transfer::run(*args),
        Command::Decompose(args) => cli::decompose::run(args),
        Command::Eval(args) => cli::eval::run(*args),
        Command::Models(args) => cli::models::run(args),
        Command::Generate(args) => cli::generate::run(args),
        Command::Bench(args) => cli::bench::run(args),
        Command::Data(args) => cli::data::run(args),
        Command::Index(args) => cli::index::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}
