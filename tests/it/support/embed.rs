//! The default embedder, through the model store (pulled on first use), shared by the
//! embedding, index and retrieval tests.

use retask::engine::embed::BertEmbedder;
use retask::store::{Store, DEFAULT_EMBEDDER};
use std::path::PathBuf;
use std::sync::OnceLock;

/// The store directory of the default embedder, pulled if it is not installed yet.
pub fn default_embedder_dir() -> PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let store = Store::open_default().expect("open the model store");
        store
            .ensure(DEFAULT_EMBEDDER)
            .expect("install the default embedder")
            .path
    })
    .clone()
}

/// The default embedder on `threads` threads, named by its store id.
pub fn default_embedder(threads: usize) -> BertEmbedder {
    BertEmbedder::load(&default_embedder_dir(), threads)
        .expect("load the default embedder")
        .with_model_id(DEFAULT_EMBEDDER)
}

pub fn cosine(a: &[f32], b: &[f32]) -> f32 {
    let dot: f32 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    let norm = |v: &[f32]| v.iter().map(|x| x * x).sum::<f32>().sqrt();
    dot / (norm(a) * norm(b))
}
