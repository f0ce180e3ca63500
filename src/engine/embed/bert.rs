//! The BERT encoder: configuration, weights, forward pass.
//!
//! Reads top to bottom in the order data flows: token embeddings (word + position + token
//! type, then layer norm), a stack of transformer layers (self-attention with a residual and
//! layer norm, then a two-matrix feed-forward block with a residual and layer norm), and the
//! final hidden states, one row per token. Pooling and normalisation belong to the embedder
//! (`super::embedder`), not the model.
//!
//! Activations are packed (see `super::ops`): a batch of sequences is one matrix with a row
//! per real token, and the sequences' row ranges say where each one starts and ends. This is
//! numerically the padded, masked computation of the reference implementation without the
//! padding rows, so short sentences in a batch with a long one cost only their own tokens.
//!
//! The weights are read with candle-core's safetensors loader (which also converts f16/bf16
//! checkpoints to f32) and kept as plain matrices. The linear layers' weights are stored
//! transposed, `in × out`, so every product is `activations · weight` in row-major order;
//! the query, key and value projections are fused into one `hidden × 3·hidden` matrix, one
//! matrix product per layer instead of three.

use super::ops::{self, Activation, Matrix, Threads};
use super::EmbedError;
use candle_core::safetensors::MmapedSafetensors;
use candle_core::{DType, Device, Tensor};
use serde::Deserialize;
use std::ops::Range;
use std::path::{Path, PathBuf};

/// The fields of a Hugging Face `config.json` that a BERT encoder needs.
#[derive(Clone, Debug, Deserialize)]
pub struct BertConfig {
    pub vocab_size: usize,
    pub hidden_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
    pub intermediate_size: usize,
    pub hidden_act: String,
    pub max_position_embeddings: usize,
    pub type_vocab_size: usize,
    pub layer_norm_eps: f64,
    #[serde(default)]
    pub position_embedding_type: Option<String>,
    #[serde(default)]
    pub model_type: Option<String>,
}

impl BertConfig {
    /// Reads and checks `config.json`; every rejection names the field and what is supported.
    pub fn from_file(path: &Path) -> Result<Self, EmbedError> {
        let text = std::fs::read_to_string(path).map_err(|source| EmbedError::Io {
            path: path.to_owned(),
            source,
        })?;
        let config: Self = serde_json::from_str(&text).map_err(|source| EmbedError::Json {
            path: path.to_owned(),
            source,
        })?;
        config.check(path)?;
        Ok(config)
    }

    fn check(&self, path: &Path) -> Result<(), EmbedError> {
        let bad = |field: &'static str, message: String| EmbedError::Config {
            path: path.to_owned(),
            field,
            message,
        };
        // RoBERTa-style checkpoints offset their positions by the padding index and XLM-style
        // ones differ further; only the BERT layout is implemented, so say so instead of
        // producing wrong vectors.
        if let Some(model_type) = &self.model_type {
            if !matches!(model_type.as_str(), "bert") {
                return Err(bad(
                    "model_type",
                    format!("`{model_type}` is not supported; only BERT encoders (`bert`) are"),
                ));
            }
        }
        if let Some(kind) = &self.position_embedding_type {
            if kind != "absolute" {
                return Err(bad(
                    "position_embedding_type",
                    format!("`{kind}` is not supported; only `absolute` is"),
                ));
            }
        }
        self.activation()
            .map_err(|message| bad("hidden_act", message))?;
        if self.hidden_size == 0
            || self.num_attention_heads == 0
            || !self.hidden_size.is_multiple_of(self.num_attention_heads)
        {
            return Err(bad(
                "num_attention_heads",
                format!(
                    "{} heads do not divide hidden_size {}",
                    self.num_attention_heads, self.hidden_size
                ),
            ));
        }
        if self.type_vocab_size == 0 {
            return Err(bad("type_vocab_size", "must be at least 1".into()));
        }
        for (field, value) in [
            ("vocab_size", self.vocab_size),
            ("intermediate_size", self.intermediate_size),
            ("max_position_embeddings", self.max_position_embeddings),
        ] {
            if value == 0 {
                return Err(bad(field, "must be at least 1".into()));
            }
        }
        Ok(())
    }

    fn activation(&self) -> Result<Activation, String> {
        match self.hidden_act.as_str() {
            "gelu" => Ok(Activation::GeluErf),
            "gelu_new" | "gelu_pytorch_tanh" | "gelu_fast" => Ok(Activation::GeluTanh),
            "relu" => Ok(Activation::Relu),
            other => Err(format!("activation `{other}` is not supported (gelu, gelu_new, gelu_pytorch_tanh, relu are)")),
        }
    }

    fn head_dim(&self) -> usize {
        self.hidden_size / self.num_attention_heads
    }
}

/// A layer norm's scale, shift and epsilon.
struct Norm {
    gamma: Vec<f32>,
    beta: Vec<f32>,
    eps: f32,
}

impl Norm {
    /// Layer-normalises every row of `states` in place.
    fn apply(&self, states: &mut [f32], threads: ops::Threads) {
        ops::layer_norm(states, &self.gamma, &self.beta, self.eps, threads);
    }
}

/// A linear layer `y = x · weight + bias`, with `weight` stored `in × out`.
struct Linear {
    weight: Matrix,
    bias: Vec<f32>,
}

struct EmbeddingTables {
    word: Matrix,
    position: Matrix,
    /// Row 0 of the token-type table: every text we embed is a single segment.
    token_type: Vec<f32>,
    norm: Norm,
}

struct Layer {
    /// Query, key and value projections side by side: `hidden × 3·hidden`.
    attention_qkv: Linear,
    attention_out: Linear,
    attention_norm: Norm,
    ffn_up: Linear,
    ffn_down: Linear,
    ffn_norm: Norm,
}

/// A loaded BERT encoder.
pub struct BertModel {
    config: BertConfig,
    activation: Activation,
    embeddings: EmbeddingTables,
    layers: Vec<Layer>,
}

impl BertModel {
    /// Loads the encoder's weights from a safetensors file, under either the bare names
    /// (`embeddings.…`, `encoder.layer.N.…`) or a `bert.` prefix.
    pub fn load(weights: &Path, config: BertConfig) -> Result<Self, EmbedError> {
        // SAFETY: the file is mapped read-only and copied out tensor by tensor below; the map
        // is dropped before this function returns, so later changes to the file cannot alias
        // anything we keep.
        let file =
            unsafe { MmapedSafetensors::new(weights) }.map_err(|err| EmbedError::Weights {
                path: weights.to_owned(),
                name: String::new(),
                message: err.to_string(),
            })?;
        let reader = WeightReader {
            file,
            path: weights.to_owned(),
            prefix: String::new(),
        };
        let prefix = if reader.has("bert.embeddings.word_embeddings.weight") {
            "bert."
        } else {
            ""
        };
        let reader = WeightReader {
            prefix: prefix.to_owned(),
            ..reader
        };

        let (hidden, inner) = (config.hidden_size, config.intermediate_size);
        let eps = config.layer_norm_eps as f32;
        let token_types = reader.matrix(
            "embeddings.token_type_embeddings.weight",
            config.type_vocab_size,
            hidden,
        )?;
        let embeddings = EmbeddingTables {
            word: reader.matrix(
                "embeddings.word_embeddings.weight",
                config.vocab_size,
                hidden,
            )?,
            position: reader.matrix(
                "embeddings.position_embeddings.weight",
                config.max_position_embeddings,
                hidden,
            )?,
            token_type: token_types.data[..hidden].to_vec(),
            norm: reader.norm("embeddings.LayerNorm", hidden, eps)?,
        };
        let layers = (0..config.num_hidden_layers)
            .map(|index| {
                let at = |name: &str| format!("encoder.layer.{index}.{name}");
                let query = reader.linear(&at("attention.self.query"), hidden, hidden)?;
                let key = reader.linear(&at("attention.self.key"), hidden, hidden)?;
                let value = reader.linear(&at("attention.self.value"), hidden, hidden)?;
                Ok(Layer {
                    attention_qkv: fuse_columns(&[query, key, value]),
                    attention_out: reader.linear(&at("attention.output.dense"), hidden, hidden)?,
                    attention_norm: reader.norm(&at("attention.output.LayerNorm"), hidden, eps)?,
                    ffn_up: reader.linear(&at("intermediate.dense"), hidden, inner)?,
                    ffn_down: reader.linear(&at("output.dense"), inner, hidden)?,
                    ffn_norm: reader.norm(&at("output.LayerNorm"), hidden, eps)?,
                })
            })
            .collect::<Result<Vec<_>, EmbedError>>()?;
        let activation = config
            .activation()
            .expect("checked when the config was read");
        Ok(Self {
            config,
            activation,
            embeddings,
            layers,
        })
    }

    pub fn config(&self) -> &BertConfig {
        &self.config
    }

    /// Runs the encoder over packed sequences and returns the last hidden states, one row of
    /// `hidden_size` values per token.
    ///
    /// `tokens` are the token ids of all sequences back to back and `sequences` their row
    /// ranges, in order and without gaps. Every id must be below `vocab_size` and every
    /// sequence at most `max_position_embeddings` long; the embedder guarantees both.
    pub fn forward(
        &self,
        tokens: &[u32],
        sequences: &[Range<usize>],
        threads: Threads,
    ) -> Vec<f32> {
        let config = &self.config;
        let (hidden, inner) = (config.hidden_size, config.intermediate_size);
        let rows = tokens.len();

        // All activation buffers, allocated once; the layer loop allocates nothing.
        let mut states = vec![0.0f32; rows * hidden];
        let mut qkv = vec![0.0f32; rows * 3 * hidden];
        let mut context = vec![0.0f32; rows * hidden];
        let mut ffn = vec![0.0f32; rows * inner];

        self.embed_tokens(tokens, sequences, &mut states, threads);
        for layer in &self.layers {
            ops::fill_rows(&mut qkv, &layer.attention_qkv.bias);
            ops::matmul_add(&mut qkv, &states, &layer.attention_qkv.weight, threads);
            ops::attention(
                &qkv,
                &mut context,
                sequences,
                config.num_attention_heads,
                config.head_dim(),
                threads,
            );

            // states = norm(states + context · W_out + b_out): the residual is already in
            // `states`, so the bias joins it there and the product adds on top.
            ops::add_to_rows(&mut states, &layer.attention_out.bias);
            ops::matmul_add(&mut states, &context, &layer.attention_out.weight, threads);
            layer.attention_norm.apply(&mut states, threads);

            ops::fill_rows(&mut ffn, &layer.ffn_up.bias);
            ops::matmul_add(&mut ffn, &states, &layer.ffn_up.weight, threads);
            ops::activate(&mut ffn, self.activation, threads);
            ops::add_to_rows(&mut states, &layer.ffn_down.bias);
            ops::matmul_add(&mut states, &ffn, &layer.ffn_down.weight, threads);
            layer.ffn_norm.apply(&mut states, threads);
        }
        states
    }

    /// Word + position + token-type embeddings, then layer norm.
    fn embed_tokens(
        &self,
        tokens: &[u32],
        sequences: &[Range<usize>],
        states: &mut [f32],
        threads: Threads,
    ) {
        let hidden = self.config.hidden_size;
        let table = &self.embeddings;
        for rows in sequences {
            for (position, row) in rows.clone().enumerate() {
                let word = &table.word.data[tokens[row] as usize * hidden..][..hidden];
                let place = &table.position.data[position * hidden..][..hidden];
                let out = &mut states[row * hidden..][..hidden];
                for (((o, w), p), t) in out.iter_mut().zip(word).zip(place).zip(&table.token_type) {
                    *o = w + p + t;
                }
            }
        }
        table.norm.apply(states, threads);
    }
}

/// Concatenates linear layers that read the same input into one, output columns side by side.
fn fuse_columns(parts: &[Linear]) -> Linear {
    let rows = parts[0].weight.rows;
    let cols: usize = parts.iter().map(|part| part.weight.cols).sum();
    let mut data = Vec::with_capacity(rows * cols);
    for row in 0..rows {
        for part in parts {
            let width = part.weight.cols;
            data.extend_from_slice(&part.weight.data[row * width..][..width]);
        }
    }
    Linear {
        weight: Matrix { rows, cols, data },
        bias: parts
            .iter()
            .flat_map(|part| part.bias.iter().copied())
            .collect(),
    }
}

/// Reads named tensors from a safetensors file as f32, checking their shapes.
struct WeightReader {
    file: MmapedSafetensors,
    path: PathBuf,
    prefix: String,
}

impl WeightReader {
    fn has(&self, name: &str) -> bool {
        self.file.get(name).is_ok()
    }

    fn tensor(&self, name: &str, shape: &[usize]) -> Result<Tensor, EmbedError> {
        let full = format!("{}{name}", self.prefix);
        let error = |message: String| EmbedError::Weights {
            path: self.path.clone(),
            name: full.clone(),
            message,
        };
        let tensor = self
            .file
            .load(&full, &Device::Cpu)
            .map_err(|err| error(err.to_string()))?;
        if tensor.dims() != shape {
            return Err(error(format!(
                "has shape {:?}, config.json implies {shape:?}",
                tensor.dims()
            )));
        }
        tensor
            .to_dtype(DType::F32)
            .map_err(|err| error(err.to_string()))
    }

    fn vector(&self, name: &str, len: usize) -> Result<Vec<f32>, EmbedError> {
        self.tensor(name, &[len])?
            .to_vec1()
            .map_err(|err| EmbedError::Weights {
                path: self.path.clone(),
                name: name.to_owned(),
                message: err.to_string(),
            })
    }

    fn matrix(&self, name: &str, rows: usize, cols: usize) -> Result<Matrix, EmbedError> {
        let data = self
            .tensor(name, &[rows, cols])?
            .flatten_all()
            .and_then(|t| t.to_vec1());
        let data = data.map_err(|err| EmbedError::Weights {
            path: self.path.clone(),
            name: name.to_owned(),
            message: err.to_string(),
        })?;
        Ok(Matrix { rows, cols, data })
    }

    /// A PyTorch `Linear(in, out)`: its weight is stored `out × in`; we keep it transposed.
    fn linear(&self, name: &str, inputs: usize, outputs: usize) -> Result<Linear, EmbedError> {
        let weight = self.tensor(&format!("{name}.weight"), &[outputs, inputs])?;
        let data = weight
            .t()
            .and_then(|t| t.contiguous())
            .and_then(|t| t.flatten_all())
            .and_then(|t| t.to_vec1());
        let data = data.map_err(|err| EmbedError::Weights {
            path: self.path.clone(),
            name: name.to_owned(),
            message: err.to_string(),
        })?;
        Ok(Linear {
            weight: Matrix {
                rows: inputs,
                cols: outputs,
                data,
            },
            bias: self.vector(&format!("{name}.bias"), outputs)?,
        })
    }

    /// A layer norm, under the current names (`weight`, `bias`) or the original TensorFlow
    /// port's (`gamma`, `beta`).
    fn norm(&self, name: &str, width: usize, eps: f32) -> Result<Norm, EmbedError> {
        let (scale, shift) = if self.has(&format!("{}{name}.gamma", self.prefix)) {
            ("gamma", "beta")
        } else {
            ("weight", "bias")
        };
        Ok(Norm {
            gamma: self.vector(&format!("{name}.{scale}"), width)?,
            beta: self.vector(&format!("{name}.{shift}"), width)?,
            eps,
        })
    }
}
