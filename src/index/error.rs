//! What can go wrong building, saving, loading or querying a vector index.

use super::IndexSpec;
use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum IndexError {
    #[error("vector has {got} dimensions but the index holds {expected}-dimensional vectors ({embedder})")]
    DimensionMismatch {
        expected: usize,
        got: usize,
        embedder: String,
    },
    #[error("vector has a non-finite value at position {position}; embeddings must be finite")]
    NonFinite { position: usize },
    #[error("{path}: no index here; build it first (`retask index build`)")]
    Missing { path: PathBuf },
    #[error(
        "{path}: built with {built} but queried with {expected}; rebuild the index with the current embedder (`retask index build`)"
    )]
    EmbedderMismatch {
        path: PathBuf,
        built: IndexSpec,
        expected: IndexSpec,
    },
    #[error("{path}: {message}; rebuild the index (`retask index build`)")]
    Corrupt { path: PathBuf, message: String },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot serialise the index documents: {0}")]
    Serialize(#[source] serde_json::Error),
    #[error("usearch could not {operation}: {message}")]
    Usearch {
        operation: &'static str,
        message: String,
    },
}

impl IndexError {
    pub(crate) fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> IndexError {
        let path = path.into();
        move |source| IndexError::Io { path, source }
    }

    /// Wraps one of usearch's C++ exceptions (which only carry a message).
    pub(crate) fn usearch<E: std::fmt::Display>(
        operation: &'static str,
    ) -> impl FnOnce(E) -> IndexError {
        move |err| IndexError::Usearch {
            operation,
            message: err.to_string(),
        }
    }
}
