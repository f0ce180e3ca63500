//! Qwen 2 (biases on Q/K/V) and Qwen 3 (per-head Q/K RMS norms, no biases): otherwise the
//! Llama block with NeoX RoPE.

use super::load::{assemble, load_block, BaseHyper, BlockParts};
use super::transformer::{Activation, Rope, RopeLayout, Transformer};
use crate::engine::error::Result;
use crate::engine::gguf::GgufFile;
use std::sync::Arc;

pub fn load_qwen2(gguf: &mut GgufFile) -> Result<Transformer> {
    load(
        gguf,
        "qwen2",
        BlockParts {
            qkv_bias: true,
            ..BlockParts::default()
        },
    )
}

pub fn load_qwen3(gguf: &mut GgufFile) -> Result<Transformer> {
    load(
        gguf,
        "qwen3",
        BlockParts {
            qk_norm: true,
            ..BlockParts::default()
        },
    )
}

fn load(gguf: &mut GgufFile, arch: &str, parts: BlockParts) -> Result<Transformer> {
    let base = BaseHyper::read(gguf, arch)?;
    let rope = Arc::new(Rope::new(
        base.info.head_dim,
        base.rope_base,
        base.info.context_length,
        RopeLayout::Halves,
    )?);
    let layers = (0..base.info.layers)
        .map(|i| load_block(gguf, i, parts, base.rms_eps, rope.clone(), None))
        .collect::<Result<Vec<_>>>()?;
    assemble(gguf, base, layers, Activation::Silu, None)
}
