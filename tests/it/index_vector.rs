//! `retask::index::VectorIndex`: search results, persistence and the checks that keep bad
//! vectors and mismatched indexes out.

use rand::{rngs::StdRng, Rng, SeedableRng};
use retask::index::{
    sidecar_path, IndexError, IndexOptions, IndexSpec, Precision, SearchMode, VectorIndex,
};
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct Doc {
    name: String,
}

fn spec(dim: usize) -> IndexSpec {
    IndexSpec {
        embedder_id: "test-embedder".into(),
        dim,
    }
}

fn random_unit_vectors(count: usize, dim: usize, seed: u64) -> Vec<Vec<f32>> {
    let mut rng = StdRng::seed_from_u64(seed);
    (0..count)
        .map(|_| {
            let v: Vec<f32> = (0..dim).map(|_| rng.random_range(-1.0f32..1.0)).collect();
            let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
            v.into_iter().map(|x| x / norm).collect()
        })
        .collect()
}

fn build(count: usize, dim: usize, options: IndexOptions) -> (VectorIndex<Doc>, Vec<Vec<f32>>) {
    let vectors = random_unit_vectors(count, dim, 7);
    let mut index = VectorIndex::new(spec(dim), options).unwrap();
    let items = vectors
        .iter()
        .enumerate()
        .map(|(i, v)| {
            (
                Doc {
                    name: format!("doc-{i}"),
                },
                v.clone(),
            )
        })
        .collect();
    index.extend(items).unwrap();
    (index, vectors)
}

/// Brute-force top-k by cosine, for comparison.
fn brute_force(vectors: &[Vec<f32>], query: &[f32], k: usize) -> Vec<u64> {
    let mut scored: Vec<(f32, u64)> = vectors
        .iter()
        .enumerate()
        .map(|(i, v)| (v.iter().zip(query).map(|(a, b)| a * b).sum(), i as u64))
        .collect();
    scored.sort_by(|a, b| b.0.total_cmp(&a.0));
    scored.into_iter().take(k).map(|(_, key)| key).collect()
}

#[test]
fn a_documents_own_vector_finds_it_first_in_both_modes() {
    let (index, vectors) = build(500, 32, IndexOptions::default());
    assert_eq!(index.len(), 500);
    for mode in [SearchMode::Exact, SearchMode::Approximate] {
        for key in [0usize, 123, 499] {
            let hits = index.search_with(&vectors[key], 3, mode).unwrap();
            assert_eq!(hits.len(), 3);
            assert_eq!(hits[0].key, key as u64, "{mode:?}");
            assert_eq!(hits[0].document.name, format!("doc-{key}"));
            assert!(
                (hits[0].score - 1.0).abs() < 1e-5,
                "self-similarity {}",
                hits[0].score
            );
            assert!(hits[0].score >= hits[1].score && hits[1].score >= hits[2].score);
        }
    }
}

#[test]
fn exact_search_matches_brute_force() {
    let (index, vectors) = build(300, 16, IndexOptions::default());
    for query in random_unit_vectors(20, 16, 99) {
        let keys: Vec<u64> = index
            .search_with(&query, 5, SearchMode::Exact)
            .unwrap()
            .iter()
            .map(|h| h.key)
            .collect();
        assert_eq!(keys, brute_force(&vectors, &query, 5));
    }
}

#[test]
fn save_then_load_returns_identical_results() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("nested/db.usearch");
    // Small exact threshold so the loaded index answers through HNSW, which must survive too.
    let (index, _) = build(
        400,
        24,
        IndexOptions {
            exact_up_to: 100,
            ..IndexOptions::default()
        },
    );
    index.save(&path).unwrap();
    assert!(path.exists() && sidecar_path(&path).exists());
    let loaded = VectorIndex::<Doc>::load(&path, &spec(24)).unwrap();
    assert_eq!(loaded.documents(), index.documents());
    for query in random_unit_vectors(25, 24, 5) {
        let before: Vec<(u64, f32)> = index
            .search(&query, 3)
            .unwrap()
            .iter()
            .map(|h| (h.key, h.score))
            .collect();
        let after: Vec<(u64, f32)> = loaded
            .search(&query, 3)
            .unwrap()
            .iter()
            .map(|h| (h.key, h.score))
            .collect();
        assert_eq!(before, after);
    }
    // Saving again over the existing files replaces them and leaves no temporary files.
    loaded.save(&path).unwrap();
    let names: Vec<String> = std::fs::read_dir(path.parent().unwrap())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names.len(), 2, "{names:?}");
}

#[test]
fn wrong_dimensions_are_errors_not_crashes() {
    let (mut index, _) = build(10, 8, IndexOptions::default());
    let err = index
        .add(
            Doc {
                name: "short".into(),
            },
            &[0.5; 7],
        )
        .unwrap_err();
    assert!(
        matches!(
            err,
            IndexError::DimensionMismatch {
                expected: 8,
                got: 7,
                ..
            }
        ),
        "{err}"
    );
    let err = index.search(&[0.5; 9], 3).unwrap_err();
    assert!(
        matches!(
            err,
            IndexError::DimensionMismatch {
                expected: 8,
                got: 9,
                ..
            }
        ),
        "{err}"
    );
    assert!(index.search(&[], 3).is_err());
    // A batch with one bad vector adds nothing.
    let items = vec![
        (Doc { name: "ok".into() }, vec![0.1; 8]),
        (Doc { name: "bad".into() }, vec![0.1; 3]),
    ];
    assert!(index.extend(items).is_err());
    assert_eq!(index.len(), 10);
}

#[test]
fn non_finite_values_are_rejected() {
    let (mut index, _) = build(10, 4, IndexOptions::default());
    let err = index
        .add(Doc { name: "nan".into() }, &[0.1, f32::NAN, 0.1, 0.1])
        .unwrap_err();
    assert!(
        matches!(err, IndexError::NonFinite { position: 1 }),
        "{err}"
    );
    assert!(index.search(&[f32::INFINITY, 0.0, 0.0, 0.0], 1).is_err());
}

#[test]
fn loading_a_missing_index_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let err = VectorIndex::<Doc>::load(&dir.path().join("absent.usearch"), &spec(4))
        .err()
        .unwrap();
    assert!(matches!(err, IndexError::Missing { .. }), "{err}");
    assert!(err.to_string().contains("retask index build"), "{err}");
}

#[test]
fn an_index_from_another_embedder_or_dimension_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("db.usearch");
    build(20, 8, IndexOptions::default()).0.save(&path).unwrap();
    for expected in [
        IndexSpec {
            embedder_id: "other-model".into(),
            dim: 8,
        },
        spec(16),
    ] {
        let err = VectorIndex::<Doc>::load(&path, &expected).err().unwrap();
        assert!(matches!(err, IndexError::EmbedderMismatch { .. }), "{err}");
        let message = err.to_string();
        assert!(
            message.contains("test-embedder") && message.contains(&expected.embedder_id),
            "{message}"
        );
    }
}

#[test]
fn an_index_file_that_does_not_match_its_sidecar_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a.usearch"), dir.path().join("b.usearch"));
    build(20, 8, IndexOptions::default()).0.save(&a).unwrap();
    build(21, 8, IndexOptions::default()).0.save(&b).unwrap();
    // a's sidecar with b's vectors, as an interrupted overwrite could leave them.
    std::fs::copy(&b, &a).unwrap();
    let err = VectorIndex::<Doc>::load(&a, &spec(8)).err().unwrap();
    assert!(matches!(err, IndexError::Corrupt { .. }), "{err}");
}

#[test]
fn half_precision_storage_keeps_the_ranking() {
    let (index, vectors) = build(
        200,
        32,
        IndexOptions {
            precision: Precision::F16,
            ..IndexOptions::default()
        },
    );
    let hits = index.search(&vectors[42], 3).unwrap();
    assert_eq!(hits[0].key, 42);
    assert!((hits[0].score - 1.0).abs() < 1e-2);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("half.usearch");
    index.save(&path).unwrap();
    assert_eq!(
        VectorIndex::<Doc>::load(&path, &spec(32))
            .unwrap()
            .search(&vectors[42], 1)
            .unwrap()[0]
            .key,
        42
    );
}

#[test]
fn small_and_empty_collections() {
    let mut index = VectorIndex::<Doc>::new(spec(3), IndexOptions::default()).unwrap();
    assert!(index.search(&[1.0, 0.0, 0.0], 3).unwrap().is_empty());
    // One at a time, past the initial capacity.
    for i in 0..100 {
        let angle = i as f32 / 100.0;
        index
            .add(
                Doc {
                    name: format!("{i}"),
                },
                &[angle.cos(), angle.sin(), 0.0],
            )
            .unwrap();
    }
    let hits = index.search(&[1.0, 0.0, 0.0], 500).unwrap();
    assert_eq!(hits.len(), 100);
    assert_eq!(hits[0].key, 0);
}
