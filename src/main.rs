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
    /// Write an evaluation run as one self-contained HTML page.
    Report(cli::report::Args),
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
        Command::Transfer(args) => cli::transfer::run(*args),
        Command::Decompose(args) => cli::decompose::run(args),
        Command::Eval(args) => cli::eval::run(*args),
        Command::Report(args) => cli::report::run(args),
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
            eprintln!("error: {}", error_message(&err));
            ExitCode::FAILURE
        }
    }
}

/// The error and its causes, as `{:#}` prints them, but without a cause the message before it
/// already quotes: library errors put their source's text in their own message (so they read
/// well on their own) and also name it as their source.
fn error_message(err: &anyhow::Error) -> String {
    let mut message = err.to_string();
    for cause in err.chain().skip(1) {
        let cause = cause.to_string();
        if !message.contains(&cause) {
            message.push_str(": ");
            message.push_str(&cause);
        }
    }
    message
}

#[cfg(test)]
mod tests {
    use super::error_message;

    #[derive(Debug, thiserror::Error)]
    #[error("{path}: {source}")]
    struct Quoting {
        path: &'static str,
        #[source]
        source: std::io::Error,
    }

    #[test]
    fn a_cause_the_message_quotes_is_printed_once() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let err = anyhow::Error::new(Quoting {
            path: "pairs.txt",
            source: io,
        });
        assert_eq!(error_message(&err), "pairs.txt: no such file");
    }

    #[test]
    fn context_keeps_every_cause_it_does_not_quote() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let err = anyhow::Error::new(io).context("reading pairs.txt");
        assert_eq!(error_message(&err), "reading pairs.txt: no such file");
    }
}
