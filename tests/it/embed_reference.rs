//! The Rust embedder against sentence-transformers: the fixture holds the vectors that
//! `scripts/embed_reference.py fixture` computed from the same model files.

use crate::support::embed::{cosine, default_embedder};
use retask::engine::embed::Embedder;
use serde::Deserialize;

#[derive(Deserialize)]
struct Fixture {
    model_id: String,
    generator: String,
    max_seq_length: usize,
    dim: usize,
    sentences: Vec<String>,
    token_counts: Vec<usize>,
    vectors: Vec<Vec<f32>>,
}

fn fixture() -> Fixture {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/embed/all-minilm-l6-v2.json"
    );
    serde_json::from_str(&std::fs::read_to_string(path).expect("read the fixture"))
        .expect("parse the fixture")
}

#[test]
fn vectors_match_sentence_transformers() {
    let fixture = fixture();
    let embedder = default_embedder(2);
    assert_eq!(embedder.model_id(), fixture.model_id);
    assert_eq!(embedder.dim(), fixture.dim);
    assert_eq!(
        embedder.max_tokens(),
        fixture.max_seq_length,
        "the store's model files imply a different sequence limit than the fixture was made with; \
         re-run scripts/embed_reference.py on the store directory"
    );

    let texts: Vec<&str> = fixture.sentences.iter().map(String::as_str).collect();
    let vectors = embedder.embed(&texts).expect("embed the fixture sentences");
    assert_eq!(vectors.len(), texts.len());
    let mut failures = Vec::new();
    for (i, (ours, reference)) in vectors.iter().zip(&fixture.vectors).enumerate() {
        let similarity = cosine(ours, reference);
        if similarity < 0.999 {
            failures.push(format!(
                "#{i} {:?}: cosine {similarity:.5}",
                fixture.sentences[i]
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "differs from {}:\n{}",
        fixture.generator,
        failures.join("\n")
    );
}

#[test]
fn token_counts_match_the_reference_tokenizer() {
    // Same ids before the model runs: a mismatch here points at tokenisation or truncation
    // rather than the forward pass.
    let fixture = fixture();
    let embedder = default_embedder(1);
    let texts: Vec<&str> = fixture.sentences.iter().map(String::as_str).collect();
    let (ids, truncated) = embedder.tokenize(&texts).expect("tokenise");
    let counts: Vec<usize> = ids.iter().map(Vec::len).collect();
    assert_eq!(counts, fixture.token_counts);
    // Exactly the one over-long sentence is cut, to the limit.
    let long = fixture
        .token_counts
        .iter()
        .position(|&n| n == fixture.max_seq_length)
        .expect("a truncated sentence");
    assert_eq!(truncated, vec![long]);
}
