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
    /// Model id from the manifest (`retask models list`), a path to a local .gguf file, or
    /// `openai:NAME` for model NAME on an OpenAI-compatible server (see --base-url). A
    /// manifest model that is not installed yet is pulled first.
    #[arg(long, short, default_value = retask::store::DEFAULT_LLM, value_name = "ID|FILE")]
    pub model: String,
    /// A tokenizer.json to encode with instead of the vocabulary in the GGUF file.
    #[arg(long, value_name = "FILE")]
    pub tokenizer: Option<PathBuf>,
    #[command(flatten)]
    pub store: StoreArgs,
    #[command(flatten)]
    pub threads: ThreadArgs,
    /// API root of the OpenAI-compatible server an `openai:NAME` model runs on (the key comes
    /// from $OPENAI_API_KEY and is never printed).
    #[arg(
        long,
        env = "OPENAI_BASE_URL",
        value_name = "URL",
        default_value = retask::remote::DEFAULT_BASE_URL
    )]
    pub base_url: String,
    /// Requests in flight at once on the server of an `openai:NAME` model.
    #[arg(long, value_name = "N")]
    pub parallel: Option<usize>,
}

impl ModelArgs {
    pub fn spec(&self) -> ModelSpec {
        ModelSpec {
            model: self.model.clone(),
            home: self.store.home.clone(),
            tokenizer: self.tokenizer.clone(),
            threads: self.threads.threads,
            base_url: Some(self.base_url.clone()),
            parallel: self.parallel,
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

/// The retrieval databases of `embedder` for `dataset` ([`retask::backend::open_retrieval`]:
/// loaded, or built on first use), with a progress bar while they are built.
pub fn open_databases(
    embedder: &str,
    home: Option<&Path>,
    dataset: &retask::data::Dataset,
    threads: usize,
) -> anyhow::Result<retask::retrieval::RetrievalDatabases> {
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "building the retrieval databases: {msg:>9} [{bar:30}] {pos}/{len}",
        )?
        .progress_chars("=> "),
    );
    let (databases, _) = retask::backend::open_retrieval(
        embedder,
        home,
        dataset,
        threads,
        &mut |p: retask::retrieval::BuildProgress| {
            bar.set_message(p.database.as_str());
            bar.set_length(p.total as u64);
            bar.set_position(p.done as u64);
        },
    )
    .context("cannot open the retrieval databases")?;
    bar.finish_and_clear();
    Ok(databases)
}
