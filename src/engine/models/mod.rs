//! Decoder-only language models loaded from GGUF.
//!
//! Every supported architecture is the same pre-norm transformer with a few switches (fused or
//! split projections, biases, per-head Q/K norms, Gemma's sandwich norms, RoPE layout and
//! scaling, MLP activation, sliding-window layers). [`transformer`] holds that one forward
//! pass, on our own kernels and thread team; each architecture file reads its
//! hyper-parameters from the GGUF metadata and names its weights, and nothing else. The caller
//! owns the [`KvCache`], so one model serves any number of sequences and prefixes can be
//! reused.

mod gemma3;
mod head_ops;
mod llama;
mod load;
mod phi3;
mod qwen;
mod rope;
pub mod transformer;

pub use load::LoadConfig;
pub use rope::{Rope, RopeLayout};

use super::error::{EngineError, Result};
use super::gguf::GgufFile;
use super::kv_cache::KvCache;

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
    /// Bytes of weights one decode step reads (every matrix once, embedding row excluded).
    pub weight_bytes: usize,
}

/// One sequence in a forward pass: new tokens to run after what its cache already holds.
pub struct SeqInput<'a> {
    pub tokens: &'a [u32],
    pub cache: &'a mut KvCache,
    /// Whether to compute the logits of the last new token (a prompt fed in chunks needs
    /// them only after its last chunk).
    pub logits: bool,
    /// The only tokens whose logits are needed (ascending ids: those a grammar allows next),
    /// or `None` for all. The model may then leave the others at `-inf`; it computes the
    /// wanted ones exactly as it would in a full row.
    pub wanted: Option<&'a [u32]>,
}

impl<'a> SeqInput<'a> {
    /// New tokens whose last position's logits are wanted.
    pub fn new(tokens: &'a [u32], cache: &'a mut KvCache) -> SeqInput<'a> {
        SeqInput {
            tokens,
            cache,
            logits: true,
            wanted: None,
        }
    }
}

/// Logits of the sequences of a forward pass that asked for them, in batch order; reused
/// between passes so a decode step allocates nothing.
#[derive(Debug, Default, Clone)]
pub struct Logits {
    rows: usize,
    vocab: usize,
    data: Vec<f32>,
}

impl Logits {
    pub(crate) fn resize(&mut self, rows: usize, vocab: usize) {
        self.rows = rows;
        self.vocab = vocab;
        if self.data.len() < rows * vocab {
            self.data.resize(rows * vocab, 0.0);
        }
    }

    pub(crate) fn as_mut_ptr(&mut self) -> *mut f32 {
        self.data.as_mut_ptr()
    }

    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn vocab(&self) -> usize {
        self.vocab
    }

    /// The logits of the `i`-th sequence that asked for them (`None` past the last).
    pub fn row(&self, i: usize) -> Option<&[f32]> {
        (i < self.rows).then(|| &self.data[i * self.vocab..(i + 1) * self.vocab])
    }

    pub fn row_mut(&mut self, i: usize) -> Option<&mut [f32]> {
        (i < self.rows).then(|| &mut self.data[i * self.vocab..(i + 1) * self.vocab])
    }

    pub fn to_vec2(&self) -> Vec<Vec<f32>> {
        self.data[..self.rows * self.vocab]
            .chunks(self.vocab.max(1))
            .map(<[f32]>::to_vec)
            .collect()
    }
}

/// A causal language model.
pub trait CausalLm: Send + Sync {
    fn info(&self) -> &ModelInfo;

    /// An empty cache laid out for this model.
    fn new_cache(&self) -> KvCache;

    /// Runs each sequence's new tokens on top of its cache in one batched pass (the weight
    /// matrices are read once for all rows), appends their keys/values to the caches and
    /// writes the logits of the last new token of each sequence with `logits: true` into
    /// `logits` (one row each, in batch order).
    fn forward(&self, batch: &mut [SeqInput<'_>], logits: &mut Logits) -> Result<()>;

    /// The logits of the last token of `tokens` run on top of `cache` (tests, examples).
    fn forward_one(&self, tokens: &[u32], cache: &mut KvCache) -> Result<Vec<f32>> {
        let mut logits = Logits::default();
        self.forward(&mut [SeqInput::new(tokens, cache)], &mut logits)?;
        logits
            .row(0)
            .map(<[f32]>::to_vec)
            .ok_or_else(|| EngineError::Options("the forward pass returned no logits".into()))
    }
}

/// Loads the model in `gguf`, dispatching on `general.architecture`.
pub fn load(gguf: &mut GgufFile, config: &LoadConfig) -> Result<Box<dyn CausalLm>> {
    let arch = gguf.architecture()?;
    let model = match arch.as_str() {
        "llama" | "mistral" => llama::load(gguf, &arch, config)?,
        "qwen2" => qwen::load_qwen2(gguf, config)?,
        "qwen3" => qwen::load_qwen3(gguf, config)?,
        "gemma3" => gemma3::load(gguf, config)?,
        "phi3" => phi3::load(gguf, config)?,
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
