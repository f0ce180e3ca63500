//! Decoder-only language models loaded from GGUF.
//!
//! Every supported architecture is the same pre-norm transformer with a few switches (fused or
//! split projections, biases, per-head Q/K norms, Gemma's sandwich norms, RoPE layout, MLP
//! activation, sliding-window layers). [`transformer`] holds that one forward pass, written on
//! candle-core ops; each architecture file reads its hyper-parameters from the GGUF metadata and
//! names its weights, and nothing else. The caller owns the [`KvCache`], so one model serves
//! any number of sequences and prefixes can be reused.

mod gemma3;
mod llama;
mod load;
mod phi3;
mod qwen;
pub mod transformer;

use super::error::{EngineError, Result};
use super::gguf::GgufFile;
use super::kv_cache::KvCache;
use candle_core::Tensor;

/// Architectures (`general.architecture`) this engine can run.
pub const SUPPORTED_ARCHITECTURES: &[&str] =
    &["llama", "mistral", "qwen2", "qwen3", "gemma3", "phi3"];

/// What callers need to know about a loaded model.
#[derive(Debug, Clone)]
pub struct ModelInfo {
    pub architecture: String,
    pub name: String,
    pub vocab_size: usize,
    pub context_length: usize,
    pub layers: usize,
    pub hidden: usize,
    pub heads: usize,
    pub kv_heads: usize,
    pub head_dim: usize,
}

/// One sequence in a forward pass: new tokens to run after what its cache already holds.
pub struct SeqInput<'a> {
    pub tokens: &'a [u32],
    pub cache: &'a mut KvCache,
}

/// A causal language model.
pub trait CausalLm: Send + Sync {
    fn info(&self) -> &ModelInfo;

    /// An empty cache sized for this model.
    fn new_cache(&self) -> KvCache {
        let i = self.info();
        KvCache::new(i.layers, i.kv_heads, i.head_dim, i.context_length)
    }

    /// Runs each sequence's new tokens on top of its cache (in one batched pass: the weight
    /// matrices are read once for all rows), appends their keys/values to the caches and
    /// returns the logits of each sequence's last token, shape `(sequences, vocab)`.
    fn forward(&self, batch: &mut [SeqInput<'_>]) -> Result<Tensor>;
}

/// Loads the model in `gguf`, dispatching on `general.architecture`.
pub fn load(gguf: &mut GgufFile) -> Result<Box<dyn CausalLm>> {
    let arch = gguf.architecture()?;
    let model = match arch.as_str() {
        "llama" | "mistral" => llama::load(gguf, &arch)?,
        "qwen2" => qwen::load_qwen2(gguf)?,
        "qwen3" => qwen::load_qwen3(gguf)?,
        "gemma3" => gemma3::load(gguf)?,
        "phi3" => phi3::load(gguf)?,
        _ => {
            return Err(EngineError::UnsupportedArchitecture {
                path: gguf.path().to_owned(),
                architecture: arch,
                supported: SUPPORTED_ARCHITECTURES.to_vec(),
            })
        }
    };
    Ok(Box::new(model))
}
