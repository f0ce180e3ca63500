//! The real language models from the model store (pulled on first use), loaded once per test
//! process and shared by every test that runs one.

use retask::engine::llm::LoadOptions;
use retask::engine::Llm;
use retask::store::Store;
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Mutex, MutexGuard, OnceLock};

pub const SMOLLM2: &str = "smollm2-135m-instruct";
pub const GEMMA3: &str = "gemma3-270m";

/// Sizes the engine's thread pools once for the whole test process: two threads, the size of
/// the machines this suite runs on (and of CI's).
pub fn configure_threads() {
    static ONCE: OnceLock<()> = OnceLock::new();
    ONCE.get_or_init(|| retask::engine::configure_threads(2));
}

/// The store path of a model, pulled if it is not installed yet.
pub fn model_path(id: &str) -> PathBuf {
    let store = Store::open_default().expect("model store");
    store
        .ensure(id)
        .unwrap_or_else(|e| panic!("cannot get {id}: {e}"))
        .path
}

/// The shared instance of model `id`. The lock also keeps two tests from decoding on the same
/// model at once, which on a two-core machine only makes both slower.
pub fn llm(id: &str) -> MutexGuard<'static, Llm> {
    // Each model is loaded once and lives for the whole test process.
    static LOADED: OnceLock<Mutex<HashMap<String, &'static Mutex<Llm>>>> = OnceLock::new();
    let model: &'static Mutex<Llm> = LOADED
        .get_or_init(Default::default)
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .entry(id.to_owned())
        .or_insert_with(|| {
            configure_threads();
            let llm = Llm::load(&model_path(id), id, &LoadOptions::default())
                .unwrap_or_else(|e| panic!("{id} does not load: {e}"));
            Box::leak(Box::new(Mutex::new(llm)))
        });
    model.lock().unwrap_or_else(|e| e.into_inner())
}
