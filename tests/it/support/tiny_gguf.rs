//! Tiny GGUF model files written on the spot with candle's GGUF writer: a two-layer Llama
//! (32-wide, two query heads and one key/value head of 16, an MLP of 64, f32 weights from a
//! fixed pseudo-random sequence) with a twenty-token SentencePiece vocabulary that has no
//! `add_bos`/`add_space_prefix` keys, as older Llama 2 files have none. Tests change its
//! metadata and tensors to make malformed or unusual files; the fuzz target (`fuzz/`)
//! includes this file too, as the valid file it mutates.

use candle_core::quantized::gguf_file::{self, Value};
use candle_core::quantized::{GgmlDType, QTensor};
use candle_core::{Device, Tensor};

pub const HIDDEN: usize = 32;
pub const HEADS: usize = 2;
pub const KV_HEADS: usize = 1;
pub const HEAD_DIM: usize = 16;
pub const FFN: usize = 64;
pub const LAYERS: usize = 2;

/// The vocabulary: (piece, score, llama.cpp token type).
pub const VOCAB: &[(&str, f32, i32)] = &[
    ("<unk>", 0.0, 2),
    ("<s>", 0.0, 3),
    ("</s>", 0.0, 3),
    ("▁", -1.0, 1),
    ("h", -2.0, 1),
    ("e", -2.0, 1),
    ("l", -2.0, 1),
    ("o", -2.0, 1),
    ("w", -2.0, 1),
    ("r", -2.0, 1),
    ("d", -2.0, 1),
    ("▁h", -3.0, 1),
    ("▁he", -4.0, 1),
    ("lo", -5.0, 1),
    ("llo", -6.0, 1),
    ("▁hello", -7.0, 1),
    ("▁w", -8.0, 1),
    ("or", -9.0, 1),
    ("▁wor", -10.0, 1),
    ("ld", -11.0, 1),
];

/// A model file being put together: metadata and tensors in file order.
pub struct TinyGguf {
    pub metadata: Vec<(String, Value)>,
    pub tensors: Vec<(String, QTensor)>,
}

/// `n` values in [-0.5, 0.5) from a fixed linear congruential sequence seeded by `seed`.
fn values(seed: u64, n: usize) -> Vec<f32> {
    let mut state = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 40) as f32 / (1u64 << 24) as f32) - 0.5
        })
        .collect()
}

/// An f32 tensor of `dims` (candle's order: outputs first) filled from `seed`.
pub fn f32_tensor(dims: &[usize], seed: u64) -> QTensor {
    let n = dims.iter().product();
    let t = Tensor::from_vec(values(seed, n), dims, &Device::Cpu).expect("tensor");
    QTensor::quantize(&t, GgmlDType::F32).expect("f32 tensor")
}

/// An f32 tensor of `dims` holding `value` everywhere (norm weights, RoPE factors).
pub fn filled(dims: &[usize], value: f32) -> QTensor {
    let n = dims.iter().product();
    let t = Tensor::from_vec(vec![value; n], dims, &Device::Cpu).expect("tensor");
    QTensor::quantize(&t, GgmlDType::F32).expect("f32 tensor")
}

impl TinyGguf {
    /// The two-layer Llama described in the module documentation.
    pub fn llama() -> TinyGguf {
        let u32v = |v: usize| Value::U32(v as u32);
        let metadata = vec![
            ("general.architecture", Value::String("llama".into())),
            ("general.name", Value::String("tiny".into())),
            ("llama.context_length", u32v(64)),
            ("llama.embedding_length", u32v(HIDDEN)),
            ("llama.block_count", u32v(LAYERS)),
            ("llama.feed_forward_length", u32v(FFN)),
            ("llama.attention.head_count", u32v(HEADS)),
            ("llama.attention.head_count_kv", u32v(KV_HEADS)),
            ("llama.rope.dimension_count", u32v(HEAD_DIM)),
            ("llama.rope.freq_base", Value::F32(10_000.0)),
            ("llama.attention.layer_norm_rms_epsilon", Value::F32(1e-5)),
            ("tokenizer.ggml.model", Value::String("llama".into())),
            (
                "tokenizer.ggml.tokens",
                Value::Array(VOCAB.iter().map(|v| Value::String(v.0.into())).collect()),
            ),
            (
                "tokenizer.ggml.scores",
                Value::Array(VOCAB.iter().map(|v| Value::F32(v.1)).collect()),
            ),
            (
                "tokenizer.ggml.token_type",
                Value::Array(VOCAB.iter().map(|v| Value::I32(v.2)).collect()),
            ),
        ];
        let (q_w, kv_w) = (HEADS * HEAD_DIM, KV_HEADS * HEAD_DIM);
        let mut tensors = vec![
            (
                "token_embd.weight".to_owned(),
                f32_tensor(&[VOCAB.len(), HIDDEN], 1),
            ),
            ("output_norm.weight".to_owned(), filled(&[HIDDEN], 1.0)),
            (
                "output.weight".to_owned(),
                f32_tensor(&[VOCAB.len(), HIDDEN], 2),
            ),
        ];
        for i in 0..LAYERS {
            let seed = 100 * (i as u64 + 1);
            let mut add = |name: &str, t: QTensor| tensors.push((format!("blk.{i}.{name}"), t));
            add("attn_norm.weight", filled(&[HIDDEN], 1.0));
            add("attn_q.weight", f32_tensor(&[q_w, HIDDEN], seed + 1));
            add("attn_k.weight", f32_tensor(&[kv_w, HIDDEN], seed + 2));
            add("attn_v.weight", f32_tensor(&[kv_w, HIDDEN], seed + 3));
            add("attn_output.weight", f32_tensor(&[HIDDEN, q_w], seed + 4));
            add("ffn_norm.weight", filled(&[HIDDEN], 1.0));
            add("ffn_gate.weight", f32_tensor(&[FFN, HIDDEN], seed + 5));
            add("ffn_up.weight", f32_tensor(&[FFN, HIDDEN], seed + 6));
            add("ffn_down.weight", f32_tensor(&[HIDDEN, FFN], seed + 7));
        }
        TinyGguf {
            metadata: metadata
                .into_iter()
                .map(|(k, v)| (k.to_owned(), v))
                .collect(),
            tensors,
        }
    }

    /// Sets (or adds) a metadata key.
    pub fn set(mut self, key: &str, value: Value) -> TinyGguf {
        match self.metadata.iter_mut().find(|(k, _)| k == key) {
            Some(entry) => entry.1 = value,
            None => self.metadata.push((key.to_owned(), value)),
        }
        self
    }

    /// Removes a metadata key.
    pub fn without(mut self, key: &str) -> TinyGguf {
        self.metadata.retain(|(k, _)| k != key);
        self
    }

    /// Sets (or adds) a tensor.
    pub fn tensor(mut self, name: &str, t: QTensor) -> TinyGguf {
        match self.tensors.iter_mut().find(|(n, _)| n == name) {
            Some(entry) => entry.1 = t,
            None => self.tensors.push((name.to_owned(), t)),
        }
        self
    }

    /// Removes a tensor.
    pub fn without_tensor(mut self, name: &str) -> TinyGguf {
        self.tensors.retain(|(n, _)| n != name);
        self
    }

    /// The file's bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let metadata: Vec<(&str, &Value)> =
            self.metadata.iter().map(|(k, v)| (k.as_str(), v)).collect();
        let tensors: Vec<(&str, &QTensor)> =
            self.tensors.iter().map(|(n, t)| (n.as_str(), t)).collect();
        let mut out = std::io::Cursor::new(Vec::new());
        gguf_file::write(&mut out, &metadata, &tensors).expect("GGUF written");
        out.into_inner()
    }
}
