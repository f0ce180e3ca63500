//! Where the model store and the runtime meet: a model named on the command line (or in a
//! test) becomes a loaded language model or sentence embedder.
//!
//! A model spec is a manifest id (`smollm2-135m-instruct`, pulled into the store when missing)
//! or a path to a local `.gguf` file (an embedder: a directory with `model.safetensors`,
//! `tokenizer.json` and `config.json`). Commands that only need text generation take the
//! result as a [`TextGenerator`], so other backends plug in behind the same spec.

use crate::engine::embed::{BertEmbedder, EmbedError, Embedder};
use crate::engine::llm::LoadOptions;
use crate::engine::{EngineError, Llm, TextGenerator};
use crate::store::{ModelKind, Store, StoreError};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Which language model to run, and how.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ModelSpec {
    /// A manifest id or a path to a local `.gguf` file.
    pub model: String,
    /// The model store directory; `None` is `$RETASK_HOME`, else `~/.cache/retask`.
    pub home: Option<PathBuf>,
    /// A `tokenizer.json` to encode with instead of the GGUF file's vocabulary.
    pub tokenizer: Option<PathBuf>,
    /// CPU threads for the kernels; `None` is every core.
    pub threads: Option<usize>,
}

impl ModelSpec {
    /// The default model with default settings.
    pub fn default_llm() -> ModelSpec {
        ModelSpec::new(crate::store::DEFAULT_LLM)
    }

    /// `model` with default settings.
    pub fn new(model: impl Into<String>) -> ModelSpec {
        ModelSpec {
            model: model.into(),
            home: None,
            tokenizer: None,
            threads: None,
        }
    }

    /// The thread count this spec runs with.
    pub fn thread_count(&self) -> usize {
        self.threads.unwrap_or_else(default_threads)
    }
}

/// Why a model could not be made ready.
#[derive(Debug, thiserror::Error)]
pub enum BackendError {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("cannot load model `{model}`: {source}")]
    Engine {
        model: String,
        #[source]
        source: EngineError,
    },
    #[error("cannot load embedder `{model}`: {source}")]
    Embedder {
        model: String,
        #[source]
        source: EmbedError,
    },
    #[error(transparent)]
    Retrieval(#[from] crate::retrieval::RetrievalError),
    #[error("`{model}` is {actual}, not {expected}; `retask models list` shows each model's kind")]
    WrongKind {
        model: String,
        expected: &'static str,
        actual: &'static str,
    },
}

/// Every core the process may use.
pub fn default_threads() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}

/// The model store at `home`, or the default one.
pub fn open_store(home: Option<&Path>) -> Result<Store, StoreError> {
    match home {
        Some(dir) => Store::open(dir),
        None => Store::open_default(),
    }
}

fn kind_name(kind: ModelKind) -> &'static str {
    match kind {
        ModelKind::Llm => "a language model",
        ModelKind::Embedder => "an embedding model",
    }
}

/// Sizes the thread pools, resolves the model (pulling a missing manifest model) and loads it.
pub fn load_llm(spec: &ModelSpec) -> Result<Llm, BackendError> {
    crate::engine::configure_threads(spec.thread_count());
    let store = open_store(spec.home.as_deref())?;
    let resolved = store.ensure(&spec.model)?;
    if resolved.kind != ModelKind::Llm {
        return Err(BackendError::WrongKind {
            model: spec.model.clone(),
            expected: kind_name(ModelKind::Llm),
            actual: kind_name(resolved.kind),
        });
    }
    let options = LoadOptions {
        tokenizer_json: spec.tokenizer.clone(),
        ..LoadOptions::default()
    };
    Llm::load(&resolved.path, &resolved.id, &options).map_err(|source| BackendError::Engine {
        model: spec.model.clone(),
        source,
    })
}

/// The text generator a spec names (today always a local model; see [`load_llm`]).
pub fn load_generator(spec: &ModelSpec) -> Result<Box<dyn TextGenerator>, BackendError> {
    Ok(Box::new(load_llm(spec)?))
}

/// Resolves (pulling when missing) and loads a sentence embedder named by a manifest id or a
/// directory, on `threads` threads.
pub fn load_embedder(
    model: &str,
    home: Option<&Path>,
    threads: usize,
) -> Result<Arc<dyn Embedder>, BackendError> {
    let store = open_store(home)?;
    let resolved = store.ensure(model)?;
    if resolved.kind != ModelKind::Embedder {
        return Err(BackendError::WrongKind {
            model: model.to_owned(),
            expected: kind_name(ModelKind::Embedder),
            actual: kind_name(resolved.kind),
        });
    }
    let embedder = BertEmbedder::load(&resolved.path, threads)
        .map_err(|source| BackendError::Embedder {
            model: model.to_owned(),
            source,
        })?
        .with_model_id(resolved.id);
    Ok(Arc::new(embedder))
}

/// The retrieval databases of the embedder `embedder` (a manifest id or a directory) for
/// `dataset`, where `retask index build` keeps them (`<store>/indexes/<embedder id>/`): loads
/// the saved databases, or builds and saves them when they are missing or stale (`progress`
/// sees the build). Returns whether it built.
pub fn open_retrieval(
    embedder: &str,
    home: Option<&Path>,
    dataset: &crate::data::Dataset,
    threads: usize,
    progress: &mut dyn FnMut(crate::retrieval::BuildProgress),
) -> Result<(crate::retrieval::RetrievalDatabases, bool), BackendError> {
    let embedder = load_embedder(embedder, home, threads)?;
    let store = open_store(home)?;
    let dir = crate::retrieval::default_dir(store.root(), embedder.model_id());
    Ok(crate::retrieval::RetrievalDatabases::open_or_build(
        &dir, dataset, embedder, progress,
    )?)
}
