//! Flags and helpers several subcommands share: where the model store is, which model to run,
//! how many threads.

use anyhow::Context;
use retask::engine::llm::LoadOptions;
use retask::engine::Llm;
use retask::store::{ModelKind, Store};
use std::path::PathBuf;

/// Selects the model store and a model in it.
#[derive(clap::Args, Debug, Clone)]
pub struct ModelArgs {
    /// Model id from the manifest (`retask models list`) or a path to a local .gguf file.
    /// A manifest model that is not installed yet is pulled first.
    #[arg(long, short, default_value = retask::store::DEFAULT_LLM)]
    pub model: String,
    /// Model store directory (default: $RETASK_HOME, else ~/.cache/retask).
    #[arg(long, env = "RETASK_HOME")]
    pub home: Option<PathBuf>,
    /// A tokenizer.json to encode with instead of the vocabulary in the GGUF file.
    #[arg(long)]
    pub tokenizer: Option<PathBuf>,
    /// CPU threads for the kernels (default: all cores).
    #[arg(long, short)]
    pub threads: Option<usize>,
}

pub fn open_store(home: Option<&PathBuf>) -> anyhow::Result<Store> {
    Ok(match home {
        Some(dir) => Store::open(dir.clone())?,
        None => Store::open_default()?,
    })
}

pub fn default_threads() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}

/// Configures threads, resolves (pulling if needed) and loads the model.
pub fn load_llm(args: &ModelArgs) -> anyhow::Result<Llm> {
    retask::engine::configure_threads(args.threads.unwrap_or_else(default_threads));
    let store = open_store(args.home.as_ref())?;
    let resolved = store.ensure(&args.model)?;
    if resolved.kind != ModelKind::Llm {
        anyhow::bail!(
            "`{}` is an embedding model, not a language model",
            args.model
        );
    }
    let options = LoadOptions {
        tokenizer_json: args.tokenizer.clone(),
        ..LoadOptions::default()
    };
    Llm::load(&resolved.path, &resolved.id, &options)
        .with_context(|| format!("cannot load model `{}`", args.model))
}
