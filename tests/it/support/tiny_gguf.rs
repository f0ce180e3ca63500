//! Tiny GGUF model files written on the spot with candle's GGUF writer, from a fixed
//! pseudo-random sequence, so the same code always writes the same bytes.
//!
//! - [`TinyGguf::llama`]: the minimal file the malformed-file tests change and the fuzz target
//!   (`fuzz/`, which includes this file) mutates: a two-layer Llama (32-wide, two query heads
//!   and one key/value head of 16, an MLP of 64, f32) with the twenty-piece SentencePiece
//!   vocabulary [`VOCAB`] and no `add_bos`/`add_space_prefix` keys, as older Llama 2 files
//!   have none.
//! - [`REFERENCE`]: one file of every architecture the engine runs (llama, qwen2, qwen3, phi3,
//!   gemma3; f32) and quantized Llamas (Q8_0, Q4_0, Q4_1 64-wide; Q4_K, Q6_K 256-wide, as
//!   k-quants need rows of 256), each with the GGUF keys and tensor names llama.cpp's loader
//!   expects for its architecture (`src/llama-model.cpp`, `src/models/*.cpp`) and the parts
//!   that set it apart: Qwen 2's Q/K/V biases and tied head, Qwen 3's per-head Q/K norms and
//!   heads wider than the embedding splits, Phi-3's fused QKV and gate|up and partial rotary
//!   dimensions, Gemma 3's sandwich norms, sliding-window layer, local RoPE base and tied
//!   head. Their vocabulary ([`reference_vocab`]) has all 256 byte-fallback tokens, so any
//!   text tokenizes in llama.cpp and in ours. llama.cpp's answers for them are recorded in
//!   `tests/fixtures/llama-cpp/tiny-*.json`; `cargo run --release --example tiny_gguf -- DIR`
//!   writes the files for recording.

use candle_core::quantized::gguf_file::{self, Value};
use candle_core::quantized::{GgmlDType, QTensor};
use candle_core::{Device, Tensor};

pub const HIDDEN: usize = 32;
pub const HEADS: usize = 2;
pub const KV_HEADS: usize = 1;
pub const HEAD_DIM: usize = 16;
pub const FFN: usize = 64;
pub const LAYERS: usize = 2;

/// The minimal file's vocabulary: (piece, score, llama.cpp token type).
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

/// The multi-character pieces of the reference vocabulary after `▁` and a–z, each reachable
/// by merging two pieces before it (SentencePiece merges the pair whose result scores
/// highest; every score is distinct, so llama.cpp's merge order and ours cannot differ on a
/// tie).
const REFERENCE_MERGES: &[&str] = &[
    "th", "he", "in", "er", "an", "re", "on", "at", "en", "nd", "es", "or", "te", "of", "ed", "is",
    "it", "al", "ar", "st", "to", "ou", "le", "ng", "io", "▁t", "▁a", "▁s", "▁w", "▁c", "▁o", "▁i",
    "▁b", "▁p", "▁f", "▁m", "▁h", "▁th", "▁the", "▁an", "▁and", "▁to", "▁of", "▁in", "ing", "ion",
    "ter", "▁wa", "▁wat", "▁water", "▁he", "lo", "llo", "▁hello", "▁wor", "ld", "▁world", "▁it",
    "▁is", "▁st", "▁co", "ea", "▁tea",
];

/// llama.cpp's token types.
const NORMAL: i32 = 1;
const UNKNOWN: i32 = 2;
const CONTROL: i32 = 3;
const BYTE: i32 = 6;

/// The reference vocabulary: `<unk>`, `<s>`, `</s>`, the 256 byte tokens `<0x00>`…`<0xFF>`
/// (as in Llama 2's), `▁`, a–z and [`REFERENCE_MERGES`].
pub fn reference_vocab() -> Vec<(String, f32, i32)> {
    let mut v = vec![
        ("<unk>".to_owned(), 0.0, UNKNOWN),
        ("<s>".to_owned(), 0.0, CONTROL),
        ("</s>".to_owned(), 0.0, CONTROL),
    ];
    v.extend((0..=255u8).map(|b| (format!("<0x{b:02X}>"), 0.0, BYTE)));
    let pieces = std::iter::once("▁".to_owned())
        .chain((b'a'..=b'z').map(|c| (c as char).to_string()))
        .chain(REFERENCE_MERGES.iter().map(|p| p.to_string()));
    v.extend(
        pieces
            .enumerate()
            .map(|(i, p)| (p, -1.0 - i as f32, NORMAL)),
    );
    v
}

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

fn from_values(dims: &[usize], values: Vec<f32>, dtype: GgmlDType) -> QTensor {
    let t = Tensor::from_vec(values, dims, &Device::Cpu).expect("tensor");
    QTensor::quantize(&t, dtype).expect("tensor quantized")
}

/// An f32 tensor of `dims` (candle's order: outputs first) filled from `seed`.
pub fn f32_tensor(dims: &[usize], seed: u64) -> QTensor {
    from_values(dims, values(seed, dims.iter().product()), GgmlDType::F32)
}

/// An f32 tensor of `dims` holding `value` everywhere (norm weights, RoPE factors).
pub fn filled(dims: &[usize], value: f32) -> QTensor {
    from_values(dims, vec![value; dims.iter().product()], GgmlDType::F32)
}

/// An architecture the engine runs, as `general.architecture` names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arch {
    Llama,
    Qwen2,
    Qwen3,
    Phi3,
    Gemma3,
}

impl Arch {
    pub fn name(self) -> &'static str {
        match self {
            Arch::Llama => "llama",
            Arch::Qwen2 => "qwen2",
            Arch::Qwen3 => "qwen3",
            Arch::Phi3 => "phi3",
            Arch::Gemma3 => "gemma3",
        }
    }
}

/// Everything that decides a tiny model's bytes.
#[derive(Debug, Clone, Copy)]
pub struct Spec {
    /// The file's stem (`tiny-qwen2`), also its fixture's.
    pub name: &'static str,
    pub arch: Arch,
    pub hidden: usize,
    pub heads: usize,
    pub kv_heads: usize,
    pub head_dim: usize,
    pub ffn: usize,
    pub layers: usize,
    /// Rotated dimensions of a head (`rope.dimension_count`), when fewer than all.
    pub rope_dims: Option<usize>,
    /// The format of every matrix, embedding and output head included; norms and biases
    /// stay f32, as in llama.cpp's quantized files.
    pub dtype: GgmlDType,
    /// An output head of its own, or the embedding's transpose (tied).
    pub output_head: bool,
    /// The reference vocabulary and weights (below) or the minimal file's: [`VOCAB`] without
    /// special-token keys, norms of 1 and weights straight from the sequence.
    pub reference: bool,
}

const fn tiny(name: &'static str, arch: Arch) -> Spec {
    Spec {
        name,
        arch,
        hidden: 64,
        heads: 4,
        kv_heads: 2,
        head_dim: 16,
        ffn: 128,
        layers: 2,
        rope_dims: None,
        dtype: GgmlDType::F32,
        output_head: true,
        reference: true,
    }
}

const fn quantized(name: &'static str, dtype: GgmlDType, wide: bool) -> Spec {
    let mut s = tiny(name, Arch::Llama);
    s.dtype = dtype;
    if wide {
        (s.hidden, s.head_dim, s.ffn) = (256, 64, 512);
    }
    s
}

/// The files compared with llama.cpp (`tests/it/engine_archs.rs`).
pub const REFERENCE: &[Spec] = &[
    tiny("tiny-llama", Arch::Llama),
    Spec {
        output_head: false,
        ..tiny("tiny-qwen2", Arch::Qwen2)
    },
    // Heads of 32: the attention is twice as wide as the embedding, as in Qwen 3 and Gemma 3.
    Spec {
        head_dim: 32,
        ..tiny("tiny-qwen3", Arch::Qwen3)
    },
    Spec {
        rope_dims: Some(12),
        kv_heads: 4,
        ..tiny("tiny-phi3", Arch::Phi3)
    },
    Spec {
        head_dim: 32,
        kv_heads: 1,
        layers: 3,
        output_head: false,
        ..tiny("tiny-gemma3", Arch::Gemma3)
    },
    quantized("tiny-llama-q8_0", GgmlDType::Q8_0, false),
    quantized("tiny-llama-q4_0", GgmlDType::Q4_0, false),
    quantized("tiny-llama-q4_1", GgmlDType::Q4_1, false),
    quantized("tiny-llama-q4_k", GgmlDType::Q4K, true),
    quantized("tiny-llama-q6_k", GgmlDType::Q6K, true),
];

/// Gemma 3's sliding window in the tiny model: short enough that every text runs past it.
pub const GEMMA3_WINDOW: usize = 8;

impl Spec {
    fn metadata(&self) -> Vec<(String, Value)> {
        let arch = self.arch.name();
        let u32v = |v: usize| Value::U32(v as u32);
        let key = |k: &str| format!("{arch}.{k}");
        let mut m: Vec<(String, Value)> = vec![
            ("general.architecture".into(), Value::String(arch.into())),
            // Not the file's name: llama.cpp gives a model named like "phi3" Phi-3's
            // special-token attributes, and fails on a vocabulary without them.
            ("general.name".into(), Value::String("tiny".into())),
            (
                key("context_length"),
                u32v(if self.reference { 512 } else { 64 }),
            ),
            (key("embedding_length"), u32v(self.hidden)),
            (key("block_count"), u32v(self.layers)),
            (key("feed_forward_length"), u32v(self.ffn)),
            (key("attention.head_count"), u32v(self.heads)),
            (key("attention.head_count_kv"), u32v(self.kv_heads)),
        ];
        if self.heads * self.head_dim != self.hidden {
            m.push((key("attention.key_length"), u32v(self.head_dim)));
            m.push((key("attention.value_length"), u32v(self.head_dim)));
        }
        m.push((
            key("rope.dimension_count"),
            u32v(self.rope_dims.unwrap_or(self.head_dim)),
        ));
        let (rope_base, eps) = match self.arch {
            // Gemma 3's global layers use a long-context base; its local ones the default
            // `rope.freq_base_swa` of 10k, which the file leaves out.
            Arch::Gemma3 => (1_000_000.0, 1e-6),
            _ => (10_000.0, 1e-5),
        };
        m.push((key("rope.freq_base"), Value::F32(rope_base)));
        m.push((key("attention.layer_norm_rms_epsilon"), Value::F32(eps)));
        if self.arch == Arch::Gemma3 {
            // Layers 0 and 1 local, 2 global.
            m.push((key("attention.sliding_window"), u32v(GEMMA3_WINDOW)));
            m.push((key("attention.sliding_window_pattern"), u32v(3)));
        }
        let vocab: Vec<(String, f32, i32)> = if self.reference {
            reference_vocab()
        } else {
            VOCAB
                .iter()
                .map(|&(p, s, t)| (p.to_owned(), s, t))
                .collect()
        };
        m.push(("tokenizer.ggml.model".into(), Value::String("llama".into())));
        m.push((
            "tokenizer.ggml.tokens".into(),
            Value::Array(vocab.iter().map(|v| Value::String(v.0.clone())).collect()),
        ));
        m.push((
            "tokenizer.ggml.scores".into(),
            Value::Array(vocab.iter().map(|v| Value::F32(v.1)).collect()),
        ));
        m.push((
            "tokenizer.ggml.token_type".into(),
            Value::Array(vocab.iter().map(|v| Value::I32(v.2)).collect()),
        ));
        if self.reference {
            m.push(("tokenizer.ggml.unknown_token_id".into(), Value::U32(0)));
            m.push(("tokenizer.ggml.bos_token_id".into(), Value::U32(1)));
            m.push(("tokenizer.ggml.eos_token_id".into(), Value::U32(2)));
            m.push(("tokenizer.ggml.add_bos_token".into(), Value::Bool(true)));
            m.push(("tokenizer.ggml.add_eos_token".into(), Value::Bool(false)));
            m.push(("tokenizer.ggml.add_space_prefix".into(), Value::Bool(true)));
        }
        m
    }

    fn vocab_size(&self) -> usize {
        if self.reference {
            reference_vocab().len()
        } else {
            VOCAB.len()
        }
    }

    /// A `rows × cols` matrix from `seed`, scaled by 2/sqrt(cols) in the reference files so
    /// that each product keeps its input's scale (an untrained but well-conditioned model:
    /// attention neither uniform nor one-hot).
    fn matrix(&self, rows: usize, cols: usize, seed: u64) -> QTensor {
        let mut v = values(seed, rows * cols);
        if self.reference {
            let scale = 2.0 / (cols as f32).sqrt();
            v.iter_mut().for_each(|x| *x *= scale);
        }
        from_values(&[rows, cols], v, self.dtype)
    }

    /// Norm weights: 1 in the minimal file, in [0.5, 1.5) from `seed` in the reference ones.
    fn norm(&self, n: usize, seed: u64) -> QTensor {
        if !self.reference {
            return filled(&[n], 1.0);
        }
        let v = values(seed, n).into_iter().map(|x| 1.0 + x).collect();
        from_values(&[n], v, GgmlDType::F32)
    }

    /// The model file.
    pub fn build(&self) -> TinyGguf {
        let (hidden, ffn) = (self.hidden, self.ffn);
        let (q_w, kv_w) = (self.heads * self.head_dim, self.kv_heads * self.head_dim);
        let vocab = self.vocab_size();
        // The embedding and head straight from the sequence (Gemma scales the embedding by
        // sqrt(hidden) itself), except that in the reference files the head's rows for the
        // bytes 0x80–0xFF are scaled down 100 times: a lone byte of a multi-byte character
        // is then never a greedy choice, and llama-server reports no probabilities for a
        // token that leaves its text incomplete UTF-8.
        let head = |seed: u64, is_head: bool| {
            let mut v = values(seed, vocab * hidden);
            if self.reference && is_head {
                let bytes = 3 + 0x80..3 + 0x100;
                v[bytes.start * hidden..bytes.end * hidden]
                    .iter_mut()
                    .for_each(|x| *x *= 0.01);
            }
            from_values(&[vocab, hidden], v, self.dtype)
        };
        let mut tensors = vec![
            ("token_embd.weight".to_owned(), head(1, !self.output_head)),
            ("output_norm.weight".to_owned(), self.norm(hidden, 3)),
        ];
        if self.output_head {
            tensors.push(("output.weight".to_owned(), head(2, true)));
        }
        for i in 0..self.layers {
            let seed = 100 * (i as u64 + 1);
            let mut add = |name: &str, t: QTensor| tensors.push((format!("blk.{i}.{name}"), t));
            add("attn_norm.weight", self.norm(hidden, seed + 11));
            if self.arch == Arch::Phi3 {
                add(
                    "attn_qkv.weight",
                    self.matrix(q_w + 2 * kv_w, hidden, seed + 1),
                );
            } else {
                add("attn_q.weight", self.matrix(q_w, hidden, seed + 1));
                add("attn_k.weight", self.matrix(kv_w, hidden, seed + 2));
                add("attn_v.weight", self.matrix(kv_w, hidden, seed + 3));
            }
            if self.arch == Arch::Qwen2 {
                let bias = |n: usize, s: u64| from_values(&[n], values(s, n), GgmlDType::F32);
                add("attn_q.bias", bias(q_w, seed + 8));
                add("attn_k.bias", bias(kv_w, seed + 9));
                add("attn_v.bias", bias(kv_w, seed + 10));
            }
            if matches!(self.arch, Arch::Qwen3 | Arch::Gemma3) {
                add("attn_q_norm.weight", self.norm(self.head_dim, seed + 13));
                add("attn_k_norm.weight", self.norm(self.head_dim, seed + 14));
            }
            add("attn_output.weight", self.matrix(hidden, q_w, seed + 4));
            if self.arch == Arch::Gemma3 {
                add("post_attention_norm.weight", self.norm(hidden, seed + 15));
            }
            add("ffn_norm.weight", self.norm(hidden, seed + 12));
            if self.arch == Arch::Phi3 {
                // Gate rows first, then up rows, as llama.cpp's fused SwiGLU reads them.
                add("ffn_up.weight", self.matrix(2 * ffn, hidden, seed + 6));
            } else {
                add("ffn_gate.weight", self.matrix(ffn, hidden, seed + 5));
                add("ffn_up.weight", self.matrix(ffn, hidden, seed + 6));
            }
            add("ffn_down.weight", self.matrix(hidden, ffn, seed + 7));
            if self.arch == Arch::Gemma3 {
                add("post_ffw_norm.weight", self.norm(hidden, seed + 16));
            }
        }
        TinyGguf {
            metadata: self.metadata(),
            tensors,
        }
    }
}

impl TinyGguf {
    /// The minimal two-layer Llama described in the module documentation.
    pub fn llama() -> TinyGguf {
        Spec {
            hidden: HIDDEN,
            heads: HEADS,
            kv_heads: KV_HEADS,
            head_dim: HEAD_DIM,
            ffn: FFN,
            layers: LAYERS,
            reference: false,
            ..tiny("tiny", Arch::Llama)
        }
        .build()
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
