//! Qwen 2 (biases on Q/K/V) and Qwen 3 (per-head Q/K RMS norms, no biases): otherwise the
//! Llama block with NeoX RoPE.

use super::load::{assemble_uniform, rope, BaseHyper, BlockParts, LoadConfig};
use super::rope::RopeLayout;
use super::transformer::Transformer;
use crate::engine::error::Result;
use crate::engine::gguf::GgufFile;

pub fn load_qwen2(gguf: &mut GgufFile, config: &LoadConfig) -> Result<Transformer> {
    let parts = BlockParts {
        qkv_bias: true,
        ..BlockParts::default()
    };
    load(gguf, "qwen2", parts, config)
}

pub fn load_qwen3(gguf: &mut GgufFile, config: &LoadConfig) -> Result<Transformer> {
    let parts = BlockParts {
        qk_norm: true,
        ..BlockParts::default()
    };
    load(gguf, "qwen3", parts, config)
}

fn load(
    gguf: &mut GgufFile,
    arch: &str,
    parts: BlockParts,
    config: &LoadConfig,
) -> Result<Transformer> {
    let base = BaseHyper::read(gguf, arch)?;
    let dims = gguf.usize_or(&format!("{arch}.rope.dimension_count"), base.info.head_dim)?;
    let rope = rope(
        gguf,
        arch,
        dims.min(base.info.head_dim),
        base.rope_base,
        RopeLayout::Halves,
    )?;
    assemble_uniform(gguf, base, parts, rope, config)
}
