//! llama.cpp's recorded answers (`tests/fixtures/llama-cpp/*.json`, written by
//! `scripts/llama-cpp-reference.py`) and how closely a forward pass agrees with them.

use serde::Deserialize;
use std::path::{Path, PathBuf};

/// One text of a fixture: its tokens (BOS first), for every prefix the top-10 next tokens
/// with their log-probabilities, and (tiny models) llama.cpp's greedy continuation.
#[derive(Deserialize)]
pub struct ReferenceCase {
    pub text: String,
    pub tokens: Vec<u32>,
    pub next: Vec<ReferenceNext>,
    #[serde(default)]
    pub greedy: Option<Greedy>,
}

#[derive(Deserialize)]
pub struct ReferenceNext {
    pub ids: Vec<u32>,
    pub logprobs: Vec<f64>,
}

impl ReferenceNext {
    /// How far llama.cpp's first choice is ahead of its second, in nats.
    pub fn margin(&self) -> f64 {
        match self.logprobs.as_slice() {
            [a, b, ..] => a - b,
            _ => f64::INFINITY,
        }
    }
}

/// The tokens llama.cpp picks greedily after a text, and its top-10 at each step.
#[derive(Deserialize)]
pub struct Greedy {
    pub ids: Vec<u32>,
    pub next: Vec<ReferenceNext>,
}

#[derive(Deserialize)]
pub struct ReferenceFixture {
    pub model_sha256: String,
    pub llama_cpp: String,
    pub cases: Vec<ReferenceCase>,
}

pub fn fixture_path(file: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/llama-cpp")
        .join(file)
}

pub fn read_fixture(file: &str) -> ReferenceFixture {
    let path = fixture_path(file);
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

pub fn log_softmax(logits: &[f32]) -> Vec<f64> {
    let max = logits.iter().cloned().fold(f32::NEG_INFINITY, f32::max) as f64;
    let z: f64 = logits.iter().map(|&x| (x as f64 - max).exp()).sum();
    let log_z = z.ln() + max;
    logits.iter().map(|&x| x as f64 - log_z).collect()
}

pub fn argmax(v: &[f64]) -> u32 {
    (0..v.len())
        .max_by(|&i, &j| v[i].total_cmp(&v[j]))
        .unwrap_or(0) as u32
}

/// How our next-token distributions differ from llama.cpp's over a fixture.
#[derive(Debug, Default)]
pub struct Agreement {
    pub positions: usize,
    /// Positions whose most likely token is llama.cpp's most likely token.
    pub same_top1: usize,
    /// Positions where they differ although llama.cpp's first two are more than the clear
    /// margin apart (a clear preference, not a near tie that rounding may flip).
    pub clear_top1_misses: usize,
    /// The first of those: (case, position, our top-1, llama.cpp's, its margin).
    pub first_clear_miss: Option<(usize, usize, u32, u32, f64)>,
    /// Over llama.cpp's top 10 at every position: largest and mean absolute log-probability
    /// difference.
    pub max_diff: f64,
    pub mean_diff: f64,
}

/// How the next-token distributions of `logits` (the last position's logits for a prefix)
/// agree with llama.cpp's at every prefix of the fixture's texts; a top-1 miss counts as
/// clear where llama.cpp's top-2 margin exceeds `clear_margin` nats.
pub fn agreement(
    name: &str,
    fixture: &ReferenceFixture,
    clear_margin: f64,
    mut logits: impl FnMut(&[u32]) -> Vec<f32>,
) -> Agreement {
    let mut a = Agreement::default();
    let mut diffs = 0usize;
    for (c, case) in fixture.cases.iter().enumerate() {
        for (k, next) in case.next.iter().enumerate() {
            let lp = log_softmax(&logits(&case.tokens[..k + 1]));
            let top = argmax(&lp);
            a.positions += 1;
            if top == next.ids[0] {
                a.same_top1 += 1;
            } else if next.margin() > clear_margin {
                a.clear_top1_misses += 1;
                a.first_clear_miss
                    .get_or_insert((c, k, top, next.ids[0], next.margin()));
            }
            for (&t, &want) in next.ids.iter().zip(&next.logprobs) {
                let d = (lp[t as usize] - want).abs();
                a.max_diff = a.max_diff.max(d);
                a.mean_diff += d;
                diffs += 1;
            }
        }
    }
    a.mean_diff /= diffs.max(1) as f64;
    eprintln!(
        "{name} vs llama.cpp: top-1 {}/{} (clear misses {}), |Δ log p| over the top 10: mean {:.5}, max {:.5}",
        a.same_top1, a.positions, a.clear_top1_misses, a.mean_diff, a.max_diff
    );
    a
}
