//! [`VectorIndex`]: documents and their vectors in one usearch index.

use super::error::IndexError;
use super::files;
use rayon::prelude::*;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};
use usearch::{Index, IndexOptions as UsearchOptions, MetricKind, ScalarKind};

/// Version of the sidecar layout; a reader rejects versions it does not know.
const FORMAT_VERSION: u32 = 1;

/// Collections up to this size are searched exhaustively by default: at 384 dimensions a scan
/// of 10 000 vectors takes well under a millisecond and is always exact, while the HNSW graph
/// only pays off beyond that.
pub const DEFAULT_EXACT_UP_TO: usize = 10_000;

/// What produced an index's vectors: queries must come from the same embedder.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct IndexSpec {
    /// The embedder's model id (`Embedder::model_id`).
    pub embedder_id: String,
    /// The length of every vector.
    pub dim: usize,
}

impl std::fmt::Display for IndexSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "embedder `{}` ({} dimensions)",
            self.embedder_id, self.dim
        )
    }
}

/// How vectors are stored inside the index. Queries are always given as `f32`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    #[default]
    F32,
    /// Half the memory and file size; cosine scores move by about 1e-3.
    F16,
}

impl Precision {
    fn scalar_kind(self) -> ScalarKind {
        match self {
            Precision::F32 => ScalarKind::F32,
            Precision::F16 => ScalarKind::F16,
        }
    }
}

/// Exhaustive or graph search.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SearchMode {
    /// Exact up to [`IndexOptions::exact_up_to`] documents, HNSW beyond.
    Auto,
    /// Compare the query with every vector.
    Exact,
    /// Walk the HNSW graph (approximate).
    Approximate,
}

/// Knobs of a new index; the defaults suit sentence embeddings.
#[derive(Clone, Debug)]
pub struct IndexOptions {
    pub precision: Precision,
    /// The largest collection [`SearchMode::Auto`] searches exhaustively.
    pub exact_up_to: usize,
    /// HNSW edges per node (usearch's default when 0).
    pub connectivity: usize,
    /// HNSW candidate-list size while inserting (usearch's default when 0).
    pub expansion_add: usize,
    /// HNSW candidate-list size while searching (usearch's default when 0).
    pub expansion_search: usize,
}

impl Default for IndexOptions {
    fn default() -> Self {
        Self {
            precision: Precision::F32,
            exact_up_to: DEFAULT_EXACT_UP_TO,
            connectivity: 0,
            expansion_add: 0,
            expansion_search: 0,
        }
    }
}

/// One search result: the document, its key, and its cosine similarity to the query.
#[derive(Debug)]
pub struct Hit<'a, D> {
    pub key: u64,
    /// Cosine similarity in [-1, 1]; higher is closer.
    pub score: f32,
    pub document: &'a D,
}

/// Documents of type `D`, each with one vector, searchable by cosine similarity. A document's
/// key is its position in insertion order.
pub struct VectorIndex<D> {
    spec: IndexSpec,
    options: IndexOptions,
    index: Index,
    documents: Vec<D>,
}

/// What the sidecar file records next to the index file.
#[derive(Serialize, Deserialize)]
struct Sidecar<Documents> {
    format: u32,
    spec: IndexSpec,
    precision: Precision,
    exact_up_to: usize,
    /// The number of vectors in the index file, which must equal the number of documents.
    count: usize,
    /// sha256 of the index file, so a sidecar is never paired with another build's vectors.
    index_sha256: String,
    /// Documents in key order (`&[D]` when saving, `Vec<D>` when loading).
    documents: Documents,
}

/// The sidecar of the index file at `path`: `PATH.json`.
pub fn sidecar_path(path: &Path) -> PathBuf {
    let mut name = path.as_os_str().to_os_string();
    name.push(".json");
    PathBuf::from(name)
}

impl<D> VectorIndex<D> {
    /// An empty index for vectors described by `spec`.
    pub fn new(spec: IndexSpec, options: IndexOptions) -> Result<Self, IndexError> {
        let index = new_usearch_index(spec.dim, &options)?;
        Ok(Self {
            spec,
            options,
            index,
            documents: Vec::new(),
        })
    }

    pub fn spec(&self) -> &IndexSpec {
        &self.spec
    }

    pub fn len(&self) -> usize {
        self.documents.len()
    }

    pub fn is_empty(&self) -> bool {
        self.documents.is_empty()
    }

    /// All documents, in key order.
    pub fn documents(&self) -> &[D] {
        &self.documents
    }

    pub fn get(&self, key: u64) -> Option<&D> {
        self.documents.get(usize::try_from(key).ok()?)
    }

    /// Sets how many candidates an HNSW search keeps (usearch's `ef`, 64 by default): more
    /// finds more of the true neighbours at a proportional cost in time. Exact search ignores it.
    pub fn set_expansion_search(&mut self, candidates: usize) {
        self.index.change_expansion_search(candidates);
        self.options.expansion_search = candidates;
    }

    /// Makes room for `additional` more vectors (usearch refuses inserts beyond its capacity).
    pub fn reserve(&mut self, additional: usize) -> Result<(), IndexError> {
        let needed = self.documents.len() + additional;
        if needed > self.index.capacity() {
            let threads = rayon::current_num_threads();
            self.index
                .reserve_capacity_and_threads(needed, threads)
                .map_err(IndexError::usearch("reserve memory"))?;
        }
        self.documents.reserve(additional);
        Ok(())
    }

    /// Adds one document and returns its key.
    pub fn add(&mut self, document: D, vector: &[f32]) -> Result<u64, IndexError> {
        self.check(vector)?;
        if self.documents.len() == self.index.capacity() {
            self.reserve(self.documents.len().max(64))?;
        }
        let key = self.documents.len() as u64;
        self.index
            .add(key, vector)
            .map_err(IndexError::usearch("add a vector"))?;
        self.documents.push(document);
        Ok(key)
    }

    /// Adds many documents at once, inserting in parallel on the current rayon pool. Either all
    /// are added or, if a vector is invalid, none.
    pub fn extend(&mut self, items: Vec<(D, Vec<f32>)>) -> Result<(), IndexError>
    where
        D: Send + Sync,
    {
        for (_, vector) in &items {
            self.check(vector)?;
        }
        self.reserve(items.len())?;
        let first = self.documents.len() as u64;
        let index = &self.index;
        items
            .par_iter()
            .enumerate()
            .try_for_each(|(i, (_, vector))| {
                index
                    .add(first + i as u64, vector)
                    .map_err(IndexError::usearch("add a vector"))
            })?;
        self.documents
            .extend(items.into_iter().map(|(document, _)| document));
        Ok(())
    }

    /// The `k` documents most similar to `query`, best first ([`SearchMode::Auto`]).
    pub fn search(&self, query: &[f32], k: usize) -> Result<Vec<Hit<'_, D>>, IndexError> {
        self.search_with(query, k, SearchMode::Auto)
    }

    /// [`Self::search`] with an explicit search mode.
    pub fn search_with(
        &self,
        query: &[f32],
        k: usize,
        mode: SearchMode,
    ) -> Result<Vec<Hit<'_, D>>, IndexError> {
        self.check(query)?;
        let k = k.min(self.documents.len());
        if k == 0 {
            return Ok(Vec::new());
        }
        let exact = match mode {
            SearchMode::Exact => true,
            SearchMode::Approximate => false,
            SearchMode::Auto => self.documents.len() <= self.options.exact_up_to,
        };
        let matches = if exact {
            self.index.exact_search(query, k)
        } else {
            self.index.search(query, k)
        };
        let matches = matches.map_err(IndexError::usearch("search"))?;
        Ok(matches
            .keys
            .iter()
            .zip(&matches.distances)
            .filter_map(|(&key, &distance)| {
                // usearch's cosine metric is a distance, `1 - cos`.
                Some(Hit {
                    key,
                    score: 1.0 - distance,
                    document: self.get(key)?,
                })
            })
            .collect())
    }

    /// Length and finiteness: usearch would read past a short slice, and a NaN would poison
    /// every distance it touches.
    fn check(&self, vector: &[f32]) -> Result<(), IndexError> {
        if vector.len() != self.spec.dim {
            return Err(IndexError::DimensionMismatch {
                expected: self.spec.dim,
                got: vector.len(),
                embedder: self.spec.embedder_id.clone(),
            });
        }
        match vector.iter().position(|v| !v.is_finite()) {
            Some(position) => Err(IndexError::NonFinite { position }),
            None => Ok(()),
        }
    }
}

impl<D: Serialize + DeserializeOwned> VectorIndex<D> {
    /// Writes the index to `path` and its sidecar to [`sidecar_path`]`(path)`, each atomically.
    pub fn save(&self, path: &Path) -> Result<(), IndexError> {
        let mut bytes = vec![0u8; self.index.serialized_length()];
        self.index
            .save_to_buffer(&mut bytes)
            .map_err(IndexError::usearch("serialise the index"))?;
        let sidecar = Sidecar {
            format: FORMAT_VERSION,
            spec: self.spec.clone(),
            precision: self.options.precision,
            exact_up_to: self.options.exact_up_to,
            count: self.documents.len(),
            index_sha256: hex_sha256(&bytes),
            documents: self.documents.as_slice(),
        };
        let json = serde_json::to_vec(&sidecar).map_err(IndexError::Serialize)?;
        files::write_atomically(path, &bytes)?;
        files::write_atomically(&sidecar_path(path), &json)
    }

    /// Reads an index saved by [`Self::save`], refusing one built for a different embedder or
    /// dimension than `expected`.
    pub fn load(path: &Path, expected: &IndexSpec) -> Result<Self, IndexError> {
        let sidecar_file = sidecar_path(path);
        let corrupt = |file: &Path, message: String| IndexError::Corrupt {
            path: file.to_owned(),
            message,
        };
        let sidecar_bytes = files::read(&sidecar_file)?;
        // The header first, so a sidecar of another format or embedder is reported as such
        // rather than as a failure to parse its documents.
        #[derive(Deserialize)]
        struct Header {
            format: u32,
            spec: IndexSpec,
        }
        let header: Header = serde_json::from_slice(&sidecar_bytes)
            .map_err(|err| corrupt(&sidecar_file, format!("not an index sidecar: {err}")))?;
        if header.format != FORMAT_VERSION {
            return Err(corrupt(
                &sidecar_file,
                format!(
                    "sidecar format {} (this build reads {FORMAT_VERSION})",
                    header.format
                ),
            ));
        }
        if &header.spec != expected {
            return Err(IndexError::EmbedderMismatch {
                path: path.to_owned(),
                built: header.spec,
                expected: expected.clone(),
            });
        }
        let sidecar: Sidecar<Vec<D>> = serde_json::from_slice(&sidecar_bytes)
            .map_err(|err| corrupt(&sidecar_file, format!("cannot read its documents: {err}")))?;

        let bytes = files::read(path)?;
        if hex_sha256(&bytes) != sidecar.index_sha256 {
            return Err(corrupt(
                path,
                format!(
                    "does not match its sidecar {} (an interrupted save?)",
                    sidecar_file.display()
                ),
            ));
        }
        let options = IndexOptions {
            precision: sidecar.precision,
            exact_up_to: sidecar.exact_up_to,
            ..IndexOptions::default()
        };
        let index = new_usearch_index(sidecar.spec.dim, &options)?;
        index
            .load_from_buffer(&bytes)
            .map_err(IndexError::usearch("load the index file"))?;
        if index.dimensions() != sidecar.spec.dim
            || index.size() != sidecar.count
            || sidecar.documents.len() != sidecar.count
        {
            return Err(corrupt(
                path,
                format!(
                    "holds {} vectors of {} dimensions, its sidecar {} documents of {}",
                    index.size(),
                    index.dimensions(),
                    sidecar.documents.len(),
                    sidecar.spec.dim
                ),
            ));
        }
        Ok(Self {
            spec: sidecar.spec,
            options,
            index,
            documents: sidecar.documents,
        })
    }
}

fn new_usearch_index(dim: usize, options: &IndexOptions) -> Result<Index, IndexError> {
    let usearch_options = UsearchOptions {
        dimensions: dim,
        metric: MetricKind::Cos,
        quantization: options.precision.scalar_kind(),
        connectivity: options.connectivity,
        expansion_add: options.expansion_add,
        expansion_search: options.expansion_search,
        multi: false,
    };
    Index::new(&usearch_options).map_err(IndexError::usearch("create an index"))
}

fn hex_sha256(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}
