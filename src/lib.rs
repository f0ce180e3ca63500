//! retask: transfer household action sequences between heterogeneous spaces with local
//! open-weight models.
//!
//! The crate is a library with a thin binary (`src/main.rs`). Modules, in the order data flows:
//!
//! - [`store`]: the model manifest and the on-disk model store (pull, verify, resolve).
//! - [`backend`]: a model spec (manifest id or local file) made into a loaded model.
//! - [`engine`]: a general offline LLM runtime: GGUF models, tokenizers, chat templates,
//!   sampling, KV caches, constrained decoding, sentence embeddings. It knows nothing about
//!   scene graphs or action sequences.
//! - [`index`]: vector stores over `usearch`: build, save/load, top-k. Also domain-free.
//! - [`retrieval`]: the paper's goal-step and spatial databases (f_gs, f_s) over [`index`].
//! - [`bench`]: `retask bench`: models × thread counts in child processes, beside llama.cpp.
//! - [`data`]: the Goalstep-Spatial dataset: records, scene graphs, lexicon, evaluation pairs.
//! - [`remote`]: OpenAI-compatible HTTP backends (`openai:NAME`) behind the same traits.
//! - [`serve`]: the engine behind an OpenAI-compatible HTTP server (`retask serve`).
//! - [`transfer`]: the transfer pipeline from S, G and G_t to the target sequence S_t.
//! - [`eval`]: the paper's benchmark: every variant on the evaluation pairs, judged by rule
//!   (and optionally by a judge model), tables, figure, resumable runs.
//! - [`report`]: self-contained HTML pages of an evaluation run or of one transfer.
//! - [`json_input`]: JSON that people write, parsed so that errors name the value at fault.
//!
//! See `ARCHITECTURE.md` for the code map and the invariants.

pub mod backend;
pub mod bench;
pub mod data;
pub mod engine;
pub mod eval;
pub mod index;
pub mod json_input;
pub mod remote;
pub mod report;
pub mod retrieval;
pub mod serve;
pub mod store;
pub mod transfer;
