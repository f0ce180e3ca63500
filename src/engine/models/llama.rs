//! Llama family (Llama 2/3, Mistral, SmolLM): RMS norm, split Q/K/V, SwiGLU MLP, and the
//! interleaved RoPE layout (llama.cpp's converter permutes Q/K rows to make it so).

use super::load::{load_block, BaseHyper, BlockParts};
use super::transformer::{Activation, Hyper, RmsNorm, Rope, RopeLayout, Transformer};
use crate::engine::error::Result;
use crate::engine::gguf::GgufFile;
use std::sync::Arc;

pub fn load(gguf: &mut GgufFile, arch: &str) -> Result<Transformer> {
    let base = BaseHyper::read(gguf, arch)?;
    let head_dim = gguf.usize_or(&format!("{arch}.rope.dimension_count"), base.info.head_dim)?;
    let rope = Arc::new(Rope::new(head_dim, base.rope_base, base.info.context_length, RopeLayout::Interleaved)?);
    let layers = (0..base.info.layers)
        .map(|i| load_block(gguf, i, BlockParts::default(), base.rms_eps, rope.clone(), None))
        .collect::<Result<Vec<_>>>()?;
    let output_norm = RmsNorm::load(gguf, "output_norm.weight", base.rms_eps)?;
    let hyper = Hyper {
        attention_scale: 1.0 / (base.info.head_dim as f32).sqrt(),
        info: base.info,
        activation: Activation::Silu,
        embedding_scale: None,
    };
    Transformer::new(gguf, hyper, layers, output_norm)
}
