//! Llama family (Llama 2/3, Mistral, SmolLM): RMS norm, split Q/K/V, SwiGLU MLP, and the
//! interleaved RoPE layout (llama.cpp's converter permutes Q/K rows to make it so).

use super::load::{assemble, load_block, BaseHyper, BlockParts};
use super::transformer::{Activation, Rope, RopeLayout, Transformer};
use crate::engine::error::Result;
use crate::engine::gguf::GgufFile;
use std::sync::Arc;

pub fn load(gguf: &mut GgufFile, arch: &str) -> Result<Transformer> {
    let base = BaseHyper::read(gguf, arch)?;
    let head_dim = gguf.usize_or(&format!("{arch}.rope.dimension_count"), base.info.head_dim)?;
    let rope = Arc::new(Rope::new(
        head_dim,
        base.rope_base,
        base.info.context_length,
        RopeLayout::Interleaved,
    )?);
    let layers = (0..base.info.layers)
        .map(|i| {
            load_block(
                gguf,
                i,
                BlockParts::default(),
                base.rms_eps,
                rope.clone(),
                None,
            )
        })
        .collect::<Result<Vec<_>>>()?;
    assemble(gguf, base, layers, Activation::Silu, None)
}
