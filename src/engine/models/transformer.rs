//! The one forward pass all supported architectures share: a pre-norm decoder-only
//! transformer with grouped-query attention and a gated MLP.
//!
//! Data flows top to bottom: token embedding, then per layer attention (norm, Q/K/V projection,
//! optional per-head Q/K norm, RoPE, cache append, masked softmax attention, output projection,
//! optional post-norm, residual) and MLP (norm, gate/up, activation, down, optional post-norm,
//! residual), then the final norm and the output head on each sequence's last position.
//!
//! Rows of every sequence in a batch go through the projections and the MLP together (the
//! weights are read once per pass); only attention runs per sequence, against that sequence's
//! own cache.

use super::{CausalLm, ModelInfo, SeqInput};
use crate::engine::error::{EngineError, Result};
use crate::engine::gguf::GgufFile;
use crate::engine::kv_cache::KvCache;
use crate::engine::quant::{BlockFormat, BlockMatrix, Kernels, QuantizedRows};
use candle_core::quantized::{QMatMul, QTensor};
use candle_core::{DType, Device, Module, Tensor, D};
use std::sync::Arc;

/// How RoPE pairs up the dimensions of a head.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RopeLayout {
    /// Adjacent pairs `(2i, 2i+1)`: llama.cpp's "normal" RoPE. Llama-family GGUF files have
    /// their Q/K rows permuted at conversion so that this layout is correct for them.
    Interleaved,
    /// First half against second half (GPT-NeoX): Qwen, Gemma, Phi-3.
    Halves,
}

/// The MLP's gate activation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    Silu,
    /// GELU, tanh approximation (Gemma's `gelu_pytorch_tanh`).
    GeluTanh,
}

/// Precomputed RoPE tables for one base frequency.
pub struct Rope {
    cos: Tensor,
    sin: Tensor,
    layout: RopeLayout,
}

impl Rope {
    pub fn new(
        head_dim: usize,
        base: f32,
        max_positions: usize,
        layout: RopeLayout,
    ) -> Result<Rope> {
        let inv_freq: Vec<f32> = (0..head_dim)
            .step_by(2)
            .map(|i| 1.0 / base.powf(i as f32 / head_dim as f32))
            .collect();
        let half = inv_freq.len();
        let mut angles = Vec::with_capacity(max_positions * half);
        for p in 0..max_positions {
            angles.extend(inv_freq.iter().map(|f| p as f32 * f));
        }
        let angles = Tensor::from_vec(angles, (max_positions, half), &Device::Cpu)?;
        Ok(Rope {
            cos: angles.cos()?,
            sin: angles.sin()?,
            layout,
        })
    }

    /// Rotates `x` of shape `(heads, n, head_dim)` whose rows sit at positions `start..start+n`.
    fn apply(&self, x: &Tensor, start: usize) -> Result<Tensor> {
        let n = x.dim(1)?;
        let cos = self.cos.narrow(0, start, n)?;
        let sin = self.sin.narrow(0, start, n)?;
        let x = x.unsqueeze(0)?.contiguous()?;
        let y = match self.layout {
            RopeLayout::Interleaved => candle_nn::rotary_emb::rope_i(&x, &cos, &sin)?,
            RopeLayout::Halves => candle_nn::rotary_emb::rope(&x, &cos, &sin)?,
        };
        Ok(y.squeeze(0)?)
    }
}

/// RMS norm with a learned scale.
pub struct RmsNorm {
    weight: Tensor,
    eps: f32,
}

impl RmsNorm {
    pub fn load(gguf: &mut GgufFile, name: &str, eps: f32) -> Result<RmsNorm> {
        let weight = gguf.tensor(name)?.dequantize(&Device::Cpu)?;
        Ok(RmsNorm { weight, eps })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(candle_nn::ops::rms_norm(
            &x.contiguous()?,
            &self.weight,
            self.eps,
        )?)
    }
}

/// A (usually quantized) weight matrix applied to rows, with an optional bias.
pub struct Linear {
    weight: LinearWeight,
    bias: Option<Tensor>,
    out_features: usize,
}

/// Who computes the product: our block kernels for the 32-value formats (candle's are scalar
/// for Q4_1 and Q5_0), candle for everything else (K-quants, floats).
enum LinearWeight {
    Blocks(BlockMatrix),
    Candle(QMatMul),
}

thread_local! {
    /// Quantized activations, reused across calls so the decode loop does not allocate them.
    static ACTIVATIONS: std::cell::RefCell<QuantizedRows> = std::cell::RefCell::new(QuantizedRows::default());
}

impl Linear {
    pub fn load(gguf: &mut GgufFile, name: &str) -> Result<Linear> {
        let kernels = gguf.kernels();
        Self::from_qtensor(gguf.tensor(&format!("{name}.weight"))?, None, kernels)
    }

    pub fn load_with_bias(gguf: &mut GgufFile, name: &str) -> Result<Linear> {
        let weight = gguf.tensor(&format!("{name}.weight"))?;
        let bias = gguf
            .tensor(&format!("{name}.bias"))?
            .dequantize(&Device::Cpu)?;
        Self::from_qtensor(weight, Some(bias), gguf.kernels())
    }

    pub fn from_qtensor(weight: QTensor, bias: Option<Tensor>, kernels: Kernels) -> Result<Linear> {
        let dims = weight.shape().dims().to_vec();
        let out_features = dims[0];
        let blocks = match (
            kernels,
            BlockFormat::from_ggml(weight.dtype()),
            dims.as_slice(),
        ) {
            (Kernels::Native, Some(format), &[rows, cols]) => {
                BlockMatrix::new(format, rows, cols, weight.data()?.into_owned())
            }
            _ => None,
        };
        let weight = match blocks {
            Some(m) => LinearWeight::Blocks(m),
            None => LinearWeight::Candle(QMatMul::from_qtensor(weight)?),
        };
        Ok(Linear {
            weight,
            bias,
            out_features,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = match &self.weight {
            LinearWeight::Candle(w) => w.forward(x)?,
            LinearWeight::Blocks(w) => {
                let (m, k) = x.dims2()?;
                let x = x.contiguous()?.flatten_all()?.to_vec1::<f32>()?;
                let mut out = vec![0f32; m * w.rows()];
                // Taken out of the slot, not borrowed across the product: while this thread
                // waits inside the parallel product it may run a task of another forward pass
                // (work stealing), which then finds an empty buffer instead of a held borrow.
                let mut a = ACTIVATIONS.with(|slot| std::mem::take(&mut *slot.borrow_mut()));
                a.quantize(&x, m, k);
                w.matmul(&a, &mut out);
                ACTIVATIONS.with(|slot| *slot.borrow_mut() = a);
                Tensor::from_vec(out, (m, w.rows()), &Device::Cpu)?
            }
        };
        Ok(match &self.bias {
            Some(b) => y.broadcast_add(b)?,
            None => y,
        })
    }
}

/// Q, K and V projections: three matrices, or one fused matrix (Phi-3) split by rows.
pub enum QkvProjection {
    Split { q: Linear, k: Linear, v: Linear },
    Fused(Linear),
}

/// The gate and up projections: two matrices, or one fused matrix (Phi-3), gate rows first.
pub enum GateUpProjection {
    Split { gate: Linear, up: Linear },
    Fused(Linear),
}

/// One transformer block's weights and switches.
pub struct Layer {
    pub attn_norm: RmsNorm,
    pub qkv: QkvProjection,
    /// Per-head RMS norms on queries and keys (Qwen 3, Gemma 3).
    pub q_norm: Option<RmsNorm>,
    pub k_norm: Option<RmsNorm>,
    pub attn_output: Linear,
    /// Norm on the attention output before the residual add (Gemma's sandwich norm).
    pub post_attn_norm: Option<RmsNorm>,
    pub ffn_norm: RmsNorm,
    pub gate_up: GateUpProjection,
    pub ffn_down: Linear,
    pub post_ffn_norm: Option<RmsNorm>,
    /// Attend only to the last `n` positions (Gemma's local layers).
    pub sliding_window: Option<usize>,
    pub rope: Arc<Rope>,
}

/// Hyper-parameters the forward pass needs beyond the per-layer weights.
pub struct Hyper {
    pub info: ModelInfo,
    pub activation: Activation,
    /// Multiply embeddings by this (Gemma: sqrt(hidden)).
    pub embedding_scale: Option<f32>,
    pub attention_scale: f32,
}

/// A loaded decoder-only transformer.
pub struct Transformer {
    hyper: Hyper,
    embedding: QTensor,
    layers: Vec<Layer>,
    output_norm: RmsNorm,
    output: Linear,
}

impl Transformer {
    /// Assembles a model; `output` defaults to the (tied) embedding matrix.
    pub fn new(
        gguf: &mut GgufFile,
        hyper: Hyper,
        layers: Vec<Layer>,
        output_norm: RmsNorm,
    ) -> Result<Transformer> {
        let embedding = gguf.tensor("token_embd.weight")?;
        let output = if gguf.has_tensor("output.weight") {
            Linear::load(gguf, "output")?
        } else {
            let kernels = gguf.kernels();
            Linear::from_qtensor(gguf.tensor("token_embd.weight")?, None, kernels)?
        };
        let emb_dims = embedding.shape().dims().to_vec();
        if emb_dims.len() != 2 || emb_dims[1] != hyper.info.hidden {
            return Err(EngineError::Tensor {
                path: gguf.path().to_owned(),
                name: "token_embd.weight".into(),
                problem: format!(
                    "has shape {emb_dims:?}, expected (vocab, {})",
                    hyper.info.hidden
                ),
            });
        }
        let mut hyper = hyper;
        hyper.info.vocab_size = output.out_features;
        Ok(Transformer {
            hyper,
            embedding,
            layers,
            output_norm,
            output,
        })
    }

    fn attention(
        &self,
        layer_idx: usize,
        layer: &Layer,
        q: &Tensor,
        k: &Tensor,
        v: &Tensor,
        cache: &mut KvCache,
    ) -> Result<Tensor> {
        let info = &self.hyper.info;
        let (n, hd) = (q.dim(0)?, info.head_dim);
        let start = cache.len();
        // (n, heads*hd) -> (heads, n, hd)
        let heads = |x: &Tensor, h: usize| -> Result<Tensor> {
            Ok(x.reshape((n, h, hd))?.transpose(0, 1)?.contiguous()?)
        };
        let mut q = heads(q, info.heads)?;
        let mut k = heads(k, info.kv_heads)?;
        let v = heads(v, info.kv_heads)?;
        if let Some(norm) = &layer.q_norm {
            q = norm.forward(&q)?;
        }
        if let Some(norm) = &layer.k_norm {
            k = norm.forward(&k)?;
        }
        let q = layer.rope.apply(&q, start)?;
        let k = layer.rope.apply(&k, start)?;
        let (mut keys, mut values) = cache.append(layer_idx, &k, &v)?;
        let total = start + n;
        let mut key_offset = 0;
        if let (Some(w), 1) = (layer.sliding_window, n) {
            // One query: the window is a contiguous range of keys, no mask needed.
            if total > w {
                key_offset = total - w;
                keys = keys.narrow(1, key_offset, w)?;
                values = values.narrow(1, key_offset, w)?;
            }
        }
        let group = info.heads / info.kv_heads;
        // Queries of the heads sharing one KV head become one matrix: (kv_heads, group*n, hd).
        let q = q.reshape((info.kv_heads, group * n, hd))?;
        let scores = (q.matmul(&keys.t()?)? * self.hyper.attention_scale as f64)?;
        let kv_len = keys.dim(1)?;
        let scores = if n > 1 {
            let mask = causal_mask(n, start, key_offset, kv_len, layer.sliding_window)?;
            scores
                .reshape((info.kv_heads, group, n, kv_len))?
                .broadcast_add(&mask)?
                .reshape((info.kv_heads, group * n, kv_len))?
        } else {
            scores
        };
        let probs = candle_nn::ops::softmax_last_dim(&scores)?;
        let out = probs.matmul(&values.contiguous()?)?; // (kv_heads, group*n, hd)
        Ok(out
            .reshape((info.heads, n, hd))?
            .transpose(0, 1)?
            .reshape((n, info.heads * hd))?)
    }

    fn mlp(&self, layer: &Layer, x: &Tensor) -> Result<Tensor> {
        let (gate, up) = match &layer.gate_up {
            GateUpProjection::Split { gate, up } => (gate.forward(x)?, up.forward(x)?),
            GateUpProjection::Fused(w) => {
                let y = w.forward(x)?;
                let half = y.dim(D::Minus1)? / 2;
                (
                    y.narrow(D::Minus1, 0, half)?,
                    y.narrow(D::Minus1, half, half)?,
                )
            }
        };
        let gate = match self.hyper.activation {
            Activation::Silu => candle_nn::ops::silu(&gate)?,
            Activation::GeluTanh => gate.gelu()?,
        };
        layer.ffn_down.forward(&(gate * up)?)
    }
}

/// Additive mask `(n, kv_len)`: query `i` sits at position `start + i`; key `j` at
/// `key_offset + j`. A key is visible if it is not in the future and, for sliding-window
/// layers, fewer than `window` positions back (llama.cpp's and Hugging Face's convention).
fn causal_mask(
    n: usize,
    start: usize,
    key_offset: usize,
    kv_len: usize,
    window: Option<usize>,
) -> Result<Tensor> {
    let mut mask = vec![0f32; n * kv_len];
    for i in 0..n {
        let p = start + i;
        for j in 0..kv_len {
            let kp = key_offset + j;
            let visible = kp <= p && window.is_none_or(|w| p - kp < w);
            if !visible {
                mask[i * kv_len + j] = f32::NEG_INFINITY;
            }
        }
    }
    Ok(Tensor::from_vec(mask, (n, kv_len), &Device::Cpu)?)
}

impl CausalLm for Transformer {
    fn info(&self) -> &ModelInfo {
        &self.hyper.info
    }

    fn forward(&self, batch: &mut [SeqInput<'_>]) -> Result<Tensor> {
        let info = &self.hyper.info;
        let mut ids = Vec::new();
        for seq in batch.iter_mut() {
            if seq.tokens.is_empty() {
                return Err(EngineError::Options(
                    "a sequence in the batch has no new tokens".into(),
                ));
            }
            let needed = seq.cache.len() + seq.tokens.len();
            if needed > info.context_length {
                return Err(EngineError::ContextOverflow {
                    prompt_tokens: needed,
                    context_length: info.context_length,
                });
            }
            if let Some(&bad) = seq.tokens.iter().find(|&&t| t as usize >= info.vocab_size) {
                return Err(EngineError::Options(format!(
                    "token id {bad} is outside the vocabulary ({} tokens)",
                    info.vocab_size
                )));
            }
            seq.cache.reserve(seq.tokens.len())?;
            ids.extend_from_slice(seq.tokens);
        }
        let ids = Tensor::new(ids.as_slice(), &Device::Cpu)?;
        let mut x = self.embedding.embedding(&ids)?;
        if let Some(scale) = self.hyper.embedding_scale {
            x = (x * scale as f64)?;
        }
        let q_width = info.heads * info.head_dim;
        let kv_width = info.kv_heads * info.head_dim;
        for (layer_idx, layer) in self.layers.iter().enumerate() {
            let h = layer.attn_norm.forward(&x)?;
            let (q, k, v) = match &layer.qkv {
                QkvProjection::Split { q, k, v } => {
                    (q.forward(&h)?, k.forward(&h)?, v.forward(&h)?)
                }
                QkvProjection::Fused(w) => {
                    let y = w.forward(&h)?;
                    (
                        y.narrow(1, 0, q_width)?,
                        y.narrow(1, q_width, kv_width)?,
                        y.narrow(1, q_width + kv_width, kv_width)?,
                    )
                }
            };
            let mut outputs = Vec::with_capacity(batch.len());
            let mut row = 0;
            for seq in batch.iter_mut() {
                let n = seq.tokens.len();
                let rows = |t: &Tensor| t.narrow(0, row, n);
                outputs.push(self.attention(
                    layer_idx,
                    layer,
                    &rows(&q)?,
                    &rows(&k)?,
                    &rows(&v)?,
                    seq.cache,
                )?);
                row += n;
            }
            let attn = if outputs.len() == 1 {
                outputs.pop().expect("one output")
            } else {
                Tensor::cat(&outputs, 0)?
            };
            let mut o = layer.attn_output.forward(&attn)?;
            if let Some(norm) = &layer.post_attn_norm {
                o = norm.forward(&o)?;
            }
            x = (x + o)?;
            let h = layer.ffn_norm.forward(&x)?;
            let mut m = self.mlp(layer, &h)?;
            if let Some(norm) = &layer.post_ffn_norm {
                m = norm.forward(&m)?;
            }
            x = (x + m)?;
        }
        let mut last_rows = Vec::with_capacity(batch.len());
        let mut row = 0;
        for seq in batch.iter_mut() {
            row += seq.tokens.len();
            last_rows.push(row as u32 - 1);
            seq.cache.advance(seq.tokens.len());
        }
        let last = x.index_select(&Tensor::new(last_rows.as_slice(), &Device::Cpu)?, 0)?;
        let h = self.output_norm.forward(&last)?;
        Ok(self.output.forward(&h)?.to_dtype(DType::F32)?)
    }
}
