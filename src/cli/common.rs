//! Flags several subcommands share, defined once so they mean the same everywhere: where the
//! model store is, which model to run, how many threads, where the dataset is.

use anyhow::Context;
use retask::backend::ModelSpec;
use std::io::Read;
use std::path::{Path, PathBuf};

/// The model store directory.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct StoreArgs {
    /// Model store directory (default: $RETASK_HOME, else ~/.cache/retask).
    #[arg(long, env = "RETASK_HOME", value_name = "DIR", global = true)]
    pub home: Option<PathBuf>,
}

/// CPU threads for the kernels.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct ThreadArgs {
    /// CPU threads for the kernels (default: every core).
    #[arg(long, short, value_name = "N", global = true)]
    pub threads: Option<usize>,
}

/// Selects a language model (and the store it lives in).
#[derive(clap::Args, Debug, Clone)]
pub struct ModelArgs {
    /// Model id from the manifest (`retask models list`) or a path to a local .gguf file.
    /// A manifest model that is not installed yet is pulled first.
    #[arg(long, short, default_value = retask::store::DEFAULT_LLM, value_name = "ID|FILE")]
    pub model: String,
    /// A tokenizer.json to encode with instead of the vocabulary in the GGUF file.
    #[arg(long, value_name = "FILE")]
    pub tokenizer: Option<PathBuf>,
    #[command(flatten)]
    pub store: StoreArgs,
    #[command(flatten)]
    pub threads: ThreadArgs,
}

impl ModelArgs {
    pub fn spec(&self) -> ModelSpec {
        ModelSpec {
            model: self.model.clone(),
            home: self.store.home.clone(),
            tokenizer: self.tokenizer.clone(),
            threads: self.threads.threads,
        }
    }
}

/// Selects the dataset directory.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct DataArgs {
    /// Dataset directory (default: $RETASK_DATA, else the `data/` folder of the checkout this
    /// binary was built from).
    #[arg(long = "data", value_name = "DIR", global = true)]
    pub dir: Option<PathBuf>,
}

impl DataArgs {
    /// The dataset directory these flags name (see [`retask::data::resolve_data_dir`]).
    pub fn resolve(&self) -> anyhow::Result<PathBuf> {
        Ok(retask::data::resolve_data_dir(self.dir.as_deref())?)
    }

    /// Loads the dataset these flags name.
    pub fn load(&self) -> anyhow::Result<retask::data::Dataset> {
        let dir = self.resolve()?;
        retask::data::Dataset::load(&dir)
            .with_context(|| format!("cannot load the dataset in {}", dir.display()))
    }
}

/// Reads a JSON Schema from a file, or from stdin for `-`.
pub fn read_json_schema(path: &Path) -> anyhow::Result<serde_json::Value> {
    let text = if path.as_os_str() == "-" {
        let mut s = String::new();
        std::io::stdin()
            .read_to_string(&mut s)
            .context("cannot read the schema from stdin")?;
        s
    } else {
        std::fs::read_to_string(path)
            .with_context(|| format!("cannot read the schema file {}", path.display()))?
    };
    serde_json::from_str(&text).with_context(|| {
        format!(
            "{} is not valid JSON (a JSON Schema document is expected)",
            path.display()
        )
    })
}
