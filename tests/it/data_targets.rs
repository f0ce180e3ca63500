//! The kitchen rules of the target scenes, checked on the committed `pairs.jsonl` and gold
//! graphs as raw JSON (not through the crate's rule code): every target keeps the fixtures of
//! its base kitchen; every ingredient, product, tool and container is placed, none on a floor,
//! door or window; no target node has a final state; no person, pet or non-kitchen furniture
//! reaches a target; the six targets of a source differ. Each rule is checked on the committed
//! pairs and on pairs the builder derives with two other seeds (so a rule holds for the recipe,
//! not for one sample). A second group corrupts one pair of a scratch copy and expects
//! `retask data check` to name the pair, the field and the rule.

use retask::data::build::derive_pairs;
use retask::data::check::check_dataset;
use retask::data::io::to_jsonl;
use retask::data::Dataset;
use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::sync::OnceLock;

fn pairs(dir: &Path) -> Vec<Value> {
    std::fs::read_to_string(dir.join("pairs.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// The committed pairs, then those the builder derives with seeds 1 and 7 (as the JSON the
/// builder would write), each set with its label; derived once per test process.
fn pair_sets() -> &'static [(String, Vec<Value>)] {
    static SETS: OnceLock<Vec<(String, Vec<Value>)>> = OnceLock::new();
    SETS.get_or_init(|| {
        let data = Dataset::load_default().unwrap();
        let mut sets = vec![(
            "committed".to_string(),
            pairs(&crate::support::data::committed()),
        )];
        for seed in [1, 7] {
            let text = to_jsonl(&derive_pairs(&data, seed).unwrap());
            let values = text
                .lines()
                .map(|l| serde_json::from_str(l).unwrap())
                .collect();
            sets.push((format!("seed {seed}"), values));
        }
        sets
    })
}

/// Every pair of [`pair_sets`], its `pair_id` prefixed with the set's label for messages.
fn all_pairs() -> Vec<Value> {
    pair_sets()
        .iter()
        .flat_map(|(label, pairs)| {
            pairs.iter().map(move |pair| {
                let mut pair = pair.clone();
                pair["pair_id"] = Value::from(format!("{label}: {}", str_of(&pair, "pair_id")));
                pair
            })
        })
        .collect()
}

fn gold(dir: &Path, video: &str) -> Value {
    let path = dir.join("scenes/gold").join(format!("{video}.json"));
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn nodes(graph: &Value) -> &Vec<Value> {
    graph["nodes"].as_array().unwrap()
}

fn str_of<'a>(value: &'a Value, key: &str) -> &'a str {
    value[key].as_str().unwrap()
}

/// The (placed id, carrier id) of every edge: `holds` places its `to`.
fn placements(graph: &Value) -> Vec<(&str, &str)> {
    graph["edges"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| match str_of(e, "relation") {
            "holds" => (str_of(e, "to"), str_of(e, "from")),
            _ => (str_of(e, "from"), str_of(e, "to")),
        })
        .collect()
}

const PORTABLE: [&str; 4] = ["ingredient", "product", "tool", "container"];
const FIXTURE: [&str; 2] = ["appliance", "furniture"];

#[test]
fn no_target_loses_a_fixture_of_its_base_kitchen() {
    let dir = crate::support::data::committed();
    let mut checked = 0;
    for pair in all_pairs() {
        let base = gold(&dir, str_of(&pair, "target_base_video"));
        let count = |graph: &Value| {
            let mut counts: BTreeMap<String, usize> = BTreeMap::new();
            for n in nodes(graph) {
                if FIXTURE.contains(&str_of(n, "category")) {
                    *counts.entry(str_of(n, "name").to_string()).or_default() += 1;
                }
            }
            counts
        };
        let target = count(&pair["target_scene"]);
        for (name, n) in count(&base["initial"]) {
            assert!(
                target.get(&name).copied().unwrap_or(0) >= n,
                "{}: the base kitchen has {n} `{name}`, the target {:?}",
                pair["pair_id"],
                target.get(&name)
            );
            checked += 1;
        }
    }
    assert!(checked > 3000, "only {checked} fixtures checked");
}

#[test]
fn every_portable_object_is_placed_and_none_on_a_floor_door_or_window() {
    for pair in all_pairs() {
        let scene = &pair["target_scene"];
        let by_id: BTreeMap<&str, &Value> =
            nodes(scene).iter().map(|n| (str_of(n, "id"), n)).collect();
        let carrier_of: BTreeMap<&str, &str> = placements(scene).into_iter().collect();
        for node in nodes(scene) {
            let category = str_of(node, "category");
            let id = str_of(node, "id");
            let carrier = carrier_of.get(id).map(|c| str_of(by_id[c], "name"));
            if PORTABLE.contains(&category) {
                let carrier = carrier.unwrap_or_else(|| {
                    panic!("{}: {category} `{id}` is not placed", pair["pair_id"])
                });
                assert!(
                    !["floor", "door", "window"].contains(&carrier),
                    "{}: {category} `{id}` is on the {carrier}",
                    pair["pair_id"]
                );
            } else if let Some(carrier) = carrier {
                assert!(
                    !["door", "window"].contains(&carrier),
                    "{}: `{id}` hangs on the {carrier}",
                    pair["pair_id"]
                );
            }
        }
    }
}

#[test]
fn no_target_node_has_a_final_state() {
    let dir = crate::support::data::committed();
    let text = std::fs::read_to_string(dir.join("pairs.jsonl")).unwrap();
    for pair in all_pairs() {
        for node in nodes(&pair["target_scene"]) {
            assert!(
                node.get("final_state").is_none(),
                "{}: `{}` has a final state",
                pair["pair_id"],
                str_of(node, "id")
            );
        }
    }
    assert!(
        !text.contains("final_state"),
        "a final state in pairs.jsonl"
    );
    // The source side still records the outcome of its own video.
    let source = gold(&dir, str_of(&pairs(&dir)[0], "source_video"));
    assert!(nodes(&source["initial"])
        .iter()
        .all(|n| n["final_state"].is_string()));
}

#[test]
fn targets_hold_kitchen_things_only() {
    let not_kitchen = [
        "baby",
        "dog",
        "door",
        "window",
        "high chair",
        "couch",
        "chair",
        "stool",
    ];
    let generic = [
        "utensils",
        "vegetables",
        "seasoning",
        "meat",
        "spices",
        "herbs",
    ];
    for pair in all_pairs() {
        let sampled: Vec<&str> = pair["sampled_objects"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap())
            .collect();
        let added: BTreeSet<&str> = pair["added_source_objects"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap())
            .collect();
        for name in &sampled {
            assert!(
                !not_kitchen.contains(name) && !generic.contains(name) && *name != "floor",
                "{}: sampled `{name}`",
                pair["pair_id"]
            );
        }
        for node in nodes(&pair["target_scene"]) {
            let name = str_of(node, "name");
            assert!(
                !["baby", "dog"].contains(&name),
                "{}: {name}",
                pair["pair_id"]
            );
            assert!(
                !generic.contains(&name) || added.contains(name),
                "{}: generic `{name}` that the level did not add back",
                pair["pair_id"]
            );
        }
    }
}

#[test]
fn the_six_targets_of_a_source_are_distinct() {
    for (label, pairs) in pair_sets() {
        let mut by_source: BTreeMap<&str, Vec<(&str, String)>> = BTreeMap::new();
        for pair in pairs {
            by_source
                .entry(str_of(pair, "source_video"))
                .or_default()
                .push((str_of(pair, "pair_id"), pair["target_scene"].to_string()));
        }
        assert_eq!(by_source.len(), 100, "{label}");
        for (source, targets) in by_source {
            assert_eq!(targets.len(), 6, "{label}: {source}");
            for (i, (id, scene)) in targets.iter().enumerate() {
                for (other, earlier) in &targets[..i] {
                    assert_ne!(
                        scene, earlier,
                        "{label}: {id} and {other} have the same target"
                    );
                }
            }
        }
    }
}

/// Applies `corrupt` to the first pair of a scratch copy; returns every problem `data check`
/// reports, as text.
fn check_after(corrupt: impl FnOnce(&mut Value)) -> Vec<String> {
    let (_guard, data) = crate::support::data::scratch_copy();
    let path = data.join("pairs.jsonl");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let mut first: Value = serde_json::from_str(&lines[0]).unwrap();
    corrupt(&mut first);
    lines[0] = first.to_string();
    std::fs::write(&path, lines.join("\n") + "\n").unwrap();
    check_dataset(&data)
        .errors
        .iter()
        .map(|e| e.to_string())
        .collect()
}

fn assert_reported(problems: &[String], pointer_start: &str, words: &[&str]) {
    let hit = problems.iter().any(|p| {
        p.contains("pairs.jsonl line 1")
            && p.contains(&format!("at {pointer_start}"))
            && words.iter().all(|w| p.contains(w))
    });
    assert!(
        hit,
        "expected pairs.jsonl line 1 at {pointer_start}… with {words:?}, got:\n{}",
        problems.join("\n")
    );
}

#[test]
fn check_rejects_a_final_state_in_a_target() {
    let problems = check_after(|pair| {
        pair["target_scene"]["nodes"][0]["final_state"] = Value::from("dirty");
    });
    assert_reported(
        &problems,
        "/target_scene/nodes/0/final_state",
        &["final state"],
    );
}

#[test]
fn check_rejects_food_on_the_floor_and_a_lost_fixture() {
    let problems = check_after(|pair| {
        let scene = &mut pair["target_scene"];
        let nodes = scene["nodes"].as_array().unwrap().clone();
        let ingredient = nodes
            .iter()
            .find(|n| n["category"] == "ingredient")
            .unwrap()["id"]
            .clone();
        let fixture = nodes
            .iter()
            .position(|n| n["category"] == "appliance")
            .unwrap();
        let fixture_id = nodes[fixture]["id"].clone();
        let edges = scene["edges"].as_array_mut().unwrap();
        edges.retain(|e| {
            e["from"] != ingredient
                && e["to"] != ingredient
                && e["from"] != fixture_id
                && e["to"] != fixture_id
        });
        edges.push(serde_json::json!({"from": "floor_x", "relation": "holds", "to": ingredient}));
        let nodes = scene["nodes"].as_array_mut().unwrap();
        nodes.remove(fixture);
        nodes.push(serde_json::json!({"id": "floor_x", "name": "floor", "category": "furniture", "initial_state": "clean"}));
    });
    assert_reported(
        &problems,
        "/target_scene/edges/",
        &["floor", "nothing portable"],
    );
    assert_reported(&problems, "/target_scene/nodes", &["keeps every fixture"]);
}
