//! Where the model store and the runtime meet: a model named on the command line (or in a
//! test) becomes a loaded language model or sentence embedder.
//!
//! A model spec is a manifest id (`smollm2-135m-instruct`, pulled into the store when missing)
//! or a path to a local `.gguf` file (an embedder: a directory with `model.safetensors`,
//! `tokenizer.json` and `config.json`). Commands that only need text generation take the
//! result as a [`TextGenerator`], so other backends plug in behind the same spec: a spec
//! `openai:NAME` is model NAME on an OpenAI-compatible server ([`crate::remote`]), at
//! [`ModelSpec::base_url`], else `$OPENAI_BASE_URL`, else OpenAI's API, with the key from
//! `$OPENAI_API_KEY`.

use crate::engine::embed::{BertEmbedder, EmbedError, Embedder};
use crate::engine::llm::LoadOptions;
use crate::engine::{EngineError, Llm, TextGenerator};
use crate::remote::{remote_model_name, OpenAiChat, OpenAiEmbedder, RemoteConfig, RemoteError};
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
    /// The API root of the server an `openai:NAME` model runs on; `None` is
    /// `$OPENAI_BASE_URL`, else OpenAI's. Ignored for local models.
    pub base_url: Option<String>,
    /// Requests in flight at once on a server (`openai:NAME` models only); `None` is the
    /// client's default.
    pub parallel: Option<usize>,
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
            base_url: None,
            parallel: None,
        }
    }

    /// Is this a model on an OpenAI-compatible server (`openai:NAME`)?
    pub fn is_remote(&self) -> bool {
        remote_model_name(&self.model).is_some()
    }

    /// The server connection an `openai:NAME` spec uses.
    pub fn remote_config(&self) -> RemoteConfig {
        let mut config = RemoteConfig::from_env(self.base_url.as_deref());
        if let Some(parallel) = self.parallel {
            config.parallel = parallel;
        }
        config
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
    #[error("cannot use remote model `{model}`: {source}")]
    Remote {
        model: String,
        #[source]
        source: Box<RemoteError>,
    },
    #[error("`{model}` is a model on a server; {what} runs local models only (a manifest id or a .gguf file)")]
    RemoteNotSupported { model: String, what: &'static str },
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
/// Fails for an `openai:NAME` spec: the caller needs the local runtime.
pub fn load_llm(spec: &ModelSpec) -> Result<Llm, BackendError> {
    if spec.is_remote() {
        return Err(BackendError::RemoteNotSupported {
            model: spec.model.clone(),
            what: "this command",
        });
    }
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

/// The text generator a spec names: a client of an OpenAI-compatible server for
/// `openai:NAME`, else a local model (see [`load_llm`]).
pub fn load_generator(spec: &ModelSpec) -> Result<Box<dyn TextGenerator>, BackendError> {
    if let Some(name) = remote_model_name(&spec.model) {
        let remote = |source| BackendError::Remote {
            model: spec.model.clone(),
            source: Box::new(source),
        };
        return Ok(Box::new(
            OpenAiChat::new(name, spec.remote_config()).map_err(remote)?,
        ));
    }
    Ok(Box::new(load_llm(spec)?))
}

/// Resolves (pulling when missing) and loads a sentence embedder named by a manifest id or a
/// directory, on `threads` threads; `openai:NAME` is model NAME behind `POST /embeddings` on
/// the server `$OPENAI_BASE_URL` names (else OpenAI's).
pub fn load_embedder(
    model: &str,
    home: Option<&Path>,
    threads: usize,
) -> Result<Arc<dyn Embedder>, BackendError> {
    if let Some(name) = remote_model_name(model) {
        let embedder =
            OpenAiEmbedder::new(name, RemoteConfig::from_env(None)).map_err(|source| {
                BackendError::Remote {
                    model: model.to_owned(),
                    source: Box::new(source),
                }
            })?;
        return Ok(Arc::new(embedder));
    }
    Ok(Arc::new(load_local_embedder(model, home, threads)?))
}

/// [`load_embedder`] for the local runtime only.
pub fn load_local_embedder(
    model: &str,
    home: Option<&Path>,
    threads: usize,
) -> Result<BertEmbedder, BackendError> {
    if remote_model_name(model).is_some() {
        return Err(BackendError::RemoteNotSupported {
            model: model.to_owned(),
            what: "this command",
        });
    }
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
    Ok(embedder)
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
