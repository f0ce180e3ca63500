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

    /// The length of every vector the embedder returns.
    fn dim(&self) -> usize;

    /// One unit-length vector per text, in the order given, and which texts were too long for
    /// the model and embedded from their leading part only.
    fn embed_batch(&self, texts: &[&str]) -> Result<Embeddings, EmbedError>;

    /// One unit-length vector per text, in the order given. Truncated texts are reported on
    /// stderr; callers that want to report them themselves use [`Embedder::embed_batch`].
    fn embed(&self, texts: &[&str]) -> Result<Vec<Vec<f32>>, EmbedError> {
        let Embeddings { vectors, truncated } = self.embed_batch(texts)?;
        if let Some(&first) = truncated.first() {
            // A warning, not an error: the reference implementation truncates the same way,
            // and the leading tokens carry most of a text's meaning. But whoever embeds long
            // documents should know that their tails were not seen.
            eprintln!(
                "warning: {} of {} texts exceed the token limit of {} and were truncated to it (first: #{first}, {:?})",
                truncated.len(),
                texts.len(),
                self.model_id(),
                preview(texts[first]),
            );
        }
        Ok(vectors)
    }

    /// The vector of a single text.
    fn embed_one(&self, text: &str) -> Result<Vec<f32>, EmbedError> {
        Ok(self.embed(&[text])?.remove(0))
    }
}

/// What [`Embedder::embed_batch`] returns.
#[derive(Clone, Debug, Default)]
pub struct Embeddings {
    /// One vector per input text, in input order.
    pub vectors: Vec<Vec<f32>>,
    /// Indexes of the texts that exceeded the model's token limit and were truncated.
    pub truncated: Vec<usize>,
}

/// The start of a text, for messages.
fn preview(text: &str) -> String {
    const CHARS: usize = 40;
    let mut short: String = text.chars().take(CHARS).collect();
    if text.chars().nth(CHARS).is_some() {
        short.push('…');
    }
    short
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
    #[error("the token ids of text #{index} cannot be embedded: {message}")]
    Tokens { index: usize, message: String },
    #[error("cannot start {threads} embedding threads: {message}")]
    Threads { threads: usize, message: String },
    /// An [`Embedder`] other than the local encoder (e.g. a remote server) failed; the source
    /// says how.
    #[error(transparent)]
    Backend(Box<dyn std::error::Error + Send + Sync>),
}
