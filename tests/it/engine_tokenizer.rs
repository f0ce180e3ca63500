//! Our tokenizers against llama.cpp's, string for string: 220 GoalStep step descriptions and 50
//! strings that stress a tokenizer (whitespace runs, other scripts, emoji, code), tokenized
//! once by llama.cpp's llama-server (`scripts/llama-cpp-reference.py --tokenize`, fixtures in
//! tests/fixtures/llama-cpp/*-tokens.json with the model file's sha256), BOS as each model's
//! metadata says. CI checks agreement without building llama.cpp.

use crate::support::models::{llm, model_path, GEMMA3, SMOLLM2};
use retask::engine::Prompt;
use std::path::Path;

#[derive(serde::Deserialize)]
struct TokenCase {
    text: String,
    tokens: Vec<u32>,
}

#[derive(serde::Deserialize)]
struct TokenFixture {
    model_sha256: String,
    cases: Vec<TokenCase>,
}

fn check(id: &str, file: &str) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/llama-cpp")
        .join(file);
    let fixture: TokenFixture =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(
        retask::eval::sha256_file(&model_path(id)).unwrap(),
        fixture.model_sha256,
        "{} was recorded from another model file",
        path.display()
    );
    assert_eq!(fixture.cases.len(), 270);
    let llm = llm(id);
    let differing: Vec<(&str, Vec<u32>, &[u32])> = fixture
        .cases
        .iter()
        .filter_map(|case| {
            let ours = llm.prompt_tokens(&Prompt::Raw(case.text.clone())).unwrap();
            (ours != case.tokens).then_some((case.text.as_str(), ours, case.tokens.as_slice()))
        })
        .collect();
    assert!(
        differing.is_empty(),
        "{id}: {} of 270 strings tokenize unlike llama.cpp, e.g. {:?}",
        differing.len(),
        &differing[..differing.len().min(3)]
    );
}

#[test]
fn smollm2_tokenizes_270_strings_as_llama_cpp_does() {
    check(SMOLLM2, "smollm2-135m-instruct-tokens.json");
}

#[test]
fn gemma3_tokenizes_270_strings_as_llama_cpp_does() {
    check(GEMMA3, "gemma3-270m-tokens.json");
}
