//! The evaluation pairs: deterministic for a seed, stored inclusion ratios agree with the
//! stored target scenes (recomputed here from the raw JSON, not through the crate's code),
//! inclusion and feasibility grow with the level, and a level-100 pair lacks nothing but a
//! fixture its base kitchen does not have.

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

/// The source objects the levels add back: those that are not appliances or furniture (the
/// base kitchen provides those) and not people or pets, by the source's gold graph.
fn portable_source_objects(data: &Dataset, source_video: &str) -> Vec<String> {
    let gold = &data.gold[source_video];
    let mut names: Vec<String> = gold
        .initial
        .nodes
        .iter()
        .filter(|n| n.exists_initially())
        .filter(|n| {
            !matches!(n.category.as_str(), "appliance" | "furniture")
                && !data.vocabulary.concept(&n.name).is_some_and(|c| {
                    c.class_path.starts_with("other/person/")
                        || c.class_path.starts_with("other/pet/")
                })
        })
        .map(|n| n.name.clone())
        .collect();
    names.sort();
    names.dedup();
    names
}

#[test]
fn inclusion_and_feasibility_grow_with_the_level() {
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
    // Per source video too: levels add objects, so no video loses inclusion, and a video
    // that is feasible at one level stays feasible above it unless the level had to draw its
    // own sample (fewer than 5 portable source objects).
    for id in &data.split.eval {
        let pairs: Vec<_> = data.pairs_of(id).collect();
        let ratios: Vec<f64> = pairs.iter().map(|p| p.inclusion_ratio).collect();
        assert!(
            ratios.windows(2).all(|w| w[0] <= w[1] + 1e-12),
            "{id}: {ratios:?}"
        );
        if portable_source_objects(&data, id).len() >= 5 {
            let feasible: Vec<bool> = pairs.iter().map(|p| p.feasible).collect();
            assert!(
                feasible.windows(2).all(|w| !w[0] || w[1]),
                "{id}: feasibility by level {feasible:?}"
            );
        }
    }
}

#[test]
fn pairs_follow_the_paper_recipe() {
    let data = Dataset::load_default().unwrap();
    for pair in &data.pairs {
        assert_ne!(pair.source_video, pair.target_base_video);
        // 30 ingredients and 10 tools, after up to 2 furniture items (fewer when the base
        // kitchen already has nearly every kind of kitchen furniture)
        let n = pair.sampled_objects.len();
        assert!(
            (30 + 10..=2 + 30 + 10).contains(&n),
            "{}: {n} sampled",
            pair.pair_id
        );
        let portable = portable_source_objects(&data, &pair.source_video);
        let expected = (usize::from(pair.level) * portable.len() + 50) / 100;
        assert_eq!(
            pair.added_source_objects.len(),
            expected,
            "{}",
            pair.pair_id
        );
        assert!(
            pair.added_source_objects
                .iter()
                .all(|n| portable.contains(n)),
            "{}: adds back a fixture or a non-source object: {:?}",
            pair.pair_id,
            pair.added_source_objects
        );
        for name in &pair.sampled_objects {
            assert!(
                !pair.source_objects.contains(name),
                "{}: sampled `{name}` is a source object",
                pair.pair_id
            );
        }
        assert!(pair.target_scene.problems().is_empty(), "{}", pair.pair_id);
        // feasibility is what the requirements say about the stored scene
        let req = &data.requirements[&pair.source_video];
        let unmet = req.unmet_roles(&pair.target_scene, &data.lexicon, &data.substitutions);
        assert_eq!(pair.feasible, unmet.is_empty(), "{}", pair.pair_id);
    }
}

#[test]
fn at_level_100_only_a_missing_fixture_makes_a_pair_infeasible() {
    let data = Dataset::load_default().unwrap();
    let mut infeasible = 0;
    for pair in data.pairs.iter().filter(|p| p.level == 100) {
        let names: BTreeSet<&str> = pair.target_scene.names();
        for name in portable_source_objects(&data, &pair.source_video) {
            assert!(
                names.contains(name.as_str()),
                "{}: `{name}` missing",
                pair.pair_id
            );
        }
        let gold = &data.gold[&pair.source_video];
        let req = &data.requirements[&pair.source_video];
        for role in req
            .roles
            .iter()
            .filter(|r| pair.unmet_roles.contains(&r.role))
        {
            infeasible += 1;
            for source in &role.source_objects {
                let node = gold
                    .initial
                    .nodes
                    .iter()
                    .find(|n| &n.name == source)
                    .unwrap();
                assert!(
                    matches!(node.category.as_str(), "appliance" | "furniture"),
                    "{}: role `{}` unmet although its source object `{source}` ({}) is portable",
                    pair.pair_id,
                    role.role,
                    node.category
                );
            }
        }
    }
    assert!(infeasible < 50, "{infeasible} unmet roles at level 100");
}
