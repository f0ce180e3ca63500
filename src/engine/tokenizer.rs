//! Tokenizers rebuilt from a GGUF file's `tokenizer.ggml.*` metadata.
//!
//! Two vocabulary families exist in GGUF files:
//! - `gpt2`: byte-level BPE (SmolLM2, Llama 3, Qwen, Phi-3.5+). Tokens are stored in the GPT-2
//!   byte-to-unicode alphabet with an explicit merge list; the pre-tokenizer (how text is cut
//!   before merging) is named by `tokenizer.ggml.pre` and must match the one the model was
//!   trained with, or digits and whitespace tokenize differently.
//! - `llama`: SentencePiece (Llama 2, Mistral, Gemma). Spaces are `▁`, bytes missing from the
//!   vocabulary fall back to `<0xNN>` tokens, and there is no merge list: merges are rebuilt
//!   from the pieces' scores, the same way Hugging Face converts a SentencePiece model (every
//!   split of a piece into two known pieces is a merge, ranked by the score of the whole piece).
//!
//! Control and user-defined tokens (`<|im_start|>`, `<start_of_turn>`, ...) are added as
//! special tokens so they encode to their single ids wherever they appear in a prompt.
//!
//! Besides encoding, the engine needs each token's raw bytes (for streaming text out byte-exact
//! and for the grammar engine), which [`Tokenizer::token_bytes`] gives for both families.

use super::error::{EngineError, Result};
use super::gguf::GgufFile;
use std::collections::HashMap;
use std::path::Path;
use tokenizers::decoders::byte_fallback::ByteFallback;
use tokenizers::decoders::byte_level::ByteLevel as ByteLevelDecoder;
use tokenizers::decoders::fuse::Fuse;
use tokenizers::decoders::sequence::Sequence as DecoderSequence;
use tokenizers::models::bpe::{Vocab, BPE};
use tokenizers::normalizers::{replace::Replace, unicode::NFC, Prepend};
use tokenizers::pre_tokenizers::byte_level::ByteLevel;
use tokenizers::pre_tokenizers::digits::Digits;
use tokenizers::pre_tokenizers::sequence::Sequence as PreSequence;
use tokenizers::pre_tokenizers::split::{Split, SplitPattern};
use tokenizers::{AddedToken, NormalizerWrapper, PreTokenizerWrapper, SplitDelimiterBehavior};

/// `llama_token_type` values stored in `tokenizer.ggml.token_type`.
const TOKEN_TYPE_NORMAL: i64 = 1;
const TOKEN_TYPE_CONTROL: i64 = 3;
const TOKEN_TYPE_USER_DEFINED: i64 = 4;
const TOKEN_TYPE_BYTE: i64 = 6;

/// Which vocabulary family a tokenizer belongs to; decides how token text maps to bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VocabKind {
    ByteLevelBpe,
    SentencePiece,
}

/// A tokenizer with the extra knowledge the engine needs: special ids and token bytes.
pub struct Tokenizer {
    inner: tokenizers::Tokenizer,
    kind: VocabKind,
    /// Token text as stored in the GGUF vocabulary, indexed by id.
    pieces: Vec<String>,
    /// Raw bytes each token stands for (empty for control tokens).
    bytes: Vec<Vec<u8>>,
    special: Vec<bool>,
    by_piece: HashMap<String, u32>,
    pub bos: Option<u32>,
    pub eos: Option<u32>,
    pub add_bos: bool,
}

impl Tokenizer {
    /// Builds the tokenizer described by the GGUF metadata; `override_json` replaces the
    /// encoder with a `tokenizer.json` (ids must agree with the GGUF vocabulary).
    pub fn from_gguf(gguf: &GgufFile, override_json: Option<&Path>) -> Result<Tokenizer> {
        let model = gguf.string("tokenizer.ggml.model")?;
        let pieces = gguf.strings("tokenizer.ggml.tokens")?;
        let types = match gguf.get("tokenizer.ggml.token_type") {
            Some(_) => gguf.ints("tokenizer.ggml.token_type")?,
            None => vec![TOKEN_TYPE_NORMAL; pieces.len()],
        };
        if types.len() != pieces.len() {
            return Err(EngineError::Tokenizer(format!(
                "{}: tokenizer.ggml.token_type has {} entries for {} tokens",
                gguf.path().display(),
                types.len(),
                pieces.len()
            )));
        }
        // llama.cpp's defaults when a key is missing (llama-vocab.cpp, `llama_vocab::impl::load`):
        // SentencePiece ("llama") vocabularies add BOS and a space prefix and have <unk>, <s>,
        // </s> at 0, 1, 2 (older Llama 2 and Mistral files rely on them); byte-level BPE
        // vocabularies add no space prefix, and BOS only with Llama 3's pre-tokenizer (and a few
        // others').
        let spm = model == "llama";
        let pre = gguf.string_opt("tokenizer.ggml.pre")?;
        let bpe_bos_pre = matches!(
            pre.as_deref(),
            Some(
                "llama3"
                    | "llama-v3"
                    | "llama-bpe"
                    | "falcon3"
                    | "falcon-h1"
                    | "pixtral"
                    | "midm-2.0"
                    | "lfm2"
                    | "jina-v5-nano"
                    | "tekken"
                    | "chameleon"
            )
        );
        // As llama.cpp: a default id outside the vocabulary is no id, and an id in the file
        // outside it falls back to the default.
        let in_vocab = |id: u64| (id < pieces.len() as u64).then_some(id as u32);
        let special_id = |key: &str, default: Option<u32>| -> Result<Option<u32>> {
            let default = default.and_then(|d| in_vocab(d as u64));
            Ok(match gguf.get(key) {
                Some(_) => in_vocab(gguf.usize(key)? as u64).or(default),
                None => default,
            })
        };
        let spm_default = |id: u32| spm.then_some(id);
        let bos = special_id("tokenizer.ggml.bos_token_id", spm_default(1))?;
        let eos = special_id("tokenizer.ggml.eos_token_id", spm_default(2))?;
        let unk = special_id("tokenizer.ggml.unknown_token_id", spm_default(0))?;
        let add_space_prefix = gguf.bool_or("tokenizer.ggml.add_space_prefix", spm)?;
        let add_bos = gguf.bool_or(
            "tokenizer.ggml.add_bos_token",
            spm || (model == "gpt2" && bpe_bos_pre),
        )?;

        let (kind, mut inner) = match model.as_str() {
            "gpt2" => {
                let merges = gguf.strings("tokenizer.ggml.merges")?;
                let pre = pre.as_deref().unwrap_or("default");
                (
                    VocabKind::ByteLevelBpe,
                    byte_level_bpe(&pieces, &merges, pre)?,
                )
            }
            "llama" => {
                let scores = gguf.f32s("tokenizer.ggml.scores")?;
                let unk_piece = unk.and_then(|id| pieces.get(id as usize)).cloned();
                (
                    VocabKind::SentencePiece,
                    sentencepiece_bpe(&pieces, &scores, &types, unk_piece, add_space_prefix)?,
                )
            }
            other => {
                return Err(EngineError::Tokenizer(format!(
                    "{}: tokenizer.ggml.model `{other}` is not supported (supported: gpt2, llama); \
                     pass a tokenizer.json with --tokenizer",
                    gguf.path().display()
                )))
            }
        };

        let special: Vec<bool> = types
            .iter()
            .map(|&t| t == TOKEN_TYPE_CONTROL || t == TOKEN_TYPE_USER_DEFINED)
            .collect();
        let added: Vec<AddedToken> = pieces
            .iter()
            .zip(&special)
            .filter(|(_, &s)| s)
            .map(|(p, _)| AddedToken::from(p.clone(), true))
            .collect();
        inner
            .add_special_tokens(added)
            .map_err(|e| EngineError::Tokenizer(format!("cannot add special tokens: {e}")))?;
        if let Some(path) = override_json {
            inner = tokenizers::Tokenizer::from_file(path).map_err(|e| {
                EngineError::Tokenizer(format!("cannot load {}: {e}", path.display()))
            })?;
        }

        let bytes = pieces
            .iter()
            .zip(&types)
            .map(|(p, &t)| token_piece_bytes(kind, p, t))
            .collect();
        let by_piece = pieces
            .iter()
            .enumerate()
            .map(|(i, p)| (p.clone(), i as u32))
            .collect();
        Ok(Tokenizer {
            inner,
            kind,
            pieces,
            bytes,
            special,
            by_piece,
            bos,
            eos,
            add_bos,
        })
    }

    pub fn kind(&self) -> VocabKind {
        self.kind
    }

    pub fn vocab_size(&self) -> usize {
        self.pieces.len()
    }

    /// Encodes text; special tokens written in the text become their single ids. Adds no BOS.
    pub fn encode(&self, text: &str) -> Result<Vec<u32>> {
        let enc = self
            .inner
            .encode_fast(text, false)
            .map_err(|e| EngineError::Tokenizer(format!("cannot encode: {e}")))?;
        Ok(enc.get_ids().to_vec())
    }

    /// Decodes ids to text, keeping special tokens' text (lossy only for incomplete UTF-8).
    pub fn decode(&self, ids: &[u32]) -> String {
        let mut out = Vec::new();
        for &id in ids {
            out.extend_from_slice(&self.display_bytes(id));
        }
        String::from_utf8_lossy(&out).into_owned()
    }

    /// The bytes a token stands for; a special token's bytes are empty (see [`Self::piece`]).
    pub fn token_bytes(&self, id: u32) -> &[u8] {
        self.bytes
            .get(id as usize)
            .map(|b| b.as_slice())
            .unwrap_or(&[])
    }

    /// The bytes to show for a token: its text for special tokens, its bytes otherwise.
    pub fn display_bytes(&self, id: u32) -> Vec<u8> {
        if self.is_special(id) {
            self.piece(id).unwrap_or("").as_bytes().to_vec()
        } else {
            self.token_bytes(id).to_vec()
        }
    }

    pub fn is_special(&self, id: u32) -> bool {
        self.special.get(id as usize).copied().unwrap_or(false)
    }

    /// The token's text as stored in the vocabulary.
    pub fn piece(&self, id: u32) -> Option<&str> {
        self.pieces.get(id as usize).map(|s| s.as_str())
    }

    /// The id of a token given its vocabulary text (e.g. `<|im_end|>`).
    pub fn token_id(&self, piece: &str) -> Option<u32> {
        self.by_piece.get(piece).copied()
    }

    /// The underlying Hugging Face tokenizer, for callers that need offsets or batch encoding.
    pub fn hf(&self) -> &tokenizers::Tokenizer {
        &self.inner
    }
}

/// Streams decoded text: tokens arrive one at a time, text leaves only as complete UTF-8.
#[derive(Default)]
pub struct TextStream {
    pending: Vec<u8>,
}

impl TextStream {
    /// Adds a token's bytes and returns the text that is now complete.
    pub fn push(&mut self, bytes: &[u8]) -> String {
        self.pending.extend_from_slice(bytes);
        let valid = match std::str::from_utf8(&self.pending) {
            Ok(s) => s.len(),
            Err(e) if e.error_len().is_some() => {
                // Invalid (not merely incomplete) bytes: emit them lossily rather than stall.
                let text = String::from_utf8_lossy(&self.pending).into_owned();
                self.pending.clear();
                return text;
            }
            Err(e) => e.valid_up_to(),
        };
        let text = String::from_utf8(self.pending[..valid].to_vec()).expect("checked above");
        self.pending.drain(..valid);
        text
    }

    /// Whatever is left at the end of generation (an incomplete character, shown lossily).
    pub fn finish(&mut self) -> String {
        let text = String::from_utf8_lossy(&self.pending).into_owned();
        self.pending.clear();
        text
    }
}

fn byte_level_bpe(
    pieces: &[String],
    merges: &[String],
    pre: &str,
) -> Result<tokenizers::Tokenizer> {
    let vocab: Vocab = pieces
        .iter()
        .enumerate()
        .map(|(i, t)| (t.clone(), i as u32))
        .collect();
    let merges = merges
        .iter()
        .map(|m| {
            m.split_once(' ')
                .map(|(a, b)| (a.to_owned(), b.to_owned()))
                .ok_or_else(|| EngineError::Tokenizer(format!("malformed merge `{m}`")))
        })
        .collect::<Result<Vec<_>>>()?;
    let ignore_merges = matches!(pre, "llama-bpe" | "llama3" | "smaug-bpe");
    let bpe = BPE::builder()
        .vocab_and_merges(vocab, merges)
        .ignore_merges(ignore_merges)
        .build()
        .map_err(|e| EngineError::Tokenizer(format!("cannot build BPE: {e}")))?;
    let mut tok = tokenizers::Tokenizer::new(bpe);
    // The regexes llama.cpp uses for these pre-tokenizer names (llama-vocab.cpp), expressed as
    // the Hugging Face pre-tokenizers the models ship in their tokenizer.json.
    const LLAMA3: &str = r"(?i:'s|'t|'re|'ve|'m|'ll|'d)|[^\r\n\p{L}\p{N}]?\p{L}+|\p{N}{1,3}| ?[^\s\p{L}\p{N}]+[\r\n]*|\s*[\r\n]+|\s+(?!\S)|\s+";
    const QWEN2: &str = r"(?i:'s|'t|'re|'ve|'m|'ll|'d)|[^\r\n\p{L}\p{N}]?\p{L}+|\p{N}| ?[^\s\p{L}\p{N}]+[\r\n]*|\s*[\r\n]+|\s+(?!\S)|\s+";
    let split = |regex: &str| -> Result<PreTokenizerWrapper> {
        let split = Split::new(
            SplitPattern::Regex(regex.into()),
            SplitDelimiterBehavior::Isolated,
            false,
        )
        .map_err(|e| EngineError::Tokenizer(format!("bad pre-tokenizer regex: {e}")))?;
        Ok(PreSequence::new(vec![
            split.into(),
            ByteLevel::new(false, false, false).into(),
        ])
        .into())
    };
    let pre_tokenizer: PreTokenizerWrapper = match pre {
        "smollm" | "starcoder" | "refact" => PreSequence::new(vec![
            Digits::new(true).into(),
            ByteLevel::new(false, true, true).into(),
        ])
        .into(),
        "llama-bpe" | "llama3" | "smaug-bpe" | "dbrx" => split(LLAMA3)?,
        "qwen2" | "deepseek-r1-qwen" | "qwen35" => {
            tok.with_normalizer(Some(NormalizerWrapper::from(NFC)))
                .map_err(|e| EngineError::Tokenizer(format!("cannot set normalizer: {e}")))?;
            split(QWEN2)?
        }
        _ => ByteLevel::new(false, true, true).into(),
    };
    tok.with_pre_tokenizer(Some(pre_tokenizer));
    tok.with_decoder(Some(ByteLevelDecoder::default()));
    Ok(tok)
}

fn sentencepiece_bpe(
    pieces: &[String],
    scores: &[f32],
    types: &[i64],
    unk: Option<String>,
    add_space_prefix: bool,
) -> Result<tokenizers::Tokenizer> {
    if scores.len() != pieces.len() {
        return Err(EngineError::Tokenizer(format!(
            "tokenizer.ggml.scores has {} entries for {} tokens",
            scores.len(),
            pieces.len()
        )));
    }
    let index: HashMap<&str, u32> = pieces
        .iter()
        .enumerate()
        .map(|(i, p)| (p.as_str(), i as u32))
        .collect();
    // (left, right, score of the merged piece, ids for a stable order)
    let mut merges: Vec<(u32, u32, f32)> = Vec::new();
    for (id, piece) in pieces.iter().enumerate() {
        if types[id] != TOKEN_TYPE_NORMAL {
            continue;
        }
        let mut local: Vec<(u32, u32)> = piece
            .char_indices()
            .skip(1)
            .filter_map(|(at, _)| {
                let (l, r) = piece.split_at(at);
                Some((*index.get(l)?, *index.get(r)?))
            })
            .collect();
        local.sort_unstable();
        merges.extend(local.into_iter().map(|(l, r)| (l, r, scores[id])));
    }
    merges.sort_by(|a, b| b.2.total_cmp(&a.2));
    let merges: Vec<(String, String)> = merges
        .into_iter()
        .map(|(l, r, _)| (pieces[l as usize].clone(), pieces[r as usize].clone()))
        .collect();
    let vocab: Vocab = pieces
        .iter()
        .enumerate()
        .map(|(i, t)| (t.clone(), i as u32))
        .collect();
    let mut builder = BPE::builder()
        .vocab_and_merges(vocab, merges)
        .byte_fallback(true)
        .fuse_unk(true);
    if let Some(unk) = unk {
        builder = builder.unk_token(unk);
    }
    let bpe = builder
        .build()
        .map_err(|e| EngineError::Tokenizer(format!("cannot build BPE: {e}")))?;
    let mut tok = tokenizers::Tokenizer::new(bpe);
    let replace = Replace::new(" ", "▁")
        .map_err(|e| EngineError::Tokenizer(format!("cannot build normalizer: {e}")))?;
    let normalizer: NormalizerWrapper = if add_space_prefix {
        tokenizers::normalizers::Sequence::new(vec![
            Prepend::new("▁".into()).into(),
            replace.into(),
        ])
        .into()
    } else {
        replace.into()
    };
    tok.with_normalizer(Some(normalizer))
        .map_err(|e| EngineError::Tokenizer(format!("cannot set normalizer: {e}")))?;
    let space = tokenizers::decoders::DecoderWrapper::from(
        tokenizers::normalizers::replace::Replace::new("▁", " ")
            .map_err(|e| EngineError::Tokenizer(format!("cannot build decoder: {e}")))?,
    );
    tok.with_decoder(Some(DecoderSequence::new(vec![
        space,
        ByteFallback::new().into(),
        Fuse::new().into(),
    ])));
    Ok(tok)
}

/// The bytes one vocabulary entry stands for.
fn token_piece_bytes(kind: VocabKind, piece: &str, token_type: i64) -> Vec<u8> {
    if token_type == TOKEN_TYPE_CONTROL {
        return Vec::new();
    }
    match kind {
        VocabKind::ByteLevelBpe => {
            if token_type == TOKEN_TYPE_USER_DEFINED {
                return piece.as_bytes().to_vec();
            }
            let table = byte_level_inverse();
            piece
                .chars()
                .map(|c| table.get(&c).copied())
                .collect::<Option<Vec<u8>>>()
                // A piece outside the byte alphabet is literal text (some added tokens).
                .unwrap_or_else(|| piece.as_bytes().to_vec())
        }
        VocabKind::SentencePiece => {
            if token_type == TOKEN_TYPE_BYTE {
                if let Some(hex) = piece.strip_prefix("<0x").and_then(|p| p.strip_suffix('>')) {
                    if let Ok(b) = u8::from_str_radix(hex, 16) {
                        return vec![b];
                    }
                }
            }
            piece.replace('▁', " ").into_bytes()
        }
    }
}

/// GPT-2's byte-to-unicode table, inverted: printable bytes map to themselves, the others to
/// code points from 256 up, in byte order.
fn byte_level_inverse() -> &'static HashMap<char, u8> {
    static TABLE: std::sync::OnceLock<HashMap<char, u8>> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let printable =
            |b: u8| (b'!'..=b'~').contains(&b) || (0xA1..=0xAC).contains(&b) || b >= 0xAE;
        let mut next = 256u32;
        (0..=255u8)
            .map(|b| {
                let c = if printable(b) {
                    b as u32
                } else {
                    next += 1;
                    next - 1
                };
                (char::from_u32(c).expect("valid code point"), b)
            })
            .collect()
    })
}
