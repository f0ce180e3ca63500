//! Vector-index query latency (p50/p99) and recall@3 of the HNSW search against exact search,
//! for 1k, 10k and 100k random unit vectors of 384 dimensions (all-MiniLM-L6-v2's size).
//!
//!     cargo bench --bench index
//!
//! Random vectors are the hard case for a graph index (no cluster structure to exploit), so
//! the recall here is a floor for real sentence embeddings.

use rand::{rngs::StdRng, Rng, SeedableRng};
use retask::index::{IndexOptions, IndexSpec, SearchMode, VectorIndex};
use std::time::Instant;

const DIM: usize = 384;
const SIZES: [usize; 3] = [1_000, 10_000, 100_000];
const QUERIES: usize = 1_000;
const K: usize = 3;
/// HNSW candidate-list sizes to try: usearch's default first.
const EXPANSIONS: [usize; 3] = [64, 256, 1024];

fn main() {
    println!("| vectors | build (s) | search | p50 (µs) | p99 (µs) | recall@{K} |");
    println!("|---:|---:|---|---:|---:|---:|");
    for size in SIZES {
        let vectors = random_unit_vectors(size, 1);
        let queries = random_unit_vectors(QUERIES, 2);
        let spec = IndexSpec {
            embedder_id: "random".into(),
            dim: DIM,
        };
        let mut index = VectorIndex::new(spec, IndexOptions::default()).unwrap();
        let start = Instant::now();
        index
            .extend(
                vectors
                    .into_iter()
                    .enumerate()
                    .map(|(i, v)| (i as u32, v))
                    .collect(),
            )
            .unwrap();
        let build = start.elapsed().as_secs_f64();

        let (latency, exact_keys) = measure(&index, &queries, SearchMode::Exact);
        println!(
            "| {size} | {build:.1} | exact | {:.0} | {:.0} | 1 |",
            percentile(&latency, 0.50),
            percentile(&latency, 0.99)
        );
        for expansion in EXPANSIONS {
            index.set_expansion_search(expansion);
            let (latency, keys) = measure(&index, &queries, SearchMode::Approximate);
            let found: usize = exact_keys
                .iter()
                .zip(&keys)
                .map(|(truth, got)| got.iter().filter(|k| truth.contains(k)).count())
                .sum();
            println!(
                "| | | HNSW ef={expansion} | {:.0} | {:.0} | {:.3} |",
                percentile(&latency, 0.50),
                percentile(&latency, 0.99),
                found as f64 / (QUERIES * K) as f64
            );
        }
    }
}

fn random_unit_vectors(count: usize, seed: u64) -> Vec<Vec<f32>> {
    let mut rng = StdRng::seed_from_u64(seed);
    (0..count)
        .map(|_| {
            let v: Vec<f32> = (0..DIM).map(|_| rng.random_range(-1.0f32..1.0)).collect();
            let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
            v.into_iter().map(|x| x / norm).collect()
        })
        .collect()
}

/// Per-query latencies in microseconds and the keys each query returned.
fn measure(
    index: &VectorIndex<u32>,
    queries: &[Vec<f32>],
    mode: SearchMode,
) -> (Vec<f64>, Vec<Vec<u64>>) {
    let _ = index.search_with(&queries[0], K, mode).unwrap(); // warm-up
    queries
        .iter()
        .map(|query| {
            let start = Instant::now();
            let hits = index.search_with(query, K, mode).unwrap();
            (
                start.elapsed().as_secs_f64() * 1e6,
                hits.iter().map(|h| h.key).collect(),
            )
        })
        .unzip()
}

fn percentile(samples: &[f64], p: f64) -> f64 {
    let mut sorted = samples.to_vec();
    sorted.sort_by(f64::total_cmp);
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}
