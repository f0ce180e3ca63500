//! Phi-3: fused Q/K/V and fused gate/up matrices, NeoX RoPE. Long-context (LongRoPE) variants
//! need per-dimension frequency factors, which are not implemented: they are refused.

use super::load::{assemble, load_block, BaseHyper, BlockParts};
use super::transformer::{Activation, Rope, RopeLayout, Transformer};
use crate::engine::error::{EngineError, Result};
use crate::engine::gguf::GgufFile;
use std::sync::Arc;

pub fn load(gguf: &mut GgufFile) -> Result<Transformer> {
    if gguf.has_tensor("rope_factors_long.weight") {
        return Err(EngineError::Metadata {
            path: gguf.path().to_owned(),
            key: "rope_factors_long.weight".into(),
            problem: "is present: LongRoPE (128k-context Phi-3) is not supported; use a 4k-context Phi-3 model".into(),
        });
    }
    let base = BaseHyper::read(gguf, "phi3")?;
    let rot = gguf.usize_or("phi3.rope.dimension_count", base.info.head_dim)?;
    if rot != base.info.head_dim {
        return Err(EngineError::Metadata {
            path: gguf.path().to_owned(),
            key: "phi3.rope.dimension_count".into(),
            problem: format!(
                "is {rot}; partial rotary embeddings (head dim {}) are not supported",
                base.info.head_dim
            ),
        });
    }
    let rope = Arc::new(Rope::new(
        rot,
        base.rope_base,
        base.info.context_length,
        RopeLayout::Halves,
    )?);
    let parts = BlockParts {
        fused_qkv: true,
        fused_gate_up: true,
        ..BlockParts::default()
    };
    let layers = (0..base.info.layers)
        .map(|i| load_block(gguf, i, parts, base.rms_eps, rope.clone(), None))
        .collect::<Result<Vec<_>>>()?;
    assemble(gguf, base, layers, Activation::Silu, None)
}
