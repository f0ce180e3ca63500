//! The evaluation pairs: deterministic for a seed, stored inclusion ratios agree with the
//! stored target scenes (recomputed here from the raw JSON, not through the crate's code), and
//! inclusion grows with the level.

use retask::data::build::{derive_pairs, DEFAULT_PAIRS_SEED};
use retask::data::io::to_jsonl;
use retask::data::pairs::LEVELS;
use retask::data::Dataset;
use serde_json::Value;
use std::collections::BTreeSet;

#[test]
fn augmentation_is_deterministic_and_the_committed_pairs_are_current() {
    let data = Dataset::load_default().unwrap();
    let first = to_jsonl(&derive_pairs(&data, DEFAULT_PAIRS_SEED).unwrap());
    let second = to_jsonl(&derive_pairs(&data, DEFAULT_PAIRS_SEED).unwrap());
    assert_eq!(
        first.as_bytes(),
        second.as_bytes(),
        "same seed, different bytes"
    );
    let committed = std::fs::read_to_string(data.layout.pairs()).unwrap();
    assert!(
        first == committed,
        "data/pairs.jsonl is stale; run `retask data build`"
    );
    let other = to_jsonl(&derive_pairs(&data, DEFAULT_PAIRS_SEED + 1).unwrap());
    assert_ne!(first, other, "the seed must change the sampling");
}

#[test]
fn stored_inclusion_ratios_match_the_target_scenes() {
    let text = std::fs::read_to_string(Dataset::default_dir().join("pairs.jsonl")).unwrap();
    let mut checked = 0;
    for line in text.lines() {
        let pair: Value = serde_json::from_str(line).unwrap();
        let names: BTreeSet<&str> = pair["target_scene"]["nodes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|n| n["name"].as_str().unwrap())
            .collect();
        let wanted: Vec<&str> = pair["sequence_objects"]
            .as_array()
            .unwrap()
            .iter()
            .map(|n| n.as_str().unwrap())
            .collect();
        let recomputed = if wanted.is_empty() {
            1.0
        } else {
            wanted.iter().filter(|n| names.contains(*n)).count() as f64 / wanted.len() as f64
        };
        let stored = pair["inclusion_ratio"].as_f64().unwrap();
        assert!(
            (stored - recomputed).abs() < 1e-12,
            "{}: {stored} vs {recomputed}",
            pair["pair_id"]
        );
        checked += 1;
    }
    assert_eq!(checked, 600);
}

#[test]
fn mean_inclusion_increases_with_the_level() {
    let data = Dataset::load_default().unwrap();
    let means: Vec<f64> = LEVELS
        .iter()
        .map(|&level| {
            let at: Vec<f64> = data
                .pairs
                .iter()
                .filter(|p| p.level == level)
                .map(|p| p.inclusion_ratio)
                .collect();
            assert_eq!(at.len(), 100);
            at.iter().sum::<f64>() / at.len() as f64
        })
        .collect();
    for pair in means.windows(2) {
        assert!(pair[0] < pair[1], "level means not increasing: {means:?}");
    }
    assert!(
        (means[5] - 1.0).abs() < 1e-12,
        "all source objects are back at 100%"
    );
    // Per source video too: levels add objects, so no video loses inclusion.
    for id in &data.split.eval {
        let ratios: Vec<f64> = data.pairs_of(id).map(|p| p.inclusion_ratio).collect();
        assert!(
            ratios.windows(2).all(|w| w[0] <= w[1] + 1e-12),
            "{id}: {ratios:?}"
        );
    }
}

#[test]
fn pairs_follow_the_paper_recipe() {
    let data = Dataset::load_default().unwrap();
    for pair in &data.pairs {
        assert_ne!(pair.source_video, pair.target_base_video);
        assert_eq!(pair.sampled_objects.len(), 30 + 10 + 2, "{}", pair.pair_id);
        let expected = (usize::from(pair.level) * pair.source_objects.len() + 50) / 100;
        assert_eq!(
            pair.added_source_objects.len(),
            expected,
            "{}",
            pair.pair_id
        );
        assert!(pair.target_scene.problems().is_empty(), "{}", pair.pair_id);
        // feasibility is what the requirements say about the stored scene
        let req = &data.requirements[&pair.source_video];
        let unmet = req.unmet_roles(&pair.target_scene, &data.lexicon, &data.substitutions);
        assert_eq!(pair.feasible, unmet.is_empty(), "{}", pair.pair_id);
    }
    assert!(data
        .pairs
        .iter()
        .filter(|p| p.level == 100)
        .all(|p| p.feasible));
}
