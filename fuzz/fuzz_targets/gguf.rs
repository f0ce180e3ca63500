//! Everything the bytes of a GGUF file reach when a model is opened and run: the header
//! parser (counts, strings, nested arrays, tensor descriptors, alignment), the tensor bounds
//! checks, the tokenizer rebuilt from the metadata, the model loader's shape and
//! hyper-parameter checks, and a short generation on whatever loads.
//!
//! An input that starts with the GGUF magic is a whole file. Any other input is a list of
//! edits to a valid tiny model (`tests/it/support/tiny_gguf.rs`): five bytes each, a
//! position (little-endian u32, modulo the file's length) and the byte to put there, and a
//! trailing two bytes, if any, cut the file to that length (modulo). Edits reach the checks
//! deep in the loader that random files never get past the header to.
//!
//! A panic, an abort (out-of-memory included) or a sanitizer report is a finding.

#![no_main]

use libfuzzer_sys::fuzz_target;
use retask::engine::gguf::GgufFile;
use retask::engine::llm::LoadOptions;
use retask::engine::{
    GenerateOptions, GenerateRequest, Llm, Prompt, SamplingOptions, TextGenerator,
};
use std::path::Path;
use std::sync::OnceLock;

#[path = "../../tests/it/support/tiny_gguf.rs"]
#[allow(dead_code)]
mod tiny_gguf;

fn base() -> &'static [u8] {
    static BASE: OnceLock<Vec<u8>> = OnceLock::new();
    BASE.get_or_init(|| {
        retask::engine::configure_threads(1);
        tiny_gguf::TinyGguf::llama().to_bytes()
    })
}

fn file_from(data: &[u8]) -> Vec<u8> {
    let base = base();
    if data.starts_with(b"GGUF") {
        return data.to_vec();
    }
    let mut file = base.to_vec();
    let mut edits = data.chunks_exact(5);
    for edit in &mut edits {
        let at = u32::from_le_bytes([edit[0], edit[1], edit[2], edit[3]]) as usize;
        let len = file.len();
        file[at % len] = edit[4];
    }
    if let [a, b, ..] = *edits.remainder() {
        let cut = u16::from_le_bytes([a, b]) as usize;
        file.truncate(cut % (file.len() + 1));
    }
    file
}

fn greedy(max_tokens: usize) -> GenerateOptions {
    GenerateOptions {
        max_tokens,
        sampling: SamplingOptions::greedy(),
        ..GenerateOptions::default()
    }
}

fuzz_target!(|data: &[u8]| {
    let bytes = file_from(data);
    let Ok(gguf) = GgufFile::from_bytes(Path::new("fuzz.gguf"), bytes) else {
        return;
    };
    let options = LoadOptions {
        prefix_cache_entries: 0,
        ..LoadOptions::default()
    };
    let Ok(mut llm) = Llm::from_gguf(gguf, "fuzz", &options) else {
        return;
    };
    for prompt in [
        Prompt::Tokens(vec![1, 4, 5]),
        Prompt::Raw("hello world".into()),
    ] {
        let _ = llm.generate(&GenerateRequest {
            prompt,
            options: greedy(2),
        });
    }
});
