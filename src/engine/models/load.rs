//! Reading the hyper-parameters and block weights that the architectures share, under their
//! GGUF names (`<arch>.block_count`, `blk.N.attn_q.weight`, ...), with every shape checked
//! before it is used: a malformed file is an error naming the tensor, never a panic.

use super::rope::{Rope, RopeLayout};
use super::transformer::{Activation, GateUp, Hyper, Layer, Qkv, Transformer};
use super::ModelInfo;
use crate::engine::error::{EngineError, Result};
use crate::engine::gguf::GgufFile;
use crate::engine::kv_cache::KvPrecision;
use crate::engine::quant::{Format, Isa, Matrix};
use candle_core::Device;

/// The longest context we allow, whatever the model claims: no CPU workload here needs more,
/// and caches grow only with use.
pub const MAX_CONTEXT: usize = 32_768;

/// The widest embedding or MLP and the most attention heads a file may declare: far beyond
/// any model a CPU runs, small enough that no product of them overflows.
const MAX_WIDTH: usize = 1 << 20;
const MAX_HEADS: usize = 1 << 12;

/// How to load weights.
#[derive(Debug, Clone, Copy, Default)]
pub struct LoadConfig {
    /// Dequantize every weight to f32 and keep keys/values in f32: slow, but free of
    /// quantization noise; the reference for comparisons with other implementations.
    pub dequantize: bool,
}

impl LoadConfig {
    pub fn kv_precision(&self) -> KvPrecision {
        if self.dequantize {
            KvPrecision::F32
        } else {
            KvPrecision::F16
        }
    }
}

/// Hyper-parameters every architecture stores under `<arch>.*`.
pub struct BaseHyper {
    pub info: ModelInfo,
    pub rms_eps: f32,
    pub rope_base: f32,
    pub ffn: usize,
}

fn bad_meta(gguf: &GgufFile, key: &str, problem: String) -> EngineError {
    EngineError::Metadata {
        path: gguf.path().to_owned(),
        key: key.to_owned(),
        problem,
    }
}

impl BaseHyper {
    pub fn read(gguf: &GgufFile, arch: &str) -> Result<BaseHyper> {
        let key = |k: &str| format!("{arch}.{k}");
        let hidden = gguf.usize(&key("embedding_length"))?;
        let heads = gguf.usize(&key("attention.head_count"))?;
        if hidden == 0 || heads == 0 || hidden > MAX_WIDTH || heads > MAX_HEADS {
            return Err(bad_meta(
                gguf,
                &key("embedding_length"),
                format!(
                    "is {hidden} and attention.head_count {heads}: both must be positive, at \
                     most {MAX_WIDTH} and {MAX_HEADS}"
                ),
            ));
        }
        let kv_heads = gguf.usize_or(&key("attention.head_count_kv"), heads)?;
        let head_dim = gguf.usize_or(&key("attention.key_length"), hidden / heads)?;
        let value_dim = gguf.usize_or(&key("attention.value_length"), head_dim)?;
        let context = gguf.usize_or(&key("context_length"), 4096)?;
        let layers = gguf.usize(&key("block_count"))?;
        let name = gguf
            .string("general.name")
            .unwrap_or_else(|_| arch.to_owned());
        if kv_heads == 0 || heads % kv_heads != 0 {
            return Err(bad_meta(
                gguf,
                &key("attention.head_count_kv"),
                format!("({kv_heads}) must divide attention.head_count ({heads})"),
            ));
        }
        if head_dim == 0 || head_dim % 2 != 0 || head_dim > 1024 || value_dim != head_dim {
            return Err(bad_meta(
                gguf,
                &key("attention.key_length"),
                format!("is {head_dim} (value length {value_dim}): an even head size up to 1024, equal for keys and values, is needed"),
            ));
        }
        if layers == 0 || layers > 1024 {
            return Err(bad_meta(gguf, &key("block_count"), format!("is {layers}")));
        }
        if context == 0 {
            return Err(bad_meta(gguf, &key("context_length"), "is 0".into()));
        }
        let ffn = gguf.usize_or(&key("feed_forward_length"), 0)?;
        if ffn > MAX_WIDTH {
            return Err(bad_meta(
                gguf,
                &key("feed_forward_length"),
                format!("is {ffn}, more than {MAX_WIDTH}"),
            ));
        }
        Ok(BaseHyper {
            info: ModelInfo {
                architecture: arch.to_owned(),
                name,
                vocab_size: 0,
                context_length: context.min(MAX_CONTEXT),
                layers,
                hidden,
                heads,
                kv_heads,
                head_dim,
                weight_bytes: 0,
            },
            rms_eps: gguf.f32_or(&key("attention.layer_norm_rms_epsilon"), 1e-5)?,
            rope_base: gguf.f32_or(&key("rope.freq_base"), 10_000.0)?,
            ffn,
        })
    }
}

/// The RoPE of the model's full-attention layers, with Llama 3.1 frequency factors and linear
/// scaling applied; other scaling schemes are refused with a message.
pub fn rope(
    gguf: &mut GgufFile,
    arch: &str,
    dims: usize,
    base: f32,
    layout: RopeLayout,
) -> Result<Rope> {
    let mut rope = Rope::new(dims, base, layout);
    let scaling_key = format!("{arch}.rope.scaling.type");
    let scaling = gguf.string_opt(&scaling_key)?;
    let factor = gguf.f32_or(&format!("{arch}.rope.scaling.factor"), 1.0)?;
    match scaling.as_deref() {
        None | Some("none") => {}
        Some("linear") => {
            if !(factor.is_finite() && factor > 0.0) {
                return Err(bad_meta(gguf, &format!("{arch}.rope.scaling.factor"), format!("is {factor}")));
            }
            rope = rope.with_linear_scaling(factor);
        }
        Some(other) => {
            return Err(bad_meta(
                gguf,
                &scaling_key,
                format!("is `{other}`: only linear RoPE scaling (and Llama 3.1's rope_freqs.weight) is implemented; use a model without `{other}` scaling"),
            ))
        }
    }
    // Older files store linear scaling as rope.scale_linear.
    let linear = gguf.f32_or(&format!("{arch}.rope.scale_linear"), 1.0)?;
    if linear != 1.0 && scaling.is_none() {
        if !(linear.is_finite() && linear > 0.0) {
            return Err(bad_meta(
                gguf,
                &format!("{arch}.rope.scale_linear"),
                format!("is {linear}"),
            ));
        }
        rope = rope.with_linear_scaling(linear);
    }
    if gguf.has_tensor("rope_freqs.weight") {
        let factors = vector(gguf, "rope_freqs.weight", dims / 2)?;
        if factors.iter().any(|f| !(f.is_finite() && *f > 0.0)) {
            return Err(bad_tensor(
                gguf,
                "rope_freqs.weight",
                "holds a factor that is not a positive number".into(),
            ));
        }
        rope = rope.with_freq_factors(&factors);
    }
    Ok(rope)
}

fn bad_tensor(gguf: &GgufFile, name: &str, problem: String) -> EngineError {
    EngineError::Tensor {
        path: gguf.path().to_owned(),
        name: name.to_owned(),
        problem,
    }
}

/// A 1-D tensor of `len` values as f32 (norm weights, biases).
pub fn vector(gguf: &mut GgufFile, name: &str, len: usize) -> Result<Vec<f32>> {
    let dims = gguf.tensor_dims(name).unwrap_or_default();
    if dims.iter().product::<usize>() != len || dims.is_empty() {
        return Err(bad_tensor(
            gguf,
            name,
            format!("has shape {dims:?}, expected {len} values"),
        ));
    }
    let t = gguf.tensor(name)?;
    let v = t
        .dequantize(&Device::Cpu)
        .and_then(|t| t.flatten_all())
        .and_then(|t| t.to_vec1::<f32>())
        .map_err(|e| bad_tensor(gguf, name, format!("cannot be read: {e}")))?;
    Ok(v)
}

/// A 2-D weight `rows × cols` (GGUF stores it as `[cols, rows]`), repacked for our kernels;
/// formats without a kernel (and every format with `dequantize`) become f32.
pub fn matrix(
    gguf: &mut GgufFile,
    name: &str,
    rows: usize,
    cols: usize,
    config: &LoadConfig,
) -> Result<Matrix> {
    let dims = gguf
        .tensor_dims(name)
        .ok_or_else(|| bad_tensor(gguf, name, "is missing".into()))?;
    if dims != [rows, cols] {
        return Err(bad_tensor(
            gguf,
            name,
            format!("has shape {dims:?}, expected [{rows}, {cols}]"),
        ));
    }
    matrix_any(gguf, name, config)
}

/// A 2-D weight of whatever shape the file says (the embedding, whose row count is the
/// vocabulary).
pub fn matrix_any(gguf: &mut GgufFile, name: &str, config: &LoadConfig) -> Result<Matrix> {
    let dims = gguf
        .tensor_dims(name)
        .ok_or_else(|| bad_tensor(gguf, name, "is missing".into()))?;
    let (rows, cols) = match dims.as_slice() {
        &[r, c] if r > 0 && c > 0 => (r, c),
        _ => {
            return Err(bad_tensor(
                gguf,
                name,
                format!("has shape {dims:?}, expected a matrix"),
            ))
        }
    };
    let isa = Isa::detect();
    let t = gguf.tensor(name)?;
    let format = Format::from_ggml(t.dtype()).filter(|_| !config.dequantize);
    let m = match format {
        Some(format) => {
            let data = t
                .data()
                .map_err(|e| bad_tensor(gguf, name, format!("cannot be read: {e}")))?;
            Matrix::new(format, rows, cols, &data, isa)
        }
        None => {
            let values = t
                .dequantize(&Device::Cpu)
                .and_then(|t| t.flatten_all())
                .and_then(|t| t.to_vec1::<f32>())
                .map_err(|e| bad_tensor(gguf, name, format!("cannot be dequantized: {e}")))?;
            Matrix::from_f32(rows, cols, &values, isa)
        }
    };
    m.map_err(|e| bad_tensor(gguf, name, e.to_string()))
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
    base: &BaseHyper,
    parts: BlockParts,
    rope: usize,
    sliding_window: Option<usize>,
    config: &LoadConfig,
) -> Result<Layer> {
    let p = format!("blk.{i}");
    let info = &base.info;
    let (hidden, hd) = (info.hidden, info.head_dim);
    let (q_w, kv_w) = (info.heads * hd, info.kv_heads * hd);
    let ffn = match base.ffn {
        0 => gguf
            .tensor_dims(&format!("{p}.ffn_down.weight"))
            .and_then(|d| d.get(1).copied())
            .unwrap_or(0),
        n => n,
    };
    if ffn == 0 {
        return Err(bad_meta(
            gguf,
            &format!("{}.feed_forward_length", info.architecture),
            "is missing or 0".into(),
        ));
    }
    let with_bias = |g: &mut GgufFile, m: Matrix, name: &str, n: usize| -> Result<Matrix> {
        if !parts.qkv_bias {
            return Ok(m);
        }
        let b = vector(g, &format!("{p}.{name}.bias"), n)?;
        m.with_bias(b)
            .map_err(|e| bad_tensor(g, name, e.to_string()))
    };
    let qkv = if parts.fused_qkv {
        let m = matrix(
            gguf,
            &format!("{p}.attn_qkv.weight"),
            q_w + 2 * kv_w,
            hidden,
            config,
        )?;
        Qkv::Fused(with_bias(gguf, m, "attn_qkv", q_w + 2 * kv_w)?)
    } else {
        let q = matrix(gguf, &format!("{p}.attn_q.weight"), q_w, hidden, config)?;
        let k = matrix(gguf, &format!("{p}.attn_k.weight"), kv_w, hidden, config)?;
        let v = matrix(gguf, &format!("{p}.attn_v.weight"), kv_w, hidden, config)?;
        Qkv::Split {
            q: with_bias(gguf, q, "attn_q", q_w)?,
            k: with_bias(gguf, k, "attn_k", kv_w)?,
            v: with_bias(gguf, v, "attn_v", kv_w)?,
        }
    };
    let norm = |g: &mut GgufFile, name: &str, n: usize| vector(g, &format!("{p}.{name}.weight"), n);
    let gate_up = if parts.fused_gate_up {
        GateUp::Fused(matrix(
            gguf,
            &format!("{p}.ffn_up.weight"),
            2 * ffn,
            hidden,
            config,
        )?)
    } else {
        GateUp::Split {
            gate: matrix(gguf, &format!("{p}.ffn_gate.weight"), ffn, hidden, config)?,
            up: matrix(gguf, &format!("{p}.ffn_up.weight"), ffn, hidden, config)?,
        }
    };
    Ok(Layer {
        attn_norm: norm(gguf, "attn_norm", hidden)?,
        qkv,
        q_norm: parts
            .qk_norm
            .then(|| norm(gguf, "attn_q_norm", hd))
            .transpose()?,
        k_norm: parts
            .qk_norm
            .then(|| norm(gguf, "attn_k_norm", hd))
            .transpose()?,
        attn_output: matrix(
            gguf,
            &format!("{p}.attn_output.weight"),
            hidden,
            q_w,
            config,
        )?,
        post_attn_norm: parts
            .sandwich_norms
            .then(|| norm(gguf, "post_attention_norm", hidden))
            .transpose()?,
        ffn_norm: norm(gguf, "ffn_norm", hidden)?,
        gate_up,
        ffn_down: matrix(gguf, &format!("{p}.ffn_down.weight"), hidden, ffn, config)?,
        post_ffn_norm: parts
            .sandwich_norms
            .then(|| norm(gguf, "post_ffw_norm", hidden))
            .transpose()?,
        ffn,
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
    ropes: Vec<Rope>,
    activation: Activation,
    embedding_scale: Option<f32>,
    config: &LoadConfig,
) -> Result<Transformer> {
    let hidden = base.info.hidden;
    let output_norm = vector(gguf, "output_norm.weight", hidden)?;
    let embedding = matrix_any(gguf, "token_embd.weight", config)?;
    if embedding.cols() != hidden {
        return Err(bad_tensor(
            gguf,
            "token_embd.weight",
            format!(
                "has rows of {} values, expected the embedding width {hidden}",
                embedding.cols()
            ),
        ));
    }
    let output = if gguf.has_tensor("output.weight") {
        let m = matrix_any(gguf, "output.weight", config)?;
        if m.cols() != hidden {
            return Err(bad_tensor(
                gguf,
                "output.weight",
                format!("has rows of {} values, expected {hidden}", m.cols()),
            ));
        }
        Some(m)
    } else {
        None
    };
    let softcap = gguf.f32_or(
        &format!("{}.final_logit_softcapping", base.info.architecture),
        0.0,
    )?;
    let hyper = Hyper {
        attention_scale: 1.0 / (base.info.head_dim as f32).sqrt(),
        rms_eps: base.rms_eps,
        info: base.info,
        activation,
        embedding_scale,
        final_logit_softcap: (softcap > 0.0).then_some(softcap),
    };
    Transformer::new(
        hyper,
        embedding,
        output,
        layers,
        ropes,
        output_norm,
        config.kv_precision(),
    )
    .map_err(|e| match e {
        EngineError::Options(reason) => EngineError::BadGguf {
            path: gguf.path().to_owned(),
            reason,
        },
        e => e,
    })
}

/// A model whose layers all share one RoPE, attend to the whole context and use SiLU
/// (Llama, Qwen, Phi-3): every block loaded with `parts`, then [`assemble`].
pub fn assemble_uniform(
    gguf: &mut GgufFile,
    base: BaseHyper,
    parts: BlockParts,
    rope: Rope,
    config: &LoadConfig,
) -> Result<Transformer> {
    let layers = (0..base.info.layers)
        .map(|i| load_block(gguf, i, &base, parts, 0, None, config))
        .collect::<Result<Vec<_>>>()?;
    assemble(
        gguf,
        base,
        layers,
        vec![rope],
        Activation::Silu,
        None,
        config,
    )
}
