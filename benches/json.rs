//! What schema-constrained decoding costs, per model: decode tokens/s without and with a JSON
//! Schema on the same prompt, the share of decode time spent in the constraint, and the mean /
//! p99 microseconds per sampled token spent in it (checking the sampled token, the full mask
//! when it is rejected, the commit). Also the one-off costs: building the vocabulary tables
//! and compiling a schema.
//!
//! `cargo bench --bench json` (models come from the store; `RETASK_BENCH_RUNS` sets how many
//! seeds each side runs, default 3).

use retask::engine::constraint::TokenConstraint;
use retask::engine::json::{self, JsonConstraintFactory};
use retask::engine::llm::LoadOptions;
use retask::engine::{
    GenerateOptions, GenerateRequest, Generation, Llm, Message, SamplingOptions, TextGenerator,
};
use serde_json::json;
use std::time::Instant;

const MODELS: [&str; 2] = ["smollm2-135m-instruct", "gemma3-270m"];
/// Tokens the unconstrained side generates (end-of-turn ignored), about a constrained reply.
const FREE_TOKENS: usize = 64;

fn main() {
    let runs: u64 = std::env::var("RETASK_BENCH_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3);
    retask::engine::configure_threads(
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1),
    );
    let store = retask::store::Store::open_default().expect("model store");
    let schema = steps_schema();
    let messages = vec![
        Message::system("You reply with a single JSON object and nothing else."),
        Message::user(
            "The kitchen has a mug, a kettle and a sink. List the steps to make tea as JSON.",
        ),
    ];
    let mut rows = Vec::new();
    for id in MODELS {
        let path = store.ensure(id).expect("model is in the store").path;
        let mut llm = Llm::load(&path, id, &LoadOptions::default()).expect("model loads");

        let started = Instant::now();
        let factory =
            JsonConstraintFactory::new(llm.tokenizer(), llm.stop_tokens(), llm.info().vocab_size)
                .expect("vocabulary tables");
        let factory_ms = ms(started);
        let started = Instant::now();
        factory.compile(&schema).expect("schema compiles");
        let compile_ms = ms(started);
        // Warm the process-wide factory the engine uses, so its build is not counted as decode.
        json::compile_json_schema(
            &schema,
            llm.tokenizer(),
            llm.stop_tokens(),
            llm.info().vocab_size,
        )
        .expect("schema compiles");
        let started = Instant::now();
        json::compile_json_schema(
            &schema,
            llm.tokenizer(),
            llm.stop_tokens(),
            llm.info().vocab_size,
        )
        .expect("schema compiles");
        let cached_compile_ms = ms(started);

        let sampling = |seed| SamplingOptions {
            temperature: 1.0,
            seed,
            ..SamplingOptions::default()
        };
        // Interleaved, so a change in machine load hits both sides alike.
        let (mut free, mut constrained): (Vec<Generation>, Vec<Generation>) =
            (Vec::new(), Vec::new());
        for seed in 0..runs {
            let options = GenerateOptions {
                max_tokens: FREE_TOKENS,
                sampling: sampling(seed),
                ignore_eos: true,
                ..GenerateOptions::default()
            };
            free.push(
                llm.generate(&GenerateRequest::chat(messages.clone(), options))
                    .unwrap(),
            );
            let options = GenerateOptions {
                max_tokens: 160,
                sampling: sampling(seed),
                json_schema: Some(schema.clone()),
                ..GenerateOptions::default()
            };
            constrained.push(
                llm.generate(&GenerateRequest::chat(messages.clone(), options))
                    .unwrap(),
            );
        }
        let tps = |gs: &[Generation]| {
            let tokens: usize = gs.iter().map(|g| g.stats.generated_tokens).sum();
            let secs: f64 = gs.iter().map(|g| g.stats.decode_seconds).sum();
            tokens as f64 / secs
        };
        let sampled_tps = |gs: &[Generation]| {
            let tokens: usize = gs
                .iter()
                .map(|g| g.stats.generated_tokens - g.stats.forced_tokens)
                .sum();
            let secs: f64 = gs.iter().map(|g| g.stats.decode_seconds).sum();
            tokens as f64 / secs
        };
        let mut mask_us: Vec<f32> = constrained
            .iter()
            .flat_map(|g| g.stats.constraint_us_per_token.clone())
            .collect();
        mask_us.sort_by(f32::total_cmp);
        let constraint_secs: f64 = constrained.iter().map(|g| g.stats.constraint_seconds).sum();
        let decode_secs: f64 = constrained.iter().map(|g| g.stats.decode_seconds).sum();
        let generated: usize = constrained.iter().map(|g| g.stats.generated_tokens).sum();
        let forced: usize = constrained.iter().map(|g| g.stats.forced_tokens).sum();
        eprintln!("{id}: e.g. {}", constrained[0].text);
        let replay = replay_costs(
            &factory,
            &schema,
            &constrained[0].tokens,
            llm.info().vocab_size,
        );
        rows.push(vec![
            id.to_string(),
            format!("{:.1}", tps(&free)),
            format!("{:.1}", tps(&constrained)),
            format!("{:.1}", sampled_tps(&constrained)),
            format!("{:.0}%", 100.0 * forced as f64 / generated.max(1) as f64),
            format!("{:.2}%", 100.0 * constraint_secs / decode_secs),
            format!(
                "{:.0}",
                mask_us.iter().sum::<f32>() / mask_us.len().max(1) as f32
            ),
            format!("{:.0}", percentile(&mask_us, 0.99)),
            format!("{factory_ms:.0}"),
            format!("{compile_ms:.1}"),
            format!("{cached_compile_ms:.1}"),
            format!("{:.0} / {:.0} / {:.0}", replay.0, replay.1, replay.2),
        ]);
    }
    let header = [
        "model",
        "free tok/s",
        "json tok/s",
        "json sampled tok/s",
        "forced",
        "constraint share",
        "mask us mean",
        "mask us p99",
        "vocab tables ms",
        "compile ms",
        "compile (shared) ms",
        "check / mask / commit us",
    ];
    print_table(&header, &rows);
}

/// Replays a constrained output through a fresh constraint and returns the mean microseconds
/// of the three operations the decode loop uses: checking one token (the fast path), the full
/// mask (only when the sampled token is rejected) and committing a token.
fn replay_costs(
    factory: &JsonConstraintFactory,
    schema: &serde_json::Value,
    tokens: &[u32],
    vocab_size: usize,
) -> (f64, f64, f64) {
    let mut constraint = factory.compile(schema).expect("schema compiles");
    let mut allowed = vec![false; vocab_size];
    let (mut check, mut mask, mut commit, mut steps) = (0.0, 0.0, 0.0, 0usize);
    let mut at = 0;
    while at < tokens.len() && !constraint.is_finished() {
        let token = tokens[at];
        let started = Instant::now();
        assert!(
            constraint.allows(token),
            "the replayed token {token} was allowed when decoding"
        );
        check += started.elapsed().as_secs_f64();
        let started = Instant::now();
        constraint.fill_mask(&mut allowed);
        mask += started.elapsed().as_secs_f64();
        assert!(allowed[token as usize]);
        let started = Instant::now();
        constraint.commit(token).expect("commit");
        commit += started.elapsed().as_secs_f64();
        steps += 1;
        at += 1;
        // Forced tokens follow in the output as the decode loop appended them.
        for forced in constraint.forced_tokens() {
            assert_eq!(
                tokens.get(at),
                Some(&forced),
                "replay diverged at token {at}"
            );
            constraint.commit(forced).expect("commit");
            at += 1;
        }
    }
    let per = |secs: f64| secs * 1e6 / steps.max(1) as f64;
    (per(check), per(mask), per(commit))
}

/// A chain-stage-like schema: a list of steps whose objects come from the scene.
fn steps_schema() -> serde_json::Value {
    json!({
        "type": "object",
        "properties": {
            "steps": {
                "type": "array",
                "minItems": 2,
                "maxItems": 4,
                "items": {
                    "type": "object",
                    "properties": {
                        "verb": {"type": "string", "pattern": "^[a-z]{2,10}$"},
                        "object": {"enum": ["mug", "kettle", "sink", "tea bag", "water"]},
                        "note": {"type": "string", "pattern": "^[a-z ,]{0,24}$"}
                    },
                    "required": ["verb", "object", "note"],
                    "additionalProperties": false
                }
            }
        },
        "required": ["steps"],
        "additionalProperties": false
    })
}

fn ms(started: Instant) -> f64 {
    started.elapsed().as_secs_f64() * 1e3
}

fn percentile(sorted: &[f32], q: f64) -> f32 {
    if sorted.is_empty() {
        return 0.0;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn print_table(header: &[&str], rows: &[Vec<String>]) {
    let widths: Vec<usize> = (0..header.len())
        .map(|c| {
            rows.iter()
                .map(|r| r[c].len())
                .chain([header[c].len()])
                .max()
                .unwrap_or(0)
        })
        .collect();
    let line = |cells: Vec<&str>| {
        let cells: Vec<String> = cells
            .iter()
            .zip(&widths)
            .map(|(c, w)| format!("{c:>w$}"))
            .collect();
        println!("| {} |", cells.join(" | "));
    };
    line(header.to_vec());
    println!(
        "|{}|",
        widths
            .iter()
            .map(|w| "-".repeat(w + 2))
            .collect::<Vec<_>>()
            .join("|")
    );
    for row in rows {
        line(row.iter().map(String::as_str).collect());
    }
}
