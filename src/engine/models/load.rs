//! Reading the hyper-parameters and block weights that the architectures share, under their
//! GGUF names (`<arch>.block_count`, `blk.N.attn_q.weight`, ...).

use super::transformer::{
    Activation, GateUpProjection, Hyper, Layer, Linear, QkvProjection, RmsNorm, Rope, Transformer,
};
use super::ModelInfo;
use crate::engine::error::Result;
use crate::engine::gguf::GgufFile;
use std::sync::Arc;

/// The longest context we precompute RoPE tables for, whatever the model claims: beyond it the
/// tables alone would take hundreds of MB, and no CPU workload here needs more.
pub const MAX_CONTEXT: usize = 32_768;

/// Hyper-parameters every architecture stores under `<arch>.*`.
pub struct BaseHyper {
    pub info: ModelInfo,
    pub rms_eps: f32,
    pub rope_base: f32,
}

impl BaseHyper {
    pub fn read(gguf: &GgufFile, arch: &str) -> Result<BaseHyper> {
        let key = |k: &str| format!("{arch}.{k}");
        let hidden = gguf.usize(&key("embedding_length"))?;
        let heads = gguf.usize(&key("attention.head_count"))?;
        let kv_heads = gguf.usize_or(&key("attention.head_count_kv"), heads)?;
        let head_dim = gguf.usize_or(&key("attention.key_length"), hidden / heads.max(1))?;
        let context = gguf.usize_or(&key("context_length"), 4096)?;
        let name = gguf
            .string("general.name")
            .unwrap_or_else(|_| arch.to_owned());
        if heads == 0 || kv_heads == 0 || heads % kv_heads != 0 {
            return Err(crate::engine::error::EngineError::Metadata {
                path: gguf.path().to_owned(),
                key: key("attention.head_count_kv"),
                problem: format!("({kv_heads}) must divide attention.head_count ({heads})"),
            });
        }
        Ok(BaseHyper {
            info: ModelInfo {
                architecture: arch.to_owned(),
                name,
                vocab_size: 0,
                context_length: context.min(MAX_CONTEXT),
                layers: gguf.usize(&key("block_count"))?,
                hidden,
                heads,
                kv_heads,
                head_dim,
            },
            rms_eps: gguf.f32_or(&key("attention.layer_norm_rms_epsilon"), 1e-5)?,
            rope_base: gguf.f32_or(&key("rope.freq_base"), 10_000.0)?,
        })
    }
}

/// Which optional parts a block has.
#[derive(Clone, Copy, Default)]
pub struct BlockParts {
    pub fused_qkv: bool,
    pub qkv_bias: bool,
    pub qk_norm: bool,
    pub sandwich_norms: bool,
    pub fused_gate_up: bool,
}

/// Loads block `i` under the standard llama.cpp tensor names.
pub fn load_block(
    gguf: &mut GgufFile,
    i: usize,
    parts: BlockParts,
    rms_eps: f32,
    rope: Arc<Rope>,
    sliding_window: Option<usize>,
) -> Result<Layer> {
    let p = format!("blk.{i}");
    let linear = |g: &mut GgufFile, name: &str| {
        if parts.qkv_bias {
            Linear::load_with_bias(g, &format!("{p}.{name}"))
        } else {
            Linear::load(g, &format!("{p}.{name}"))
        }
    };
    let qkv = if parts.fused_qkv {
        QkvProjection::Fused(linear(gguf, "attn_qkv")?)
    } else {
        QkvProjection::Split {
            q: linear(gguf, "attn_q")?,
            k: linear(gguf, "attn_k")?,
            v: linear(gguf, "attn_v")?,
        }
    };
    let norm =
        |g: &mut GgufFile, name: &str| RmsNorm::load(g, &format!("{p}.{name}.weight"), rms_eps);
    let gate_up = if parts.fused_gate_up {
        GateUpProjection::Fused(Linear::load(gguf, &format!("{p}.ffn_up"))?)
    } else {
        GateUpProjection::Split {
            gate: Linear::load(gguf, &format!("{p}.ffn_gate"))?,
            up: Linear::load(gguf, &format!("{p}.ffn_up"))?,
        }
    };
    Ok(Layer {
        attn_norm: norm(gguf, "attn_norm")?,
        qkv,
        q_norm: parts
            .qk_norm
            .then(|| norm(gguf, "attn_q_norm"))
            .transpose()?,
        k_norm: parts
            .qk_norm
            .then(|| norm(gguf, "attn_k_norm"))
            .transpose()?,
        attn_output: Linear::load(gguf, &format!("{p}.attn_output"))?,
        post_attn_norm: parts
            .sandwich_norms
            .then(|| norm(gguf, "post_attention_norm"))
            .transpose()?,
        ffn_norm: norm(gguf, "ffn_norm")?,
        gate_up,
        ffn_down: Linear::load(gguf, &format!("{p}.ffn_down"))?,
        post_ffn_norm: parts
            .sandwich_norms
            .then(|| norm(gguf, "post_ffw_norm"))
            .transpose()?,
        sliding_window,
        rope,
    })
}

/// What every architecture ends with: the final norm, the embedding and output head, and the
/// hyper-parameters (attention scaled by 1/sqrt(head_dim)).
pub fn assemble(
    gguf: &mut GgufFile,
    base: BaseHyper,
    layers: Vec<Layer>,
    activation: Activation,
    embedding_scale: Option<f32>,
) -> Result<Transformer> {
    let output_norm = RmsNorm::load(gguf, "output_norm.weight", base.rms_eps)?;
    let hyper = Hyper {
        attention_scale: 1.0 / (base.info.head_dim as f32).sqrt(),
        info: base.info,
        activation,
        embedding_scale,
    };
    Transformer::new(gguf, hyper, layers, output_norm)
}
