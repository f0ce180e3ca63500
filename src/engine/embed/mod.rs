//! Sentence embeddings with BERT-family encoders, the way sentence-transformers computes them:
//! tokenise (truncating at the model's maximum length), run the encoder, pool the token states
//! (mean over the real tokens, or the `[CLS]` state where the model says so), L2-normalise.
//!
//! A model is a directory with `model.safetensors`, `tokenizer.json` and `config.json`, as the
//! model store resolves it; sentence-transformers' `sentence_bert_config.json` (maximum
//! sequence length) and `1_Pooling/config.json` (pooling mode) are read when present.
//! `all-MiniLM-L6-v2` is the default; other BERT encoders (bge-small, e5-small, …) load the
//! same way.
//!
//! Domain code depends only on the [`Embedder`] trait. The implementation, [`BertEmbedder`],
//! runs its own forward pass over packed (unpadded) batches with a fixed number of threads;
//! `ops` holds the kernels and `bert` the model. It knows nothing of what the texts mean.

mod bert;
mod embedder;
mod ops;

pub use bert::BertConfig;
pub use embedder::{BertEmbedder, Pooling};

use std::path::PathBuf;

/// Turns texts into fixed-length vectors whose cosine similarity reflects meaning.
pub trait Embedder: Send + Sync {
    /// A stable name for the model, recorded next to anything built from its vectors so a
    /// later run can tell whether they are comparable (e.g. `all-minilm-l6-v2`).
    fn model_id(&self) -> &str;

    /// The length of every vector [`Embedder::embed`] returns.
    fn dim(&self) -> usize;

    /// One unit-length vector per text, in the order given.
    fn embed(&self, texts: &[&str]) -> Result<Vec<Vec<f32>>, EmbedError>;

    /// The vector of a single text.
    fn embed_one(&self, text: &str) -> Result<Vec<f32>, EmbedError> {
        Ok(self.embed(&[text])?.remove(0))
    }
}

/// Why a model could not be loaded or a text not embedded.
#[derive(Debug, thiserror::Error)]
pub enum EmbedError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not valid JSON for this file: {source}")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("{path}: field `{field}`: {message}")]
    Config {
        path: PathBuf,
        field: &'static str,
        message: String,
    },
    #[error("{path}: tensor `{name}`: {message}")]
    Weights {
        path: PathBuf,
        name: String,
        message: String,
    },
    #[error("{path}: cannot use this tokenizer: {message}")]
    Tokenizer { path: PathBuf, message: String },
    #[error("cannot tokenise text #{index}: {message}")]
    Encode { index: usize, message: String },
    #[error("cannot start {threads} embedding threads: {message}")]
    Threads { threads: usize, message: String },
}
