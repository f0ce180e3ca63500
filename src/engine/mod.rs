//! A general offline LLM runtime on candle: GGUF models, tokenizers rebuilt from GGUF metadata,
//! chat templates, sampling, caller-owned KV caches, constrained decoding and sentence
//! embeddings.
//!
//! **Architecture invariant:** nothing here knows about scene graphs, action sequences or any
//! other domain notion. Domain code talks to the engine through [`TextGenerator`] (messages and
//! options in, text and statistics out, optionally under a JSON Schema) and the embedder trait.
//!
//! Reading order: [`gguf`] (file header) → [`tokenizer`] → [`chat`] → [`models`] (one forward
//! pass for all architectures, in `models/transformer.rs`) → [`kv_cache`] → [`sampler`] →
//! [`batch`] (the decode loop: a session of sequences stepped one forward pass at a time) →
//! [`llm`] (the model with its tokenizer and template, prefix reuse, generation on a session).

pub mod batch;
pub mod bench;
pub mod chat;
pub mod constraint;
pub mod error;
pub mod gguf;
pub mod json;
pub mod kv_cache;
pub mod llm;
pub mod models;
pub mod quant;
pub mod sampler;
pub mod threads;
pub mod tokenizer;

pub use chat::{Message, Role};
pub use error::EngineError;
pub use llm::{
    GenerateOptions, GenerateRequest, Generation, GenerationStats, Llm, Prompt, StopReason,
    TextGenerator,
};
pub use sampler::SamplingOptions;

/// Sets the number of CPU threads the engine uses: the forward pass's thread team (see
/// [`threads`]) and rayon's global pool (vector search and other parallel helpers). Takes
/// effect for work started afterwards; it changes no environment variable, so it is safe to
/// call while other threads run.
pub fn configure_threads(threads: usize) {
    let threads = threads.max(1);
    self::threads::set_threads(threads);
    // A second call (e.g. from tests) finds rayon's pool already built; that is fine.
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global();
}

/// Which SIMD extensions this binary was compiled for and which the CPU offers; the kernels
/// are only fast if the former includes AVX2 and FMA.
pub fn simd_report() -> String {
    let compiled = [
        ("avx2", cfg!(target_feature = "avx2")),
        ("fma", cfg!(target_feature = "fma")),
        ("f16c", cfg!(target_feature = "f16c")),
        ("avx512f", cfg!(target_feature = "avx512f")),
    ];
    let compiled: Vec<&str> = compiled
        .iter()
        .filter(|(_, on)| *on)
        .map(|(n, _)| *n)
        .collect();
    #[cfg(target_arch = "x86_64")]
    let cpu: Vec<&str> = [
        ("avx2", std::arch::is_x86_feature_detected!("avx2")),
        ("fma", std::arch::is_x86_feature_detected!("fma")),
        ("avx512f", std::arch::is_x86_feature_detected!("avx512f")),
        (
            "avx512vnni",
            std::arch::is_x86_feature_detected!("avx512vnni"),
        ),
    ]
    .iter()
    .filter(|(_, on)| *on)
    .map(|(n, _)| *n)
    .collect();
    #[cfg(not(target_arch = "x86_64"))]
    let cpu: Vec<&str> = Vec::new();
    format!(
        "kernels: {}; compiled for: {}; cpu has: {}",
        quant::Isa::detect().name(),
        if compiled.is_empty() {
            "no SIMD extensions".to_string()
        } else {
            compiled.join(" ")
        },
        cpu.join(" ")
    )
}
pub mod embed;
