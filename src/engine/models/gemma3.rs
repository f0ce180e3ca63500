//! Gemma 3: embeddings scaled by sqrt(hidden), per-head Q/K norms, sandwich norms around both
//! sub-blocks, GELU (tanh) MLP, and interleaved local/global attention: local layers attend
//! within a sliding window (and their caches keep only it) with the local RoPE base
//! (`rope.freq_base_swa`, default 10k); global layers use the long-context base and the
//! file's RoPE scaling. The layer pattern is `attention.sliding_window_pattern` (a period, in
//! which the last layer is global, or one flag per layer), as llama.cpp reads it. llama.cpp's
//! converter already folds Gemma's `1 + w` norm scale into the stored weights, so the norms
//! are plain RMS norms here.

use super::load::{assemble, load_block, rope, BaseHyper, BlockParts, LoadConfig};
use super::rope::{Rope, RopeLayout};
use super::transformer::{Activation, Transformer};
use crate::engine::error::{EngineError, Result};
use crate::engine::gguf::GgufFile;
use candle_core::quantized::gguf_file::Value;

const LOCAL_ROPE_BASE: f32 = 10_000.0;
const DEFAULT_SLIDING_WINDOW_PATTERN: usize = 6;

pub fn load(gguf: &mut GgufFile, config: &LoadConfig) -> Result<Transformer> {
    let base = BaseHyper::read(gguf, "gemma3")?;
    let layers_n = base.info.layers;
    let window = gguf.usize_or("gemma3.attention.sliding_window", 0)?;
    let pattern_key = "gemma3.attention.sliding_window_pattern";
    let local: Vec<bool> = match gguf.get(pattern_key) {
        _ if window == 0 => vec![false; layers_n],
        Some(Value::Array(flags)) => {
            let flags: Option<Vec<bool>> = flags
                .iter()
                .map(|v| match v {
                    Value::Bool(b) => Some(*b),
                    _ => None,
                })
                .collect();
            match flags {
                Some(f) if f.len() == layers_n => f,
                _ => {
                    return Err(EngineError::Metadata {
                        path: gguf.path().to_owned(),
                        key: pattern_key.into(),
                        problem: format!("must be an integer or {layers_n} booleans"),
                    })
                }
            }
        }
        _ => {
            let n = gguf.usize_or(pattern_key, DEFAULT_SLIDING_WINDOW_PATTERN)?;
            (0..layers_n).map(|i| n == 0 || i % n < n - 1).collect()
        }
    };
    let local_base = gguf.f32_or(
        "gemma3.rope.freq_base_swa",
        gguf.f32_or("gemma3.rope.local_freq_base", LOCAL_ROPE_BASE)?,
    )?;
    let hd = base.info.head_dim;
    let global_rope = rope(gguf, "gemma3", hd, base.rope_base, RopeLayout::Halves)?;
    let local_rope = Rope::new(hd, local_base, RopeLayout::Halves);
    let parts = BlockParts {
        qk_norm: true,
        sandwich_norms: true,
        ..BlockParts::default()
    };
    let layers = (0..layers_n)
        .map(|i| {
            let (rope, w) = if local[i] {
                (1, Some(window))
            } else {
                (0, None)
            };
            load_block(gguf, i, &base, parts, rope, w, config)
        })
        .collect::<Result<Vec<_>>>()?;
    let scale = Some((base.info.hidden as f32).sqrt());
    assemble(
        gguf,
        base,
        layers,
        vec![global_rope, local_rope],
        Activation::GeluTanh,
        scale,
        config,
    )
}
