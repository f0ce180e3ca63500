//! The five variants end to end on the steak example (real SmolLM2, real retrieval
//! databases), in one batch: each gives a result that matches its stage selection and its
//! JSON Schema, identical calls are computed once and shared, every later call reuses the
//! task's cached prefix, and refinement rounds appear in the trace.

use crate::support::models::{llm, SMOLLM2};
use crate::support::retrieval::databases;
use retask::transfer::stages::{is_free_text, Decision, Stage};
use retask::transfer::{
    transfer_many, BatchOutcome, CallRecord, TransferOptions, TransferResult, TransferTask, Variant,
};
use std::path::Path;
use std::sync::OnceLock;

fn example(name: &str) -> TransferTask {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("examples/tasks")
        .join(name);
    TransferTask::load(&path).unwrap()
}

struct Run {
    task: TransferTask,
    results: Vec<(Variant, TransferResult)>,
    calls: Vec<CallRecord>,
}

/// All five variants on the steak task, once per test process.
fn run() -> &'static Run {
    static RUN: OnceLock<Run> = OnceLock::new();
    RUN.get_or_init(|| {
        let task = example("steak.json");
        let options = TransferOptions {
            refinement_rounds: 1,
            ..TransferOptions::default()
        };
        let mut model = llm(SMOLLM2);
        let BatchOutcome { mut tasks, calls } = transfer_many(
            &mut *model,
            Some(databases()),
            std::slice::from_ref(&task),
            &Variant::ALL,
            &options,
        );
        let results = tasks
            .pop()
            .unwrap()
            .unwrap()
            .into_iter()
            .map(|(v, r)| (v, r.unwrap_or_else(|e| panic!("{v}: {e}"))))
            .collect();
        Run {
            task,
            results,
            calls,
        }
    })
}

#[test]
fn all_five_variants_run_end_to_end_with_their_stages() {
    let run = run();
    assert_eq!(run.results.len(), 5);
    for (variant, result) in &run.results {
        assert_eq!(result.variant, *variant);
        assert_eq!(result.core_activity.is_some(), variant.uses_core_activity());
        assert_eq!(result.core_property.is_some(), variant.uses_property());
        assert_eq!(result.target_property.is_some(), variant.uses_property());
        assert_eq!(result.retrieval.is_some(), variant.uses_retrieval());
        assert_eq!(
            result
                .target_sequence
                .steps
                .iter()
                .filter(|s| s.source.is_some())
                .count(),
            run.task.source_sequence.len()
        );
        assert_eq!(
            result.execution.steps.len(),
            result.plan.steps.len(),
            "{variant}: the verdict is on the final plan"
        );
        // Its own stages, in chain order, then Φts/decomposition per round.
        let stages: Vec<Stage> = result.calls.iter().map(|c| c.stage).collect();
        let chain = variant.representation_stages();
        assert_eq!(&stages[..chain.len()], chain, "{variant}: {stages:?}");
        assert_eq!(
            result.refinements.len() + 1,
            result
                .calls
                .iter()
                .filter(|c| c.stage == Stage::Decompose)
                .count()
                + usize::from(result.plan.steps.is_empty()),
            "{variant}: one decomposition per round"
        );
        if !result.execution.executable {
            assert_eq!(
                result.refinements.len(),
                1,
                "{variant}: a failing plan is rewritten"
            );
        }
    }
}

#[test]
fn identical_calls_are_computed_once_and_shared() {
    let run = run();
    let core: Vec<&CallRecord> = run
        .calls
        .iter()
        .filter(|c| c.stage == Stage::CoreActivity)
        .collect();
    assert_eq!(core.len(), 2, "one Φc without and one with retrieval");
    let mut sharers: Vec<Vec<Variant>> = core.iter().map(|c| c.variants.clone()).collect();
    sharers.sort();
    assert_eq!(
        sharers,
        [
            vec![Variant::Goal, Variant::Property],
            vec![Variant::GoalRag, Variant::PropertyRag]
        ]
    );
    for (variant, result) in &run.results {
        let computed = result.calls.iter().filter(|c| c.computed).count();
        let shared = result.calls.len() - computed;
        if matches!(variant, Variant::Property | Variant::PropertyRag) {
            assert!(
                shared >= 1,
                "{variant} reuses the Φc its goal variant shares"
            );
        }
    }
    let keys: Vec<(Stage, &str)> = run
        .calls
        .iter()
        .map(|c| (c.stage, c.messages[1].content.as_str()))
        .collect();
    for (i, key) in keys.iter().enumerate() {
        assert!(
            !keys[..i].contains(key),
            "the {} call of round {} was made twice",
            key.0,
            run.calls[i].round
        );
    }
}

/// The first batch sends several calls of the task at once; the engine computes their
/// shared prefix once before it (`Llm::generate_batch`), so every call after the first starts
/// from the cache (before that fix: 7453 of 17277 prompt tokens reused on SmolLM2).
#[test]
fn every_later_call_and_over_half_of_all_prompt_tokens_come_from_the_prefix_cache() {
    let run = run();
    let reused: usize = run.calls.iter().map(|c| c.reused_prompt_tokens).sum();
    let total: usize = run.calls.iter().map(|c| c.prompt_tokens).sum();
    assert!(
        reused * 2 > total,
        "over half of all prompt tokens come from the prefix cache ({reused} of {total})"
    );
    for call in &run.calls[1..] {
        assert!(
            call.reused_prompt_tokens > 0,
            "{} round {} reused nothing",
            call.stage,
            call.round
        );
    }
}

#[test]
fn later_calls_parse_and_refinement_rounds_are_traced() {
    let run = run();
    let first = &run.calls[0];
    assert!(first.prompt_tokens > 0);
    for call in &run.calls[1..] {
        assert!(call.parsed.is_some(), "{}: {:?}", call.stage, call.error);
    }
    let failed_first = run.results.iter().any(|(_, r)| !r.refinements.is_empty());
    if failed_first {
        assert!(run
            .calls
            .iter()
            .any(|c| c.stage == Stage::TargetSequence && c.round == 1));
        let rewrite = run
            .calls
            .iter()
            .find(|c| c.stage == Stage::TargetSequence && c.round == 1)
            .unwrap();
        assert!(
            rewrite.messages[1]
                .content
                .contains("could not carry it out"),
            "a rewrite shows the executor's findings"
        );
    }
}

/// A rewrite's prompt is its chain's Φts prompt followed by the findings, and the pipeline
/// keeps that Φts in the prefix cache through the decomposition
/// (`TextGenerator::reserve_prefix_cache`), so the rewrite computes only the findings, not
/// the Φts prompt again from G_t's end (before: `goal`'s rewrite here reused 332 of its 896
/// prompt tokens, its first Φts having 637).
#[test]
fn a_rewrite_starts_from_its_first_target_sequence_prompt_in_the_prefix_cache() {
    let run = run();
    let first_of = |v: Variant| {
        run.calls
            .iter()
            .find(|c| c.stage == Stage::TargetSequence && c.round == 0 && c.variants.contains(&v))
            .expect("every chain has a first Φts")
    };
    let rewrites: Vec<_> = run
        .calls
        .iter()
        .filter(|c| c.stage == Stage::TargetSequence && c.round == 1)
        .collect();
    assert!(
        !rewrites.is_empty(),
        "SmolLM2's first plans fail on this task, so some chain rewrites"
    );
    for rewrite in &rewrites {
        let first = first_of(rewrite.variants[0]);
        assert!(
            rewrite.messages[1]
                .content
                .starts_with(first.messages[1].content.as_str()),
            "a rewrite extends its Φts prompt"
        );
        // All but the end of the user's turn and the assistant's header (a few tokens).
        assert!(
            rewrite.reused_prompt_tokens + 8 >= first.prompt_tokens,
            "{:?}: the rewrite reused {} of {} tokens; its Φts prompt has {}",
            rewrite.variants,
            rewrite.reused_prompt_tokens,
            rewrite.prompt_tokens,
            first.prompt_tokens
        );
    }
}

/// A step text the model wrote holds no JSON or markup characters: SmolLM2 used to run a
/// step's text on into the document's syntax (`"... (salt, pot)}}]} {"`) or copy a rewrite
/// prompt's `[ids]` listing into it, until the schema's text pattern forbade them.
#[test]
fn written_step_texts_hold_no_json_characters() {
    let run = run();
    let mut texts = 0;
    for (variant, result) in &run.results {
        let sequences = std::iter::once(&result.target_sequence)
            .chain(result.refinements.iter().map(|a| &a.target_sequence));
        for step in sequences.flat_map(|s| s.steps.iter()) {
            if matches!(step.decision, Decision::Modify | Decision::Add) {
                texts += 1;
                assert!(
                    is_free_text(&step.text),
                    "{variant}: step text {:?}",
                    step.text
                );
            }
        }
    }
    assert!(texts > 0, "no variant wrote a step text of its own");
}

#[test]
fn results_validate_against_their_json_schema() {
    let run = run();
    let schema = serde_json::to_value(schemars::schema_for!(TransferResult)).unwrap();
    let validator = jsonschema::validator_for(&schema).unwrap();
    for (variant, result) in &run.results {
        let document = serde_json::to_value(result).unwrap();
        let errors: Vec<String> = validator
            .iter_errors(&document)
            .map(|e| format!("{} at {}", e, e.instance_path))
            .collect();
        assert!(errors.is_empty(), "{variant}: {errors:?}");
        let back: TransferResult = serde_json::from_value(document).unwrap();
        assert_eq!(&back, result);
    }
}
