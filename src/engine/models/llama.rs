//! Llama family (Llama 2/3/3.1, Mistral, SmolLM): RMS norm, split Q/K/V, SwiGLU MLP, and the
//! interleaved RoPE layout (llama.cpp's converter permutes Q/K rows to make it so), with Llama
//! 3.1's RoPE frequency factors when the file has them.

use super::load::{assemble_uniform, rope, BaseHyper, BlockParts, LoadConfig};
use super::rope::RopeLayout;
use super::transformer::Transformer;
use crate::engine::error::Result;
use crate::engine::gguf::GgufFile;

pub fn load(gguf: &mut GgufFile, arch: &str, config: &LoadConfig) -> Result<Transformer> {
    let base = BaseHyper::read(gguf, arch)?;
    let dims = gguf.usize_or(&format!("{arch}.rope.dimension_count"), base.info.head_dim)?;
    let rope = rope(
        gguf,
        arch,
        dims.min(base.info.head_dim),
        base.rope_base,
        RopeLayout::Interleaved,
    )?;
    assemble_uniform(gguf, base, BlockParts::default(), rope, config)
}
