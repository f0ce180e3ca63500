//! Vector stores over `usearch`: documents with one embedding each, top-k by cosine
//! similarity, saved as an index file plus a JSON sidecar.
//!
//! A [`VectorIndex<D>`] holds documents of any serialisable type `D` and their vectors. Every
//! vector is checked against the index's [`IndexSpec`] (which embedder made it, and its
//! dimension) before it reaches usearch, whose C++ core would read past a short slice. Small
//! collections are searched exhaustively, large ones through usearch's HNSW graph
//! ([`SearchMode`]); both return the same [`Hit`]s.
//!
//! On disk an index is two files: `NAME.usearch` (usearch's own serialisation) and
//! `NAME.usearch.json` (format version, embedder id, dimension, precision, the documents in
//! key order and the sha256 of the index file). Each is written to a temporary file and
//! renamed into place; the sidecar goes last and names the index file's hash, so a reader
//! never pairs documents with vectors from a different build.
//!
//! **Architecture invariant:** nothing here knows what the documents are; the retrieval
//! databases of the paper live in `crate::retrieval`.

mod error;
mod files;
mod vector_index;

pub use error::IndexError;
pub use vector_index::{
    sidecar_path, Hit, IndexOptions, IndexSpec, Precision, SearchMode, VectorIndex,
    DEFAULT_EXACT_UP_TO,
};
