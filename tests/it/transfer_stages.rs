//! Each stage of the chain on the real default model (SmolLM2 135M) for several dataset
//! pairs, run as one batch: every stage returns its typed value, the noun of C is a word of
//! G, every object value of P names an object of G and of P_t an object of G_t, P_cp keeps
//! P's keys with values kept or emptied, and every object id of S_t and of the primitives is
//! an id of G_t or a product made by an earlier (or the same) step.

use crate::support::models::{llm, SMOLLM2};
use retask::data::Dataset;
use retask::transfer::stages::{CoreProperty, Decision, ValueKind, EMPTY};
use retask::transfer::{transfer_many, TransferOptions, TransferResult, TransferTask, Variant};
use std::collections::BTreeSet;

/// Three pairs of different source videos with short sequences (the stage tests' budget is
/// a few calls each), at different inclusion levels.
pub fn short_pairs(dataset: &Dataset, n: usize) -> Vec<TransferTask> {
    let mut candidates: Vec<(usize, usize, &retask::data::EvalPair)> = dataset
        .pairs
        .iter()
        .filter_map(|p| {
            let s = dataset.record(&p.source_video)?.action_sequence().len();
            Some((s, p.target_scene.nodes.len(), p))
        })
        .filter(|(s, _, _)| (2..=5).contains(s))
        .collect();
    candidates.sort_by_key(|&(s, nodes, p)| (s, nodes, p.pair_id.clone()));
    let mut seen = BTreeSet::new();
    let mut tasks = Vec::new();
    for (_, _, pair) in candidates {
        if tasks.len() == n {
            break;
        }
        if seen.insert(pair.source_video.clone()) {
            tasks.push(TransferTask::from_eval_pair(dataset, pair).expect("valid pair"));
        }
    }
    assert_eq!(tasks.len(), n, "the dataset has {n} short pairs");
    tasks
}

fn names(scene: &retask::transfer::Scene) -> BTreeSet<String> {
    scene
        .nodes
        .iter()
        .map(|n| {
            n.name
                .split_whitespace()
                .collect::<Vec<_>>()
                .join(" ")
                .to_lowercase()
        })
        .collect()
}

fn object_values(p: &CoreProperty) -> Vec<&str> {
    p.verb
        .iter()
        .chain(&p.noun)
        .filter(|e| e.kind == ValueKind::Object && e.value != EMPTY)
        .map(|e| e.value.as_str())
        .collect()
}

/// Every invariant a property-variant result must satisfy, checked from the task itself.
pub fn check_result(task: &TransferTask, result: &TransferResult) {
    let id = task.id.as_deref().unwrap_or("task");
    let g = names(&task.source_scene);
    let g_t = names(&task.target_scene);

    let c = result.core_activity.as_ref().expect("C");
    assert!(
        g.iter()
            .any(|name| name == &c.noun || name.split_whitespace().any(|w| w == c.noun)),
        "{id}: noun `{}` is not a word of G",
        c.noun
    );
    assert!(
        c.verb.chars().all(|ch| ch.is_ascii_lowercase()),
        "{id}: verb {c:?}"
    );

    let p = result.core_property.as_ref().expect("P");
    assert_eq!(
        (p.verb.len(), p.noun.len()),
        (2, 2),
        "{id}: P has 2 + 2 entries"
    );
    for value in object_values(p) {
        assert!(
            g.contains(value),
            "{id}: P names `{value}`, not an object of G"
        );
    }
    let p_cp = result.common_property.as_ref().expect("P_cp");
    for ((a, b), dictionary) in p
        .verb
        .iter()
        .zip(&p_cp.verb)
        .map(|x| (x, "verb"))
        .chain(p.noun.iter().zip(&p_cp.noun).map(|x| (x, "noun")))
    {
        assert_eq!(a.key, b.key, "{id}: P_cp keeps the {dictionary} keys");
        assert!(
            b.value == a.value || b.value == EMPTY,
            "{id}: P_cp value `{}` is neither `{}` nor empty",
            b.value,
            a.value
        );
    }
    let p_t = result.target_property.as_ref().expect("P_t");
    for (cp, t) in p_cp
        .verb
        .iter()
        .chain(&p_cp.noun)
        .zip(p_t.verb.iter().chain(&p_t.noun))
    {
        assert_eq!(cp.key, t.key);
        if cp.value == EMPTY {
            assert_ne!(t.value, EMPTY, "{id}: P_t fills every empty value");
            if t.kind == ValueKind::Object {
                assert!(
                    g_t.contains(&t.value),
                    "{id}: P_t names `{}`, not in G_t",
                    t.value
                );
            }
        } else {
            assert_eq!(cp.value, t.value, "{id}: P_t keeps what P_cp kept");
        }
    }

    let s_t = &result.target_sequence;
    let sources: Vec<usize> = s_t.steps.iter().filter_map(|s| s.source).collect();
    assert_eq!(
        sources,
        (0..task.source_sequence.len()).collect::<Vec<_>>(),
        "{id}: S_t goes through every source step once, in order"
    );
    let scene_ids: BTreeSet<&str> = task.target_scene.ids().collect();
    let products: BTreeSet<&str> = result.products.iter().map(|p| p.id.as_str()).collect();
    let mut made: BTreeSet<String> = BTreeSet::new();
    for step in s_t.steps.iter().filter(|s| s.decision != Decision::Drop) {
        made.extend(step.makes.iter().cloned());
        assert!(
            !step.text.trim().is_empty(),
            "{id}: a performed step has text"
        );
        for object in &step.objects {
            assert!(
                scene_ids.contains(object.as_str()) || made.contains(object),
                "{id}: S_t step `{}` uses `{object}`, neither in G_t nor made by then",
                step.text
            );
            assert!(!products.contains(object.as_str()) || made.contains(object));
        }
    }
    let performed = s_t
        .steps
        .iter()
        .filter(|s| s.decision != Decision::Drop)
        .count();
    assert_eq!(
        result.plan.steps.len(),
        performed,
        "{id}: one plan step per S_t step"
    );
    for step in &result.plan.steps {
        for primitive in &step.primitives {
            for object in primitive.ids() {
                assert!(
                    scene_ids.contains(object.as_str()) || products.contains(object.as_str()),
                    "{id}: primitive {primitive} names an id outside G_t and the products"
                );
            }
        }
    }
    assert_eq!(
        result.execution.steps.len(),
        performed,
        "{id}: the verdict covers the plan"
    );
}

#[test]
fn each_stage_returns_its_typed_value_for_several_pairs() {
    let dataset = Dataset::load_default().unwrap();
    let tasks = short_pairs(&dataset, 3);
    let options = TransferOptions {
        refinement_rounds: 0,
        ..TransferOptions::default()
    };
    let mut model = llm(SMOLLM2);
    let outcome = transfer_many(&mut *model, None, &tasks, &[Variant::Property], &options);
    for (task, results) in tasks.iter().zip(outcome.tasks) {
        let results = results.unwrap_or_else(|e| panic!("{:?}: {e}", task.id));
        let (_, result) = results.into_iter().next().unwrap();
        let result = result.unwrap_or_else(|e| panic!("{:?}: {e}", task.id));
        check_result(task, &result);
    }
    // One call per stage and task: Φc, Φp, Φcp, Φtp, Φts, decomposition.
    assert_eq!(outcome.calls.len(), 6 * tasks.len());
    let later: Vec<_> = outcome
        .calls
        .iter()
        .filter(|c| c.stage != retask::transfer::stages::Stage::CoreActivity)
        .collect();
    assert!(
        later.iter().all(|c| c.reused_prompt_tokens > 0),
        "every call after Φc starts from the task's cached prefix: {:?}",
        later
            .iter()
            .map(|c| (c.stage, c.reused_prompt_tokens))
            .collect::<Vec<_>>()
    );
}
