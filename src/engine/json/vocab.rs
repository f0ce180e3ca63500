//! The model's vocabulary as the grammar engine sees it: a `toktrie` trie over every token's
//! bytes, and a [`TokenizerEnv`] that tokenizes the bytes the grammar forces.
//!
//! Which tokens are text and which are markers is decided by their bytes, not by the GGUF
//! token type: a token that stands for text (its [`Tokenizer::token_bytes`] are non-empty) goes
//! into the trie as those bytes, so the grammar may use it. This matters for Gemma, whose
//! "user-defined" tokens include `\n`, runs of spaces and tabs, and HTML tags: they are
//! ordinary text to the model. Control tokens (`<|im_end|>`, `<end_of_turn>`, `<eos>`) have no
//! text; they go in under toktrie's special-token convention, `0xFF` followed by their name,
//! which no JSON text can contain. Ids the model's output head has beyond the tokenizer's
//! vocabulary get placeholder special names (`0xFF <[id]>`), so they are never allowed.

use crate::engine::tokenizer::Tokenizer;
use toktrie::{TokRxInfo, TokTrie, TokenId, TokenizerEnv};

/// The most ids and the longest token (in bytes) `toktrie` can hold.
const MAX_VOCAB: usize = 1 << 21;
const MAX_TOKEN_BYTES: usize = 1024;

/// The bytes token `id` has in the trie: its text, or `0xFF` + its name for a marker.
pub fn trie_token_bytes(tokenizer: &Tokenizer, id: u32) -> Vec<u8> {
    let text = tokenizer.token_bytes(id);
    if !text.is_empty() {
        return text.to_vec();
    }
    let name = match tokenizer.piece(id) {
        Some(piece) if !piece.is_empty() => piece.to_owned(),
        _ => format!("<[{id}]>"),
    };
    let mut bytes = Vec::with_capacity(name.len() + 1);
    bytes.push(TokTrie::SPECIAL_TOKEN_MARKER);
    bytes.extend_from_slice(name.as_bytes());
    bytes
}

/// A tokenizer environment for llguidance: the trie plus the model's own encoder.
pub struct EngineTokEnv {
    trie: TokTrie,
    encoder: tokenizers::Tokenizer,
    canonical: bool,
}

impl EngineTokEnv {
    /// Builds the trie for a model whose output head has `vocab_size` ids (at least the
    /// tokenizer's vocabulary) and whose generation ends at `stop_tokens` (EOS first).
    pub fn new(
        tokenizer: &Tokenizer,
        stop_tokens: &[u32],
        vocab_size: usize,
    ) -> Result<Self, String> {
        if vocab_size < tokenizer.vocab_size() {
            return Err(format!(
                "the model's vocabulary ({vocab_size} ids) is smaller than its tokenizer's ({})",
                tokenizer.vocab_size()
            ));
        }
        let Some(&eos) = stop_tokens.first() else {
            return Err(
                "the model has no end-of-sequence or end-of-turn token, so a \
                        constrained document could never end"
                    .into(),
            );
        };
        if let Some(&bad) = stop_tokens.iter().find(|&&t| t as usize >= vocab_size) {
            return Err(format!(
                "stop token {bad} is outside the vocabulary ({vocab_size} ids)"
            ));
        }
        // toktrie asserts (panics) past these: its nodes hold 1024 parents and ids of 22 bits.
        if vocab_size > MAX_VOCAB {
            return Err(format!(
                "the vocabulary has {vocab_size} ids; the grammar engine handles at most {MAX_VOCAB}"
            ));
        }
        let words: Vec<Vec<u8>> = (0..vocab_size as u32)
            .map(|id| trie_token_bytes(tokenizer, id))
            .collect();
        if let Some(id) = words.iter().position(|w| w.len() > MAX_TOKEN_BYTES) {
            return Err(format!(
                "token {id} is {} bytes long; the grammar engine handles tokens of at most \
                 {MAX_TOKEN_BYTES} bytes",
                words[id].len()
            ));
        }
        let info = TokRxInfo {
            vocab_size: vocab_size as u32,
            tok_eos: eos,
            tok_bos: tokenizer.bos,
            tok_pad: None,
            tok_unk: None,
            tok_end_of_turn: stop_tokens.get(1).copied(),
        };
        let trie = TokTrie::from(&info, &words).with_eos_tokens(stop_tokens);
        let mut env = EngineTokEnv {
            trie,
            encoder: tokenizer.hf().clone(),
            canonical: true,
        };
        // llguidance forces tokens by tokenizing the forced bytes, which is only right if the
        // encoder maps a fragment to tokens whose bytes are that fragment (a tokenizer that
        // prepends a space to every input does not). Otherwise fall back to greedy tokens and
        // tell llguidance not to rely on them.
        env.canonical = ["{\"", "\": ", "name", " 12", "\n  "]
            .iter()
            .all(|probe| env.trie.decode(&env.encode_text(probe)) == probe.as_bytes());
        Ok(env)
    }

    /// Encodes text with the model's tokenizer; `None` when the encoder fails or turns text
    /// into a marker token (special-token names written in the text).
    fn try_encode(&self, text: &str) -> Option<Vec<TokenId>> {
        let encoding = self.encoder.encode_fast(text, false).ok()?;
        let ids = encoding.get_ids();
        if ids.iter().any(|&t| self.trie.is_special_token(t)) {
            return None;
        }
        Some(ids.to_vec())
    }

    fn encode_text(&self, text: &str) -> Vec<TokenId> {
        self.try_encode(text)
            .unwrap_or_else(|| self.trie.greedy_tokenize(text.as_bytes()))
    }
}

impl TokenizerEnv for EngineTokEnv {
    fn tok_trie(&self) -> &TokTrie {
        &self.trie
    }

    fn tokenize_bytes(&self, s: &[u8]) -> Vec<TokenId> {
        if !self.canonical {
            return self.trie.greedy_tokenize(s);
        }
        // Invalid UTF-8 (a forced fragment that ends inside a character) is tokenized
        // greedily by bytes; the rest by the model's tokenizer.
        self.trie
            .tokenize_with_greedy_fallback(s, |text| self.encode_text(text))
    }

    fn tokenize_is_canonical(&self) -> bool {
        self.canonical
    }
}
