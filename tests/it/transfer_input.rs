//! Bad input to `retask transfer` is a clear error naming the file, the JSON pointer and the
//! fix; a task whose prompt does not fit the model's context says how many tokens it needs and
//! what the model has; random tasks never panic while their prompts are rendered.

use crate::support::models::{llm, SMOLLM2};
use proptest::prelude::*;
use retask::data::{Edge, Relation};
use retask::transfer::context::{Guidance, PairContext};
use retask::transfer::stages::{CoreActivity, CoreProperty, PropertyEntry, ValueKind};
use retask::transfer::{transfer, Scene, SceneNode, TransferError, TransferOptions, TransferTask};
use std::process::Command;

fn node(id: &str) -> SceneNode {
    SceneNode::from_id(id)
}

fn edge(from: &str, relation: Relation, to: &str) -> Edge {
    Edge::new(from, relation, to)
}

fn good_task() -> TransferTask {
    TransferTask {
        id: Some("eggs".into()),
        source_sequence: vec!["Fry an egg in the pan".into()],
        source_scene: Scene {
            nodes: vec![node("egg"), node("pan")],
            edges: vec![],
        },
        target_scene: Scene {
            nodes: vec![node("egg"), node("pot"), node("fridge")],
            edges: vec![edge("egg", Relation::In, "fridge")],
        },
    }
}

/// `retask transfer --task FILE --variant direct` on `task`; returns (success, stderr).
fn transfer_cli(task: &serde_json::Value) -> (bool, String) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad-task.json");
    std::fs::write(&path, serde_json::to_string_pretty(task).unwrap()).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_retask"))
        .args(["transfer", "--variant", "direct", "--task"])
        .arg(&path)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn each_kind_of_bad_task_is_a_clear_error_naming_file_and_pointer() {
    let base = serde_json::to_value(good_task()).unwrap();
    let mut cases: Vec<(&str, serde_json::Value, &str, &str)> = Vec::new();
    let mut t = base.clone();
    t["target_scene"]["nodes"][1]["id"] = "egg".into();
    cases.push(("duplicate id", t, "/target_scene/nodes/1/id", "used twice"));
    let mut t = base.clone();
    t["target_scene"]["edges"][0]["to"] = "freezer".into();
    cases.push((
        "edge to an unknown id",
        t,
        "/target_scene/edges/0/to",
        "unknown id: `freezer`",
    ));
    let mut t = base.clone();
    t["target_scene"]["edges"] = serde_json::json!([
        {"from": "egg", "relation": "in", "to": "pot"},
        {"from": "pot", "relation": "in", "to": "egg"}
    ]);
    cases.push((
        "cyclic containment",
        t,
        "/target_scene/edges/",
        "cyclic containment",
    ));
    let mut t = base.clone();
    t["target_scene"] = serde_json::json!({"nodes": [], "edges": []});
    cases.push((
        "empty target",
        t,
        "/target_scene/nodes",
        "target scene is empty",
    ));
    let mut t = base.clone();
    t["source_sequence"] = serde_json::json!([]);
    cases.push(("empty S", t, "/source_sequence", "sequence is empty"));
    let mut t = base.clone();
    t["source_sequence"] = serde_json::json!("fry an egg");
    cases.push((
        "not a task",
        t,
        "at /source_sequence (line",
        "--task-schema",
    ));
    let mut t = base.clone();
    t["target_scene"]["nodes"][0]["name"] = 12.into();
    cases.push((
        "a wrong type deep inside",
        t,
        "at /target_scene/nodes/0/name (line",
        "invalid type: integer `12`, expected a string",
    ));
    for (what, task, pointer, message) in cases {
        let (ok, stderr) = transfer_cli(&task);
        assert!(!ok, "{what}: accepted");
        assert!(
            stderr.contains("bad-task.json")
                && stderr.contains(pointer)
                && stderr.contains(message),
            "{what}: {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{what}: {stderr}");
    }
}

#[test]
fn a_task_larger_than_the_context_says_what_it_needs_and_what_the_model_has() {
    let mut task = good_task();
    task.source_sequence = (0..1500)
        .map(|i| format!("Fry egg number {i} in the pan until it is golden"))
        .collect();
    let mut model = llm(SMOLLM2);
    let (result, calls) = transfer(
        &mut *model,
        None,
        &task,
        retask::transfer::Variant::Goal,
        &TransferOptions::default(),
    );
    let err = result.unwrap_err();
    assert!(
        calls.is_empty(),
        "nothing is generated for a task that cannot fit"
    );
    match &err {
        TransferError::ContextTooSmall {
            needed, context, ..
        } => {
            assert!(needed > context);
            assert_eq!(*context, 8192);
        }
        other => panic!("expected a context error, got {other}"),
    }
    let message = err.to_string();
    assert!(
        message.contains("8192") && message.contains("tokens") && message.contains("smollm2"),
        "{message}"
    );
}

#[test]
fn retrieval_variants_without_databases_say_how_to_get_them() {
    let mut model = llm(SMOLLM2);
    let (result, _) = transfer(
        &mut *model,
        None,
        &good_task(),
        retask::transfer::Variant::PropertyRag,
        &TransferOptions::default(),
    );
    let message = result.unwrap_err().to_string();
    assert!(message.contains("retask index build"), "{message}");
}

fn scene_strategy(max_nodes: usize) -> impl Strategy<Value = Scene> {
    let node = (
        "[a-z_0-9é -]{0,8}",
        "\\PC{0,12}",
        proptest::option::of("[a-z_]{0,10}"),
    )
        .prop_map(|(id, name, state)| SceneNode {
            id,
            name,
            category: None,
            initial_state: state,
            final_state: None,
        });
    proptest::collection::vec(node, 0..max_nodes).prop_flat_map(|nodes| {
        let n = nodes.len().max(1);
        let edge = (0..n, 0..3usize, 0..n + 1).prop_map(move |(a, r, b)| (a, r, b));
        (Just(nodes), proptest::collection::vec(edge, 0..6)).prop_map(|(nodes, edges)| {
            let id = |i: usize| {
                nodes
                    .get(i)
                    .map_or_else(|| "nowhere".to_owned(), |n: &SceneNode| n.id.clone())
            };
            let edges = edges
                .into_iter()
                .map(|(a, r, b)| Edge {
                    from: id(a),
                    relation: [Relation::In, Relation::On, Relation::Holds][r],
                    to: id(b),
                })
                .collect();
            Scene {
                nodes: nodes.clone(),
                edges,
            }
        })
    })
}

fn entry(key: &str, kind: ValueKind, value: &str) -> PropertyEntry {
    PropertyEntry {
        key: key.into(),
        kind,
        value: value.into(),
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Any task, valid or not, renders every stage's prompt and schema without panicking.
    #[test]
    fn random_tasks_never_panic_in_prompt_rendering(
        source in scene_strategy(10),
        target in scene_strategy(10),
        steps in proptest::collection::vec("\\PC{0,40}", 0..6),
    ) {
        let task = TransferTask {
            id: None,
            source_sequence: steps,
            source_scene: source,
            target_scene: target,
        };
        let _ = task.validate();
        let ctx = PairContext::new(task, None).unwrap();
        let noun = ctx.nouns.first().cloned().unwrap_or_else(|| "thing".into());
        let c = CoreActivity { verb: "make".into(), noun };
        let value = ctx.source_names.first().cloned().unwrap_or_else(|| "x".into());
        let p = CoreProperty {
            verb: vec![entry("method", ValueKind::Concept, "boiling"), entry("tool", ValueKind::Object, &value)],
            noun: vec![entry("base", ValueKind::Object, &value), entry("empty", ValueKind::Concept, "empty")],
        };
        let _ = ctx.core_activity(false);
        for call in [
            ctx.core_property(false, &c),
            ctx.common_property(&c, &p),
            ctx.target_property(&c, &p, &p),
            ctx.target_sequence(Guidance { core_activity: Some(&c), core_property: Some(&p), target_property: Some(&p) }, None),
            ctx.target_sequence(Guidance::default(), None),
        ] {
            let call = call.unwrap();
            retask::engine::json::check_supported(&call.schema).unwrap();
            prop_assert!(!call.messages[1].content.is_empty());
        }
    }
}
