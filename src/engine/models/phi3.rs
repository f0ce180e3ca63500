//! Phi-3: fused Q/K/V and fused gate/up matrices, NeoX RoPE (partial rotary dimensions as the
//! file says). Long-context (LongRoPE) variants need per-dimension frequency factors chosen
//! by position, which are not implemented: they are refused.

use super::load::{assemble_uniform, rope, BaseHyper, BlockParts, LoadConfig};
use super::rope::RopeLayout;
use super::transformer::Transformer;
use crate::engine::error::{EngineError, Result};
use crate::engine::gguf::GgufFile;

pub fn load(gguf: &mut GgufFile, config: &LoadConfig) -> Result<Transformer> {
    if gguf.has_tensor("rope_factors_long.weight") {
        return Err(EngineError::Metadata {
            path: gguf.path().to_owned(),
            key: "rope_factors_long.weight".into(),
            problem: "is present: LongRoPE (128k-context Phi-3) is not supported; use a 4k-context Phi-3 model".into(),
        });
    }
    let base = BaseHyper::read(gguf, "phi3")?;
    let dims = gguf.usize_or("phi3.rope.dimension_count", base.info.head_dim)?;
    let rope = rope(
        gguf,
        "phi3",
        dims.min(base.info.head_dim),
        base.rope_base,
        RopeLayout::Halves,
    )?;
    let parts = BlockParts {
        fused_qkv: true,
        fused_gate_up: true,
        ..BlockParts::default()
    };
    assemble_uniform(gguf, base, parts, rope, config)
}
