//! The rendered prompt size of every stage over all 600 evaluation pairs, in each model's
//! tokens (chat template applied), against the model's context: mean and max prompt tokens,
//! the stage's answer bound, and how many pairs would not fit (prompt + answer bound >
//! context; the pipeline refuses those before any call).
//!
//! The stages after Φc are rendered with stand-in answers (the first noun candidate, object
//! names of G and G_t): their size depends on S, G and G_t, hardly on the answers. The
//! decomposition prompt uses S as S_t (every step kept). p_rag is retrieved for real
//! (default embedder) and cut to the default budget in SmolLM2's tokens.
//!
//! `cargo bench --bench transfer_prompts` (no generation; a few seconds of embedding).

mod common;

use retask::engine::{Llm, Prompt};
use retask::transfer::context::{Guidance, PairContext, StageCall};
use retask::transfer::rag::{self, RetrievalOptions};
use retask::transfer::stages::{
    CoreActivity, CoreProperty, PropertyEntry, TargetSequence, ValueKind,
};
use retask::transfer::TransferTask;

fn entry(key: &str, kind: ValueKind, value: &str) -> PropertyEntry {
    PropertyEntry {
        key: key.into(),
        kind,
        value: value.into(),
    }
}

/// Every stage's call for one pair (Φc and Φp with and without p_rag; Φts of `direct` and of
/// the property variants).
fn calls(ctx: &PairContext) -> Vec<(&'static str, StageCall)> {
    let noun = ctx.nouns.first().cloned().unwrap_or_else(|| "dish".into());
    let c = CoreActivity {
        verb: "make".into(),
        noun,
    };
    let g = |i: usize| {
        ctx.source_names
            .get(i)
            .cloned()
            .unwrap_or_else(|| "x".into())
    };
    let gt = |i: usize| {
        ctx.target_names
            .get(i)
            .cloned()
            .unwrap_or_else(|| "x".into())
    };
    // A frying property whose vessel, main ingredient and seasoning are objects of a scene.
    let property = |object: &dyn Fn(usize) -> String| CoreProperty {
        verb: vec![
            entry("cooking method", ValueKind::Concept, "frying"),
            entry("cooking vessel", ValueKind::Object, &object(0)),
        ],
        noun: vec![
            entry("main ingredient", ValueKind::Object, &object(1)),
            entry("seasoning", ValueKind::Object, &object(2)),
        ],
    };
    let p = property(&g);
    let p_t = property(&gt);
    let full = Guidance {
        core_activity: Some(&c),
        core_property: Some(&p),
        target_property: Some(&p_t),
    };
    let s_t = TargetSequence::from_texts(&ctx.task.source_sequence);
    let rag = ctx.retrieval.is_some();
    let mut out = vec![
        ("Φc", ctx.core_activity(false)),
        ("Φp", ctx.core_property(false, &c)),
        ("Φcp", ctx.common_property(&c, &p)),
        ("Φtp", ctx.target_property(&c, &p, &p)),
        ("Φts direct", ctx.target_sequence(Guidance::default(), None)),
        ("Φts property", ctx.target_sequence(full, None)),
        ("decompose", ctx.decompose(&s_t)),
    ];
    if rag {
        out.insert(1, ("Φc + p_rag", ctx.core_activity(true)));
        out.insert(3, ("Φp + p_rag", ctx.core_property(true, &c)));
    }
    out.into_iter()
        .map(|(name, call)| (name, call.expect("the prompt renders")))
        .collect()
}

#[derive(Default, Clone)]
struct Sizes {
    name: &'static str,
    total: usize,
    max: usize,
    count: usize,
    answer: usize,
    too_big: usize,
}

fn main() {
    let threads = 2;
    let (dataset, databases) = common::dataset_and_databases(threads);
    let models: Vec<Llm> = ["smollm2-135m-instruct", "gemma3-270m"]
        .into_iter()
        .map(|id| common::model(id, threads))
        .collect();
    let options = RetrievalOptions::default();
    let count = |text: &str| {
        models[0]
            .prompt_tokens(&Prompt::Raw(text.to_owned()))
            .map_or_else(|_| rag::estimate_tokens(text), |t| t.len())
    };
    let mut sizes: Vec<Vec<Sizes>> = vec![Vec::new(); models.len()];
    let mut pairs = 0;
    for pair in &dataset.pairs {
        let task = TransferTask::from_eval_pair(&dataset, pair).expect("a sound pair");
        let (goal_step, spatial) = rag::retrieve(
            &databases,
            &task.source_sequence,
            &task.source_scene,
            options.k,
        )
        .expect("retrieval");
        let retrieved = rag::render(&goal_step, &spatial, options.token_budget, &count);
        let ctx = PairContext::new(task, Some(retrieved)).expect("a context");
        pairs += 1;
        for (m, llm) in models.iter().enumerate() {
            let context = llm.info().context_length;
            for (i, (name, call)) in calls(&ctx).into_iter().enumerate() {
                let tokens = llm
                    .prompt_tokens(&Prompt::Chat(call.messages.clone()))
                    .expect("tokenizes")
                    .len();
                if sizes[m].len() <= i {
                    sizes[m].push(Sizes {
                        name,
                        ..Sizes::default()
                    });
                }
                let s = &mut sizes[m][i];
                s.total += tokens;
                s.max = s.max.max(tokens);
                s.count += 1;
                s.answer = s.answer.max(call.max_tokens);
                s.too_big += usize::from(tokens + call.max_tokens > context);
            }
        }
    }
    for (m, llm) in models.iter().enumerate() {
        println!(
            "\n{} (context {} tokens), {pairs} pairs:\n",
            llm.info().name,
            llm.info().context_length
        );
        println!("| stage | mean prompt | max prompt | max answer bound | pairs over context |");
        println!("|---|---:|---:|---:|---:|");
        for s in &sizes[m] {
            println!(
                "| {} | {:.0} | {} | {} | {} |",
                s.name,
                s.total as f64 / s.count.max(1) as f64,
                s.max,
                s.answer,
                s.too_big
            );
        }
    }
}
