//! What the transfer benches share: a local model on a fixed thread count, and the dataset
//! with its retrieval databases (default embedder, opened or built where `retask index build`
//! keeps them).

use retask::backend::{self, ModelSpec};
use retask::data::Dataset;
use retask::engine::Llm;
use retask::retrieval::RetrievalDatabases;

/// The local model `id` on `threads` threads.
pub fn model(id: &str, threads: usize) -> Llm {
    backend::load_llm(&ModelSpec {
        threads: Some(threads),
        ..ModelSpec::new(id)
    })
    .unwrap_or_else(|e| panic!("the model {id} loads: {e}"))
}

/// The committed dataset and its retrieval databases.
pub fn dataset_and_databases(threads: usize) -> (Dataset, RetrievalDatabases) {
    let dataset = Dataset::load_default().expect("the committed dataset");
    let (databases, _) = backend::open_retrieval(
        retask::store::DEFAULT_EMBEDDER,
        None,
        &dataset,
        threads,
        &mut |_| {},
    )
    .expect("the retrieval databases");
    (dataset, databases)
}
