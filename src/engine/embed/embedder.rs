//! [`BertEmbedder`]: a model directory in, unit vectors out.
//!
//! Loading reads the three model files plus sentence-transformers' optional side files.
//! Embedding tokenises every text, packs the token ids of as many texts as fit in one pass
//! ([`MAX_TOKENS_PER_PASS`]) with no padding, runs the encoder, pools each text's rows and
//! normalises. Everything runs on a rayon pool of the requested size, so `threads` is the
//! number of cores the embedder uses, whatever else the process does.

use super::bert::{BertConfig, BertModel};
use super::ops::{self, Threads};
use super::{EmbedError, Embedder, Embeddings};
use rayon::prelude::*;
use serde::Deserialize;
use std::ops::Range;
use std::path::{Path, PathBuf};
use tokenizers::{Tokenizer, TruncationDirection, TruncationParams, TruncationStrategy};

/// The most tokens one encoder pass holds. Large enough that the matrix products run at full
/// speed (a few hundred rows suffice), small enough to bound memory: activations are about
/// `tokens × (6·hidden + intermediate)` floats, 27 MB for MiniLM at this size.
const MAX_TOKENS_PER_PASS: usize = 8192;

/// The fewest tokens for which a thread runs a forward pass of its own; below this, threads
/// share each matrix product instead. A product with fewer rows than this leaves the gemm
/// microkernels underfed, and splitting it further costs more than it saves.
const MIN_TOKENS_PER_THREAD: usize = 64;

/// How token states become one sentence vector.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pooling {
    /// The mean of all token states, special tokens included (sentence-transformers' default).
    Mean,
    /// The state of the first token, `[CLS]` (bge models).
    Cls,
}

/// A BERT encoder with its tokenizer, ready to embed.
pub struct BertEmbedder {
    model_id: String,
    model: BertModel,
    tokenizer: Tokenizer,
    max_tokens: usize,
    pooling: Pooling,
    threads: usize,
    pool: rayon::ThreadPool,
}

/// sentence-transformers' `sentence_bert_config.json`.
#[derive(Deserialize)]
struct SentenceBertConfig {
    max_seq_length: Option<usize>,
}

/// sentence-transformers' `1_Pooling/config.json`.
#[derive(Deserialize)]
struct PoolingConfig {
    #[serde(default)]
    pooling_mode_cls_token: bool,
    #[serde(default)]
    pooling_mode_mean_tokens: bool,
    #[serde(default)]
    pooling_mode_max_tokens: bool,
    #[serde(default)]
    pooling_mode_mean_sqrt_len_tokens: bool,
}

impl BertEmbedder {
    /// Loads the model in `dir` to run on `threads` threads (at least 1). Its
    /// [`model_id`](Embedder::model_id) is the directory's name; see [`Self::with_model_id`].
    pub fn load(dir: &Path, threads: usize) -> Result<Self, EmbedError> {
        let config_path = dir.join("config.json");
        let config = BertConfig::from_file(&config_path)?;
        let max_tokens = read_max_tokens(dir, &config)?;
        let pooling = read_pooling(dir)?;
        let tokenizer = load_tokenizer(&dir.join("tokenizer.json"), max_tokens, config.vocab_size)?;
        let model = BertModel::load(&dir.join("model.safetensors"), config)?;
        let threads = threads.max(1);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("embed-{i}"))
            .build()
            .map_err(|err| EmbedError::Threads {
                threads,
                message: err.to_string(),
            })?;
        let model_id = dir
            .file_name()
            .map(|name| name.to_string_lossy().into_owned())
            .unwrap_or_else(|| "bert".into());
        Ok(Self {
            model_id,
            model,
            tokenizer,
            max_tokens,
            pooling,
            threads,
            pool,
        })
    }

    /// Names the model, e.g. with its model-store id; indexes record this name.
    pub fn with_model_id(mut self, model_id: impl Into<String>) -> Self {
        self.model_id = model_id.into();
        self
    }

    /// The longest input, in tokens including `[CLS]` and `[SEP]`; longer texts are truncated.
    pub fn max_tokens(&self) -> usize {
        self.max_tokens
    }

    pub fn pooling(&self) -> Pooling {
        self.pooling
    }

    /// The encoder's `config.json`.
    pub fn config(&self) -> &BertConfig {
        self.model.config()
    }

    pub fn threads(&self) -> usize {
        self.threads
    }

    /// Token ids of each text, truncated to [`Self::max_tokens`], with the indexes of the texts
    /// that had to be truncated.
    pub fn tokenize(&self, texts: &[&str]) -> Result<(Vec<Vec<u32>>, Vec<usize>), EmbedError> {
        let encodings = self
            .pool
            .install(|| self.tokenizer.encode_batch_fast(texts.to_vec(), true));
        let encodings = encodings.map_err(|err| {
            // The batch call does not say which text failed; find it for the error message.
            let index = texts
                .iter()
                .position(|text| self.tokenizer.encode_fast(*text, true).is_err())
                .unwrap_or(0);
            EmbedError::Encode {
                index,
                message: err.to_string(),
            }
        })?;
        let truncated = encodings
            .iter()
            .enumerate()
            .filter(|(_, e)| !e.get_overflowing().is_empty())
            .map(|(i, _)| i)
            .collect();
        Ok((
            encodings
                .into_iter()
                .map(|e| e.get_ids().to_vec())
                .collect(),
            truncated,
        ))
    }

    /// Embeds already tokenised texts (as returned by [`Self::tokenize`]). Each must have at
    /// least one and at most [`Self::max_tokens`] ids, all inside the model's vocabulary.
    pub fn embed_tokens(&self, token_ids: &[Vec<u32>]) -> Result<Vec<Vec<f32>>, EmbedError> {
        let config = self.model.config();
        for (index, ids) in token_ids.iter().enumerate() {
            let bad = |message: String| EmbedError::Tokens { index, message };
            if ids.is_empty() || ids.len() > self.max_tokens {
                return Err(bad(format!(
                    "it has {} tokens; 1 to {} are possible (tokenize() truncates to that)",
                    ids.len(),
                    self.max_tokens
                )));
            }
            if let Some(&id) = ids.iter().find(|&&id| id as usize >= config.vocab_size) {
                return Err(bad(format!(
                    "token id {id} is outside the model's vocabulary of {} (config.json \
                     vocab_size); were the ids made by this model's tokenizer?",
                    config.vocab_size
                )));
            }
        }
        let mut vectors = Vec::with_capacity(token_ids.len());
        self.pool.install(|| {
            for pass in passes(token_ids, MAX_TOKENS_PER_PASS) {
                // Enough work for every thread to run a forward pass of its own: split the
                // sequences between them (no synchronisation inside the model at all). A
                // short batch instead shares each matrix product between the threads.
                let shares = split_by_tokens(pass, self.threads);
                if shares.len() > 1
                    && shares
                        .iter()
                        .all(|share| token_count(share) >= MIN_TOKENS_PER_THREAD)
                {
                    let per_share: Vec<Vec<Vec<f32>>> = shares
                        .par_iter()
                        .map(|share| self.embed_pass(share, Threads(1)))
                        .collect();
                    vectors.extend(per_share.into_iter().flatten());
                } else {
                    vectors.extend(self.embed_pass(pass, Threads(self.threads)));
                }
            }
        });
        Ok(vectors)
    }

    /// One encoder pass over packed sequences, pooled and normalised.
    fn embed_pass(&self, pass: &[Vec<u32>], threads: Threads) -> Vec<Vec<f32>> {
        let hidden = self.model.config().hidden_size;
        let tokens: Vec<u32> = pass.iter().flatten().copied().collect();
        let sequences = row_ranges(pass);
        let states = self.model.forward(&tokens, &sequences, threads);
        sequences
            .iter()
            .map(|rows| {
                let mut vector = pool_rows(&states, rows, hidden, self.pooling);
                ops::l2_normalize(&mut vector);
                vector
            })
            .collect()
    }
}

impl Embedder for BertEmbedder {
    fn model_id(&self) -> &str {
        &self.model_id
    }

    fn dim(&self) -> usize {
        self.model.config().hidden_size
    }

    fn embed_batch(&self, texts: &[&str]) -> Result<Embeddings, EmbedError> {
        let (token_ids, truncated) = self.tokenize(texts)?;
        Ok(Embeddings {
            vectors: self.embed_tokens(&token_ids)?,
            truncated,
        })
    }
}

/// Splits the sequences into consecutive groups of at most `budget` tokens each (a longer
/// single sequence gets a group of its own).
fn passes(token_ids: &[Vec<u32>], budget: usize) -> Vec<&[Vec<u32>]> {
    let mut groups = Vec::new();
    let (mut start, mut used) = (0, 0);
    for (i, ids) in token_ids.iter().enumerate() {
        if i > start && used + ids.len() > budget {
            groups.push(&token_ids[start..i]);
            (start, used) = (i, 0);
        }
        used += ids.len();
    }
    if start < token_ids.len() {
        groups.push(&token_ids[start..]);
    }
    groups
}

/// Cuts the sequences into at most `parts` non-empty consecutive runs of roughly equal token
/// counts: a sequence joins the current run while its middle token falls before the run's
/// share of the total.
fn split_by_tokens(pass: &[Vec<u32>], parts: usize) -> Vec<&[Vec<u32>]> {
    let parts = parts.max(1);
    let total = token_count(pass);
    let mut runs = Vec::with_capacity(parts);
    let (mut start, mut end, mut used) = (0, 0, 0);
    for run in 1..parts {
        let goal = total * run / parts;
        while end < pass.len() && used + pass[end].len() / 2 < goal {
            used += pass[end].len();
            end += 1;
        }
        runs.push(&pass[start..end]);
        start = end;
    }
    runs.push(&pass[start..]);
    runs.retain(|run| !run.is_empty());
    runs
}

fn token_count(sequences: &[Vec<u32>]) -> usize {
    sequences.iter().map(Vec::len).sum()
}

/// The row range of each sequence once they are packed back to back.
fn row_ranges(pass: &[Vec<u32>]) -> Vec<Range<usize>> {
    let mut start = 0;
    pass.iter()
        .map(|ids| {
            let rows = start..start + ids.len();
            start = rows.end;
            rows
        })
        .collect()
}

fn pool_rows(states: &[f32], rows: &Range<usize>, hidden: usize, pooling: Pooling) -> Vec<f32> {
    match pooling {
        Pooling::Cls => states[rows.start * hidden..][..hidden].to_vec(),
        Pooling::Mean => {
            let mut sum = vec![0.0f32; hidden];
            for row in rows.clone() {
                sum.iter_mut()
                    .zip(&states[row * hidden..][..hidden])
                    .for_each(|(s, v)| *s += v);
            }
            let count = rows.len().max(1) as f32;
            sum.iter_mut().for_each(|s| *s /= count);
            sum
        }
    }
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<Option<T>, EmbedError> {
    match std::fs::read_to_string(path) {
        Ok(text) => serde_json::from_str(&text)
            .map(Some)
            .map_err(|source| EmbedError::Json {
                path: path.to_owned(),
                source,
            }),
        Err(err) if err.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(source) => Err(EmbedError::Io {
            path: path.to_owned(),
            source,
        }),
    }
}

/// The sequence limit sentence-transformers uses: `max_seq_length` from
/// `sentence_bert_config.json` when the model ships one, else the position table's size.
fn read_max_tokens(dir: &Path, config: &BertConfig) -> Result<usize, EmbedError> {
    let path = dir.join("sentence_bert_config.json");
    let declared = read_json::<SentenceBertConfig>(&path)?.and_then(|c| c.max_seq_length);
    match declared {
        Some(n) if n < 2 => Err(EmbedError::Config {
            path,
            field: "max_seq_length",
            message: "must be at least 2 (for [CLS] and [SEP])".into(),
        }),
        Some(n) if n > config.max_position_embeddings => Err(EmbedError::Config {
            path,
            field: "max_seq_length",
            message: format!(
                "{n} exceeds the model's {} positions (config.json max_position_embeddings)",
                config.max_position_embeddings
            ),
        }),
        Some(n) => Ok(n),
        None => Ok(config.max_position_embeddings),
    }
}

fn read_pooling(dir: &Path) -> Result<Pooling, EmbedError> {
    let path = dir.join("1_Pooling").join("config.json");
    let Some(config) = read_json::<PoolingConfig>(&path)? else {
        return Ok(Pooling::Mean);
    };
    let unsupported = |field: &'static str| EmbedError::Config {
        path: path.clone(),
        field,
        message: "this pooling mode is not supported (mean and cls are)".into(),
    };
    if config.pooling_mode_max_tokens {
        return Err(unsupported("pooling_mode_max_tokens"));
    }
    if config.pooling_mode_mean_sqrt_len_tokens {
        return Err(unsupported("pooling_mode_mean_sqrt_len_tokens"));
    }
    match (
        config.pooling_mode_mean_tokens,
        config.pooling_mode_cls_token,
    ) {
        (true, false) => Ok(Pooling::Mean),
        (false, true) => Ok(Pooling::Cls),
        _ => Err(EmbedError::Config {
            path,
            field: "pooling_mode_mean_tokens",
            message:
                "exactly one of pooling_mode_mean_tokens and pooling_mode_cls_token must be true"
                    .into(),
        }),
    }
}

/// Loads `tokenizer.json` and replaces whatever padding and truncation it was saved with (the
/// MiniLM file pads everything to 128 tokens and truncates at 128, not at the model's 256):
/// no padding, since batches are packed, and truncation at `max_tokens`.
fn load_tokenizer(
    path: &Path,
    max_tokens: usize,
    vocab_size: usize,
) -> Result<Tokenizer, EmbedError> {
    let error = |message: String| EmbedError::Tokenizer {
        path: PathBuf::from(path),
        message,
    };
    if !path.exists() {
        return Err(EmbedError::Io {
            path: path.to_owned(),
            source: std::io::ErrorKind::NotFound.into(),
        });
    }
    let mut tokenizer = Tokenizer::from_file(path).map_err(|err| error(err.to_string()))?;
    tokenizer.with_padding(None);
    tokenizer
        .with_truncation(Some(TruncationParams {
            max_length: max_tokens,
            strategy: TruncationStrategy::LongestFirst,
            stride: 0,
            direction: TruncationDirection::Right,
        }))
        .map_err(|err| error(err.to_string()))?;
    let tokenizer_vocab = tokenizer.get_vocab_size(true);
    if tokenizer_vocab > vocab_size {
        return Err(error(format!(
            "its vocabulary has {tokenizer_vocab} tokens but the model's embedding table only {vocab_size} (config.json vocab_size): they are not from the same model"
        )));
    }
    Ok(tokenizer)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passes_respect_the_token_budget_and_keep_order() {
        let ids: Vec<Vec<u32>> = [3, 4, 2, 9, 1].iter().map(|&n| vec![0; n]).collect();
        let lens: Vec<Vec<usize>> = passes(&ids, 7)
            .iter()
            .map(|p| p.iter().map(Vec::len).collect())
            .collect();
        assert_eq!(lens, vec![vec![3, 4], vec![2], vec![9], vec![1]]);
    }

    #[test]
    fn split_by_tokens_makes_balanced_runs_and_no_more_than_asked() {
        let lengths = |runs: Vec<&[Vec<u32>]>| -> Vec<usize> {
            runs.iter().map(|r| token_count(r)).collect()
        };
        let even: Vec<Vec<u32>> = (0..32).map(|i| vec![0; 7 + i % 3]).collect();
        let halves = lengths(split_by_tokens(&even, 2));
        assert_eq!(halves.len(), 2);
        assert!(halves[0].abs_diff(halves[1]) <= 9, "{halves:?}");
        assert_eq!(lengths(split_by_tokens(&even, 1)), vec![token_count(&even)]);
        // Fewer sequences than parts: one run per sequence, none empty.
        let two = vec![vec![0; 5], vec![0; 9]];
        assert_eq!(lengths(split_by_tokens(&two, 4)), vec![5, 9]);
        assert!(split_by_tokens(&[], 2).is_empty());
    }

    #[test]
    fn row_ranges_tile_the_packed_rows() {
        let ids = vec![vec![1, 2], vec![3], vec![4, 5, 6]];
        assert_eq!(row_ranges(&ids), vec![0..2, 2..3, 3..6]);
    }
}
