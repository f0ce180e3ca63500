//! Gemma 3: embeddings scaled by sqrt(hidden), per-head Q/K norms, sandwich norms around both
//! sub-blocks, GELU (tanh) MLP, and interleaved local/global attention: five of every six
//! layers attend within a sliding window and use the local RoPE base (10k), every sixth is
//! global with the long-context base. llama.cpp's converter already folds Gemma's `1 + w`
//! norm scale into the stored weights, so the norms are plain RMS norms here.

use super::load::{assemble, load_block, BaseHyper, BlockParts};
use super::transformer::{Activation, Rope, RopeLayout, Transformer};
use crate::engine::error::Result;
use crate::engine::gguf::GgufFile;
use std::sync::Arc;

const LOCAL_ROPE_BASE: f32 = 10_000.0;
const DEFAULT_SLIDING_WINDOW_PATTERN: usize = 6;

pub fn load(gguf: &mut GgufFile) -> Result<Transformer> {
    let base = BaseHyper::read(gguf, "gemma3")?;
    let window = gguf.usize_or("gemma3.attention.sliding_window", 512)?;
    let pattern = gguf.usize_or(
        "gemma3.attention.sliding_window_pattern",
        DEFAULT_SLIDING_WINDOW_PATTERN,
    )?;
    let local_base = gguf.f32_or("gemma3.rope.local_freq_base", LOCAL_ROPE_BASE)?;
    let ctx = base.info.context_length;
    let hd = base.info.head_dim;
    let global_rope = Arc::new(Rope::new(hd, base.rope_base, ctx, RopeLayout::Halves)?);
    let local_rope = Arc::new(Rope::new(hd, local_base, ctx, RopeLayout::Halves)?);
    let parts = BlockParts {
        qk_norm: true,
        sandwich_norms: true,
        ..BlockParts::default()
    };
    let layers = (0..base.info.layers)
        .map(|i| {
            let global = (i + 1) % pattern.max(1) == 0;
            let (rope, w) = if global {
                (global_rope.clone(), None)
            } else {
                (local_rope.clone(), Some(window))
            };
            load_block(gguf, i, parts, base.rms_eps, rope, w)
        })
        .collect::<Result<Vec<_>>>()?;
    let scale = Some((base.info.hidden as f32).sqrt());
    assemble(gguf, base, layers, Activation::GeluTanh, scale)
}
