//! Results that must not depend on the CPU they were computed on. The evaluation promises the
//! same records for the same command, model file and seed on the AMD EPYC (AVX2) and the Intel
//! Xeon (AVX-512 VNNI) this project runs on, although the engine picks different kernels on
//! each. This checks it with fixtures recorded once on one machine
//! (`tests/fixtures/cross-cpu/`, with the CPU and instruction set that recorded them), so the
//! suite on any other machine compares itself with that one:
//!
//! - the engine, bit for bit: both real models' logits at every position of a greedy
//!   continuation after a long and a short prompt (the prefill, the key tiles, the decode step);
//! - the engine in a child process per instruction set this CPU has (`RETASK_ISA`), against
//!   this process: the same bits from the scalar kernels as from the vector ones (SmolLM2 on
//!   the short prompt; the scalar kernels take minutes for the long one);
//! - the sentence embedder within a tolerance (its f32 products are the `gemm` crate's, which
//!   picks its kernels and blocking from the CPU), and the retrieval that the RAG variants put
//!   in their prompts: f_gs(S) and f_s(G) of every source sequence of the evaluation must rank
//!   the same top 3 wherever the recorded scores are not within the tolerance of a tie.
//!
//! Recording them again (after a change that is meant to change the numbers):
//! `RETASK_RECORD_CROSS_CPU=1 cargo test --release cross_cpu` writes the fixtures instead of
//! comparing; commit them with the CPU named in them.

use crate::support::embed::default_embedder;
use crate::support::models::{llm, model_path, GEMMA3, SMOLLM2};
use crate::support::retrieval::databases;
use crate::support::store::sha256_hex;
use retask::data::Dataset;
use retask::engine::embed::Embedder;
use retask::engine::quant::Isa;
use retask::engine::{Llm, Message};
use retask::transfer::rag;
use retask::transfer::TransferTask;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// Greedy steps after each prompt whose logits are hashed.
const STEPS: usize = 16;
/// Embedding components may differ by this much between CPUs (gemm's summation order).
const EMBED_TOLERANCE: f32 = 2e-5;
/// Retrieval scores within this of each other are a tie whose order the CPU may decide.
const SCORE_TIE: f32 = 1e-4;
/// Documents retrieved per query: the RAG variants' top 3 and one more, to see the margin.
const RETRIEVED: usize = 4;
/// Marks the child process's line of output.
const CHILD_LINE: &str = "CROSS-CPU-BITS ";

fn fixture_path(file: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/cross-cpu")
        .join(file)
}

fn recording() -> bool {
    std::env::var_os("RETASK_RECORD_CROSS_CPU").is_some()
}

/// The machine a fixture was recorded on, as the suite reports it on a mismatch.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
struct Machine {
    cpu: String,
    isa: String,
}

fn this_machine() -> Machine {
    Machine {
        cpu: retask::eval::cpu_model(),
        isa: Isa::detect().name().into(),
    }
}

fn read_fixture<T: serde::de::DeserializeOwned>(file: &str) -> T {
    let path = fixture_path(file);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| {
        panic!(
            "cannot read {}: {e} (record it with RETASK_RECORD_CROSS_CPU=1)",
            path.display()
        )
    });
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn write_fixture<T: Serialize>(file: &str, value: &T) {
    let path = fixture_path(file);
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    let text = serde_json::to_string_pretty(value).unwrap() + "\n";
    std::fs::write(&path, text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    eprintln!("recorded {}", path.display());
}

// ---- the engine ------------------------------------------------------------------------------

/// One prompt's greedy continuation and the hash of every logit computed on the way.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
struct ContinuationBits {
    case: String,
    prompt_tokens: usize,
    /// The greedy tokens, one per step.
    greedy: Vec<u32>,
    /// sha256 of the little-endian bytes of the logits after the prompt and after each greedy
    /// token but the last, concatenated.
    logits_sha256: String,
    /// The ten largest logits after the prompt (token, value), to show how far apart two
    /// machines are when the hashes differ.
    top10: Vec<(u32, f32)>,
}

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
struct ModelBits {
    model: String,
    model_sha256: String,
    cases: Vec<ContinuationBits>,
}

#[derive(Serialize, Deserialize, Debug)]
struct EngineFixture {
    recorded_on: Machine,
    models: Vec<ModelBits>,
}

/// The prompts: a transfer task as the pipeline's prompts carry one (about 900 tokens: more
/// than fifty key tiles, many prefill blocks) and a short question.
fn prompts(llm: &Llm) -> Vec<(String, String)> {
    let task = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/tasks/steak.json"),
    )
    .unwrap();
    let long = vec![
        Message::system(
            "You rewrite a household action sequence for a target kitchen, using only the \
             objects of the target scene.",
        ),
        Message::user(format!(
            "{task}\nRewrite the source sequence for the target scene, one step per line."
        )),
    ];
    let short = vec![Message::user(
        "Name three tools you would use to cook rice.",
    )];
    vec![
        ("steak-task".into(), llm.render_chat(&long).unwrap()),
        ("short-question".into(), llm.render_chat(&short).unwrap()),
    ]
}

fn argmax(logits: &[f32]) -> u32 {
    let mut best = 0;
    for (i, &v) in logits.iter().enumerate() {
        if v > logits[best] {
            best = i;
        }
    }
    best as u32
}

fn continuation_bits(llm: &Llm, case: &str, prompt: &str) -> ContinuationBits {
    let tokens = llm.tokenizer().encode(prompt).unwrap();
    let model = llm.model();
    let mut cache = model.new_cache();
    let mut logits = model.forward_one(&tokens, &mut cache).unwrap();
    let mut top: Vec<(u32, f32)> = logits
        .iter()
        .enumerate()
        .map(|(i, &v)| (i as u32, v))
        .collect();
    top.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    top.truncate(10);
    let mut hash = Sha256::new();
    let mut greedy = Vec::with_capacity(STEPS);
    for step in 0..STEPS {
        for v in &logits {
            hash.update(v.to_le_bytes());
        }
        let next = argmax(&logits);
        greedy.push(next);
        if step + 1 < STEPS {
            logits = model.forward_one(&[next], &mut cache).unwrap();
        }
    }
    ContinuationBits {
        case: case.into(),
        prompt_tokens: tokens.len(),
        greedy,
        logits_sha256: hash.finalize().iter().map(|b| format!("{b:02x}")).collect(),
        top10: top,
    }
}

/// Model `id`'s bits for the prompts named `cases` (all when `None`).
fn model_bits(id: &str, cases: Option<&[&str]>) -> ModelBits {
    let llm = llm(id);
    let file = std::fs::read(model_path(id)).unwrap();
    ModelBits {
        model: id.into(),
        model_sha256: sha256_hex(&file),
        cases: prompts(&llm)
            .iter()
            .filter(|(case, _)| cases.is_none_or(|names| names.contains(&case.as_str())))
            .map(|(case, prompt)| continuation_bits(&llm, case, prompt))
            .collect(),
    }
}

/// What the per-instruction-set children compute: the short prompt only, since the scalar
/// kernels take minutes for the long one.
const CHILD_CASES: &[&str] = &["short-question"];

fn differences(recorded: &ModelBits, ours: &ModelBits) -> Vec<String> {
    let mut out = Vec::new();
    for (r, o) in recorded.cases.iter().zip(&ours.cases) {
        if r == o {
            continue;
        }
        let top_diff = r
            .top10
            .iter()
            .zip(&o.top10)
            .map(|(a, b)| {
                if a.0 == b.0 {
                    format!("{:e}", (a.1 - b.1).abs())
                } else {
                    format!("token {} vs {}", a.0, b.0)
                }
            })
            .collect::<Vec<_>>()
            .join(", ");
        out.push(format!(
            "{} / {}: prompt tokens {} vs {}, greedy {:?} vs {:?}, logits hash {} vs {}, \
             top-10 differences [{top_diff}]",
            recorded.model,
            r.case,
            r.prompt_tokens,
            o.prompt_tokens,
            r.greedy,
            o.greedy,
            &r.logits_sha256[..12],
            &o.logits_sha256[..12],
        ));
    }
    out
}

#[test]
fn both_models_compute_the_same_logits_bits_as_the_recording_machine() {
    let ours = EngineFixture {
        recorded_on: this_machine(),
        models: vec![model_bits(SMOLLM2, None), model_bits(GEMMA3, None)],
    };
    if recording() {
        write_fixture("engine.json", &ours);
        return;
    }
    let recorded: EngineFixture = read_fixture("engine.json");
    let mut problems = Vec::new();
    for (r, o) in recorded.models.iter().zip(&ours.models) {
        assert_eq!(r.model, o.model);
        assert_eq!(
            r.model_sha256, o.model_sha256,
            "{}: the model file is not the one the fixture was recorded with",
            r.model
        );
        problems.extend(differences(r, o));
    }
    assert!(
        problems.is_empty(),
        "this machine ({:?}) computes other logits than the one that recorded \
         tests/fixtures/cross-cpu/engine.json ({:?}):\n{}",
        ours.recorded_on,
        recorded.recorded_on,
        problems.join("\n")
    );
}

/// Run by [`every_instruction_set_gives_the_same_bits`] in a child process under `RETASK_ISA`;
/// prints SmolLM2's bits for [`CHILD_CASES`] on one line.
#[test]
#[ignore = "a child process of every_instruction_set_gives_the_same_bits"]
fn child_prints_smollm2_bits() {
    let bits = model_bits(SMOLLM2, Some(CHILD_CASES));
    println!(
        "{CHILD_LINE}{} {}",
        Isa::detect().name(),
        serde_json::to_string(&bits).unwrap()
    );
}

#[test]
fn every_instruction_set_gives_the_same_bits() {
    let ours = model_bits(SMOLLM2, Some(CHILD_CASES));
    for isa in Isa::available() {
        // RETASK_ISA names every level but the best, which is the default.
        let output = std::process::Command::new(std::env::current_exe().unwrap())
            .args([
                "--exact",
                "cross_cpu::child_prints_smollm2_bits",
                "--ignored",
                "--nocapture",
                "--test-threads=1",
            ])
            .env("RETASK_ISA", isa.name())
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&output.stdout);
        assert!(
            output.status.success(),
            "the {} child failed:\n{stdout}\n{}",
            isa.name(),
            String::from_utf8_lossy(&output.stderr)
        );
        let line = stdout
            .lines()
            .find_map(|l| l.find(CHILD_LINE).map(|at| &l[at + CHILD_LINE.len()..]))
            .unwrap_or_else(|| panic!("the {} child printed no bits:\n{stdout}", isa.name()));
        let (ran, json) = line.split_once(' ').unwrap();
        assert_eq!(
            ran,
            isa.name(),
            "the child ran other kernels than asked for"
        );
        let theirs: ModelBits = serde_json::from_str(json).unwrap();
        let problems = differences(&ours, &theirs);
        assert!(
            problems.is_empty(),
            "{} kernels compute other bits than {}:\n{}",
            isa.name(),
            Isa::detect().name(),
            problems.join("\n")
        );
    }
}

// ---- the embedder and retrieval --------------------------------------------------------------

#[derive(Serialize, Deserialize, Debug)]
struct EmbeddingCase {
    text: String,
    vector: Vec<f32>,
}

/// One query's documents, best first: (video id, cosine score).
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
struct QueryHits {
    query: String,
    hits: Vec<(String, f32)>,
}

#[derive(Serialize, Deserialize, Debug)]
struct RetrievalFixture {
    recorded_on: Machine,
    embeddings: Vec<EmbeddingCase>,
    /// f_gs(S) and f_s(G) of every source record of the evaluation's pairs.
    queries: Vec<QueryHits>,
}

fn retrieval_bits() -> RetrievalFixture {
    let embedder = default_embedder(2);
    let texts = [
        "Take the steak out of the fridge",
        "cut the onion on the chopping board with a knife",
        "A kitchen with a stove, a pot on it and a closed cabinet.",
    ];
    let embeddings = texts
        .iter()
        .map(|t| EmbeddingCase {
            text: (*t).into(),
            vector: embedder.embed_one(t).unwrap(),
        })
        .collect();
    let dataset = Dataset::load_default().unwrap();
    let sources: BTreeSet<&str> = dataset
        .pairs
        .iter()
        .map(|p| p.source_video.as_str())
        .collect();
    let mut queries = Vec::new();
    for video in sources {
        let pair = dataset
            .pairs
            .iter()
            .find(|p| p.source_video == video)
            .unwrap();
        let task = TransferTask::from_eval_pair(&dataset, pair).unwrap();
        let (goal_step, spatial) = rag::retrieve(
            databases(),
            &task.source_sequence,
            &task.source_scene,
            RETRIEVED,
        )
        .unwrap();
        queries.push(QueryHits {
            query: format!("f_gs({video})"),
            hits: goal_step
                .iter()
                .map(|h| (h.document.video_id.clone(), h.score))
                .collect(),
        });
        queries.push(QueryHits {
            query: format!("f_s({video})"),
            hits: spatial
                .iter()
                .map(|h| (h.document.video_id.clone(), h.score))
                .collect(),
        });
    }
    RetrievalFixture {
        recorded_on: this_machine(),
        embeddings,
        queries,
    }
}

/// Where `ours` ranks the top 3 otherwise than `recorded` at a position the recorded scores
/// decide (not within [`SCORE_TIE`] of the next one), or a score moved by more than that.
fn ranking_problems(recorded: &QueryHits, ours: &QueryHits) -> Vec<String> {
    let mut out = Vec::new();
    for (i, (r, o)) in recorded.hits.iter().zip(&ours.hits).enumerate().take(3) {
        if (r.1 - o.1).abs() > SCORE_TIE {
            out.push(format!(
                "{}: rank {} score {} vs {}",
                recorded.query,
                i + 1,
                r.1,
                o.1
            ));
        }
        let tied = |j: usize| {
            recorded
                .hits
                .get(j)
                .is_some_and(|other| (other.1 - r.1).abs() <= SCORE_TIE)
        };
        let decided = (i == 0 || !tied(i - 1)) && !tied(i + 1);
        if decided && r.0 != o.0 {
            out.push(format!(
                "{}: rank {} is {} here, {} on the recording machine",
                recorded.query,
                i + 1,
                o.0,
                r.0
            ));
        }
    }
    out
}

#[test]
fn embeddings_and_retrieved_documents_match_the_recording_machine() {
    let ours = retrieval_bits();
    if recording() {
        write_fixture("retrieval.json", &ours);
        return;
    }
    let recorded: RetrievalFixture = read_fixture("retrieval.json");
    let mut problems = Vec::new();
    let mut largest = 0.0f32;
    for (r, o) in recorded.embeddings.iter().zip(&ours.embeddings) {
        assert_eq!(r.text, o.text);
        let diff = r
            .vector
            .iter()
            .zip(&o.vector)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        largest = largest.max(diff);
        if diff > EMBED_TOLERANCE {
            problems.push(format!(
                "embedding of {:?}: max difference {diff:e}",
                r.text
            ));
        }
    }
    assert_eq!(
        recorded.queries.len(),
        ours.queries.len(),
        "the dataset's source records changed since the fixture was recorded"
    );
    for (r, o) in recorded.queries.iter().zip(&ours.queries) {
        assert_eq!(r.query, o.query);
        problems.extend(ranking_problems(r, o));
    }
    eprintln!(
        "embeddings within {largest:e} of {:?}'s; {} queries compared",
        recorded.recorded_on,
        ours.queries.len()
    );
    assert!(
        problems.is_empty(),
        "this machine ({:?}) embeds or retrieves otherwise than the one that recorded \
         tests/fixtures/cross-cpu/retrieval.json ({:?}):\n{}",
        ours.recorded_on,
        recorded.recorded_on,
        problems.join("\n")
    );
}

#[test]
fn a_reordered_decided_rank_is_a_problem_and_a_tie_is_not() {
    let hits = |v: &[(&str, f32)]| QueryHits {
        query: "q".into(),
        hits: v.iter().map(|(d, s)| ((*d).into(), *s)).collect(),
    };
    let recorded = hits(&[("a", 0.9), ("b", 0.8), ("c", 0.70005), ("d", 0.7)]);
    // c and d are within the tie tolerance: either may be third.
    let swapped_tie = hits(&[("a", 0.9), ("b", 0.8), ("d", 0.70004), ("c", 0.7)]);
    assert!(ranking_problems(&recorded, &swapped_tie).is_empty());
    // a and b are not: a swap there changes what a prompt shows first.
    let swapped = hits(&[("b", 0.9), ("a", 0.8), ("c", 0.70005), ("d", 0.7)]);
    assert_eq!(ranking_problems(&recorded, &swapped).len(), 2);
    let moved = hits(&[("a", 0.9), ("b", 0.81), ("c", 0.70005), ("d", 0.7)]);
    assert_eq!(ranking_problems(&recorded, &moved).len(), 1);
}
