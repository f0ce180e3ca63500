//! A real small evaluation (SmolLM2; a plain and a retrieval variant and the rule baseline, on
//! three pairs that fall in the three inclusion ranges; real retrieval databases): summary
//! tables, figure and summary.json agree with results.jsonl; a run killed with SIGKILL in the
//! middle of a batch and resumed answers that batch's finished calls from calls.jsonl and gives
//! the same records as an uninterrupted one; shards merged equal one run.
//!
//! The run is kept small because CI runs it on two cores: each LLM record is a whole transfer
//! (about ten model calls). The report's browser test (`report_run`) reads the same run.

use crate::support::models::{llm, model_path, SMOLLM2};
use crate::support::retrieval::databases;
use retask::data::Dataset;
use retask::eval::results::{read_records, RESULTS_FILE};
use retask::eval::summary::{range_of, Filter};
use retask::eval::{
    self, EvalConfig, EvalRecord, ModelIdentity, Models, RunInfo, Selection, Shard, Summary, System,
};
use retask::transfer::pipeline::TransferOptions;
use retask::transfer::stages::Stage;
use std::path::Path;
use std::process::Command;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// Pairs of the small run: a three-step source video whose pairs are all feasible, at
/// inclusion 0, 1/3 and 1 (one pair per inclusion range of the success table).
const PAIRS: [&str; 3] = [
    "74e37c3b-9b5d-41ef-a806-61000cb6857c@000",
    "74e37c3b-9b5d-41ef-a806-61000cb6857c@020",
    "74e37c3b-9b5d-41ef-a806-61000cb6857c@100",
];

/// The systems of the small run: one variant without retrieval, one with, and the baseline.
const SYSTEMS: [System; 3] = [System::Direct, System::PropertyRag, System::RuleBaseline];

/// The same run through the binary, as `retask eval` is given it.
const CLI_VARIANTS: &str = "direct,property-rag,rule-baseline";

/// A `--pairs` file naming [`PAIRS`].
fn pairs_file(dir: &Path) -> std::path::PathBuf {
    let path = dir.join("pairs.txt");
    std::fs::write(&path, PAIRS.join("\n") + "\n").unwrap();
    path
}

fn dataset() -> &'static Dataset {
    static DATA: OnceLock<Dataset> = OnceLock::new();
    DATA.get_or_init(|| Dataset::load_default().unwrap())
}

/// What `retask eval --rounds 1 --seed 42` runs with.
fn options() -> TransferOptions {
    TransferOptions {
        sampling: retask::engine::SamplingOptions {
            seed: 42,
            ..retask::transfer::pipeline::default_sampling()
        },
        refinement_rounds: 1,
        ..TransferOptions::default()
    }
}

fn config(out: &Path, systems: Vec<System>, selection: Selection) -> EvalConfig {
    EvalConfig {
        systems,
        selection,
        seed: 42,
        out: out.to_owned(),
        batch_pairs: 3,
        transfer: options(),
        prompt_hash: eval::prompt_hash(),
    }
}

fn run_info(identity: &ModelIdentity, systems: Vec<System>, pairs: usize) -> RunInfo {
    RunInfo {
        command: "test".into(),
        model: identity.id.clone(),
        model_sha256: identity.sha256.clone(),
        seed: 42,
        prompt_hash: eval::prompt_hash(),
        machine: eval::cpu_model(),
        threads: 2,
        pairs,
        systems,
        ..RunInfo::default()
    }
}

pub struct SmallRun {
    pub dir: tempfile::TempDir,
    pub identity: ModelIdentity,
    pub records: Vec<EvalRecord>,
    pub summary: Summary,
}

/// The small run, in process, once per test process.
pub fn small_run() -> &'static SmallRun {
    static RUN: OnceLock<SmallRun> = OnceLock::new();
    RUN.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let identity = ModelIdentity {
            id: SMOLLM2.into(),
            sha256: eval::sha256_file(&model_path(SMOLLM2)).unwrap(),
        };
        let list = pairs_file(dir.path());
        let selection = Selection {
            pairs: Some((list, PAIRS.iter().map(|p| p.to_string()).collect())),
            ..Selection::default()
        };
        let config = config(dir.path(), SYSTEMS.to_vec(), selection);
        let mut model = llm(SMOLLM2);
        let mut calls = 0;
        let outcome = eval::run(
            dataset(),
            &config,
            Models {
                generator: Some((&mut *model, identity.clone())),
                databases: Some(databases()),
                judge: None,
            },
            &mut |_| calls += 1,
        )
        .unwrap();
        assert_eq!(outcome.made, PAIRS.len() * SYSTEMS.len());
        assert_eq!(calls, outcome.made + 1, "progress after every record");
        let info = run_info(&identity, SYSTEMS.to_vec(), PAIRS.len());
        let summary = eval::write_summary(dir.path(), &info, None).unwrap();
        let (records, torn) = read_records(&dir.path().join(RESULTS_FILE)).unwrap();
        assert!(torn.is_none());
        SmallRun {
            dir,
            identity,
            records,
            summary,
        }
    })
}

/// In a batch of tasks whose variants run different numbers of stages before their first Φts
/// (direct two, property-rag five), a rewrite still starts from all of its first Φts prompt:
/// the prefix cache's room covers the calls of every live chain in the two rounds between
/// them. The room was once counted per variant without them, and in the full run's batches
/// of four pairs about half the first rewrites recomputed their Φts prompt from G_t's end.
#[test]
fn every_rewrite_in_a_batch_starts_from_its_first_target_sequence_prompt() {
    let run = small_run();
    let mut rewrites = 0;
    for record in &run.records {
        let Some(transfer) = &record.transfer else {
            continue;
        };
        let first = transfer
            .calls
            .iter()
            .find(|c| c.stage == Stage::TargetSequence && c.round == 0);
        for rewrite in transfer
            .calls
            .iter()
            .filter(|c| c.stage == Stage::TargetSequence && c.round == 1 && c.computed)
        {
            let first = first.expect("a rewrite follows a first Φts");
            rewrites += 1;
            // All but the end of the user's turn and the assistant's header (a few tokens).
            assert!(
                rewrite.reused_prompt_tokens + 8 >= first.prompt_tokens,
                "{}: the rewrite reused {} of {} tokens; its first Φts prompt has {}",
                record.key.system,
                rewrite.reused_prompt_tokens,
                rewrite.prompt_tokens,
                first.prompt_tokens
            );
        }
    }
    assert!(
        rewrites > 0,
        "SmolLM2's first plans fail here, so chains rewrite"
    );
}

#[test]
fn the_summary_tables_and_figure_agree_with_the_records() {
    let run = small_run();
    assert_eq!(run.records.len(), PAIRS.len() * SYSTEMS.len());
    for filter in [Filter::Requirements, Filter::Predicted] {
        let table = run
            .summary
            .success
            .iter()
            .find(|t| t.filter == filter)
            .unwrap();
        for row in &table.rows {
            let mine: Vec<&EvalRecord> = run
                .records
                .iter()
                .filter(|r| r.key.system == row.system && filter.passes(r))
                .collect();
            assert_eq!(
                row.total.filtered,
                mine.len(),
                "{:?} {filter:?}",
                row.system
            );
            assert_eq!(
                row.total.success,
                mine.iter().filter(|r| r.verdict.success).count()
            );
            for (i, cell) in row.ranges.iter().enumerate() {
                let n = mine
                    .iter()
                    .filter(|r| range_of(r.inclusion_ratio) == i)
                    .count();
                assert_eq!(cell.filtered, n);
            }
        }
    }
    for record in &run.records {
        // Success is exactly the conjunction of the criteria.
        let v = &record.verdict;
        let expected =
            v.grounded.pass && v.roles.pass && v.executable.as_ref().is_none_or(|e| e.pass);
        assert_eq!(
            v.success,
            expected && record.error.is_none(),
            "{:?}",
            record.key
        );
        if record.key.system == System::RuleBaseline {
            assert!(record.baseline.is_some() && v.executable.is_none());
        } else if record.error.is_none() {
            let t = record.transfer.as_ref().unwrap();
            assert_eq!(record.target_actions, t.target_sequence.performed().count());
            assert!(
                record.activity.is_some(),
                "{:?}: every variant has a C",
                record.key
            );
        }
    }
    let text = std::fs::read_to_string(run.dir.path().join(eval::SUMMARY_JSON)).unwrap();
    let parsed: Summary = serde_json::from_str(&text).unwrap();
    assert_eq!(&parsed, &run.summary);
    let md = std::fs::read_to_string(run.dir.path().join(eval::SUMMARY_MD)).unwrap();
    for system in SYSTEMS {
        assert!(
            md.contains(system.label()),
            "{} missing from summary.md",
            system.label()
        );
    }
    assert!(md.contains("GPT-4o Property (RAG) (paper) | 96.0 | 95.9 | 98.1 | 97.0 (318 / 328)"));
    let svg = std::fs::read_to_string(run.dir.path().join(eval::FIGURE_SVG)).unwrap();
    assert!(svg.starts_with("<svg"), "{}", &svg[..svg.len().min(80)]);
    assert!(svg.contains("inclusion ratio") && svg.contains("Property (RAG)"));
    assert_png_draws_every_curve(&run.dir.path().join(eval::FIGURE_PNG), &run.summary);
    // The records' JSON Schema accepts every line.
    let schema = EvalRecord::json_schema();
    let validator = jsonschema::validator_for(&schema).unwrap();
    for line in std::fs::read_to_string(run.dir.path().join(RESULTS_FILE))
        .unwrap()
        .lines()
    {
        let value: serde_json::Value = serde_json::from_str(line).unwrap();
        assert!(validator.is_valid(&value));
    }
}

#[test]
fn a_run_killed_with_sigkill_resumes_to_the_same_records() {
    let run = small_run();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out").to_str().unwrap().to_owned();
    let list = pairs_file(dir.path());
    let args = [
        "eval",
        "--model",
        SMOLLM2,
        "--variants",
        CLI_VARIANTS,
        "--pairs",
        list.to_str().unwrap(),
        // One pair a batch: its records reach the disk before the next pair starts, so there
        // is a moment to kill it in; and the records must not depend on the batch size.
        "--batch",
        "1",
        "--rounds",
        "1",
        "--threads",
        "2",
        "--out",
        &out,
    ];
    let results = Path::new(&out).join(RESULTS_FILE);
    let mut child = Command::new(env!("CARGO_BIN_EXE_retask"))
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Kill it in the middle of its second batch: once the first pair's LLM records are on
    // disk (the baseline's come first, at once) and the second pair's first calls are in
    // calls.jsonl, which the first pair's batch left empty.
    let calls = Path::new(&out).join(retask::eval::journal::CALLS_FILE);
    let deadline = Instant::now() + Duration::from_secs(1200);
    let llm_lines_at_kill = loop {
        let llm_lines = std::fs::read_to_string(&results)
            .unwrap_or_default()
            .lines()
            .filter(|l| !l.contains("\"rule-baseline\""))
            .count();
        let journaled = std::fs::read_to_string(&calls)
            .unwrap_or_default()
            .lines()
            .count();
        if (llm_lines > 0 && journaled >= 2) || Instant::now() > deadline {
            break llm_lines;
        }
        if let Some(status) = child.try_wait().unwrap() {
            panic!("the run ended before it could be killed: {status}");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let (partial, _) = read_records(&results).unwrap();
    assert!(partial.len() < run.records.len(), "killed before the end");
    assert!(
        llm_lines_at_kill > 0,
        "killed after the first pair's records"
    );
    // The killed run's run.json names its model and the time it spent up to its last batch,
    // and its directory can be summarized as it is.
    let at_kill = eval::read_run(Path::new(&out)).unwrap().expect("run.json");
    assert_eq!(at_kill.model_sha256, run.identity.sha256);
    assert!(at_kill.wall_seconds > 0.0, "{at_kill:?}");
    crate::support::cli::retask_ok(["eval", "summarize", &out]);
    let partial_summary: Summary = serde_json::from_str(
        &std::fs::read_to_string(Path::new(&out).join("summary.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(partial_summary.records, partial.len());
    let resumed_run = Command::new(env!("CARGO_BIN_EXE_retask"))
        .args(args)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&resumed_run.stderr);
    assert!(resumed_run.status.success(), "{stderr}");
    // The interrupted batch's calls were answered from calls.jsonl, not computed again.
    let replayed: usize = stderr
        .split_once(" model calls of an interrupted batch")
        .and_then(|(before, _)| before.rsplit(", ").next())
        .and_then(|n| n.trim().parse().ok())
        .unwrap_or_else(|| panic!("no replayed calls reported: {stderr}"));
    assert!(replayed >= 2, "{replayed} calls replayed: {stderr}");
    assert_eq!(
        std::fs::metadata(&calls).unwrap().len(),
        0,
        "calls.jsonl is emptied once every batch's records are in"
    );
    let (mut resumed, torn) = read_records(&results).unwrap();
    assert!(torn.is_none());
    resumed.sort_by(|a, b| a.key.cmp(&b.key));
    let mut expected = run.records.clone();
    expected.sort_by(|a, b| a.key.cmp(&b.key));
    assert_eq!(resumed.len(), expected.len(), "nothing lost or duplicated");
    for (a, b) in resumed.iter().zip(&expected) {
        assert_eq!(a.reproducible_part(), b.reproducible_part(), "{:?}", a.key);
    }
    let info = eval::read_run(Path::new(&out)).unwrap().unwrap();
    assert_eq!(info.model_sha256, run.identity.sha256);
    assert!(
        info.wall_seconds > at_kill.wall_seconds,
        "the resumed run's wall time adds to the killed one's: {} after {}",
        info.wall_seconds,
        at_kill.wall_seconds
    );
}

/// The identity rule-baseline runs are keyed by.
fn no_model() -> ModelIdentity {
    ModelIdentity {
        id: eval::runner::NO_MODEL.into(),
        sha256: eval::runner::NO_MODEL.into(),
    }
}

/// Runs the rule baseline (no model) on the first `limit` pairs, or a shard of them, into `dir`.
fn baseline_run(dir: &Path, limit: usize, shard: Option<Shard>) -> eval::RunOutcome {
    let selection = Selection {
        limit: Some(limit),
        shard,
        ..Selection::default()
    };
    eval::run(
        dataset(),
        &config(dir, vec![System::RuleBaseline], selection),
        Models {
            generator: None,
            databases: None,
            judge: None,
        },
        &mut |_| {},
    )
    .unwrap()
}

#[test]
fn shards_merged_equal_one_run() {
    // The baseline needs no model, so twelve pairs cost nothing; the merge logic is the same
    // for every system.
    let systems = vec![System::RuleBaseline];
    let none = no_model();
    let run_into = |dir: &Path, shard: Option<Shard>| {
        let outcome = baseline_run(dir, 12, shard);
        eval::write_summary(
            dir,
            &run_info(&none, systems.clone(), outcome.selected_pairs),
            None,
        )
        .unwrap()
    };
    let whole = tempfile::tempdir().unwrap();
    let one = run_into(whole.path(), None);
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    let first = run_into(a.path(), Some("1/2".parse().unwrap()));
    let second = run_into(b.path(), Some("2/2".parse().unwrap()));
    assert_eq!(first.records + second.records, one.records);
    let merged_dir = tempfile::tempdir().unwrap();
    let merged = eval::merge(
        &[a.path().to_owned(), b.path().to_owned()],
        merged_dir.path(),
        "test",
    )
    .unwrap();
    assert_eq!(merged.success, one.success);
    assert_eq!(merged.criteria, one.criteria);
    assert_eq!(merged.curves, one.curves);
    assert_eq!(merged.run.pairs, 12);
    // Runs of another seed are refused.
    let other = tempfile::tempdir().unwrap();
    let mut info = run_info(&none, systems.clone(), 6);
    info.seed = 7;
    std::fs::write(
        other.path().join(eval::RUN_FILE),
        serde_json::to_string(&info).unwrap(),
    )
    .unwrap();
    let err = eval::merge(
        &[a.path().to_owned(), other.path().to_owned()],
        tempfile::tempdir().unwrap().path(),
        "test",
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("seed"), "{err}");
    assert!("0/2".parse::<Shard>().is_err() && "3/2".parse::<Shard>().is_err());
}

/// While one process writes an output directory, a second `retask eval` into it, and a
/// re-judging of its records, are refused with the directory's results file named; once the
/// writer is done, the same command runs.
#[test]
fn a_second_writer_of_one_directory_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().to_str().unwrap();
    baseline_run(dir.path(), 2, None);
    let writer = eval::results::ResultsFile::open(dir.path()).unwrap();
    let args = [
        "eval",
        "--variants",
        "rule-baseline",
        "--limit",
        "3",
        "--out",
        out,
    ];
    let second = Command::new(env!("CARGO_BIN_EXE_retask"))
        .args(args)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert!(!second.status.success(), "{stderr}");
    let path = dir.path().join(RESULTS_FILE);
    assert!(
        stderr.contains(&path.display().to_string()) && stderr.contains("another process"),
        "{stderr}"
    );
    let err = eval::rejudge_dir(dataset(), dir.path())
        .unwrap_err()
        .to_string();
    assert!(err.contains("another process"), "{err}");
    let (records, _) = read_records(&path).unwrap();
    assert_eq!(records.len(), 2, "the refused runs wrote nothing");
    drop(writer);
    crate::support::cli::retask_ok(args);
    let (records, _) = read_records(&path).unwrap();
    assert_eq!(records.len(), 3);
}

#[test]
fn a_torn_last_line_is_cut_off_and_redone() {
    let dir = tempfile::tempdir().unwrap();
    let systems = vec![System::RuleBaseline];
    let none_config = config(
        dir.path(),
        systems.clone(),
        Selection {
            limit: Some(6),
            ..Selection::default()
        },
    );
    let models = || Models {
        generator: None,
        databases: None,
        judge: None,
    };
    eval::run(dataset(), &none_config, models(), &mut |_| {}).unwrap();
    let path = dir.path().join(RESULTS_FILE);
    let full = std::fs::read_to_string(&path).unwrap();
    // Keep four records and half of the fifth, as a power cut would.
    let lines: Vec<&str> = full.split_inclusive('\n').collect();
    let torn = format!("{}{}", lines[..4].concat(), &lines[4][..lines[4].len() / 2]);
    std::fs::write(&path, torn).unwrap();
    let outcome = eval::run(dataset(), &none_config, models(), &mut |_| {}).unwrap();
    assert_eq!((outcome.resumed, outcome.made), (4, 2));
    let (records, torn) = read_records(&path).unwrap();
    assert!(torn.is_none());
    let (before, _) = {
        std::fs::write(dir.path().join("full.jsonl"), &full).unwrap();
        read_records(&dir.path().join("full.jsonl")).unwrap()
    };
    let strip = |rs: Vec<EvalRecord>| {
        let mut v: Vec<EvalRecord> = rs.into_iter().map(|r| r.reproducible_part()).collect();
        v.sort_by(|a, b| a.key.cmp(&b.key));
        v
    };
    assert_eq!(strip(records), strip(before));
    // A complete line that is not a record is an error naming the file and line.
    std::fs::write(&path, format!("{}not json\n", lines[0])).unwrap();
    let err = eval::run(dataset(), &none_config, models(), &mut |_| {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("results.jsonl:2:"), "{err}");
}

/// The agreement plumbing, on the baseline (no model): labels that contradict the judge on
/// three records give accuracy 8/11 and list exactly those three, a label of another prompt
/// version and one written for another S_t of its key are left out (the latter counted in the
/// summary), and a malformed label file is named. (These labels test the counting,
/// not the judge: the judge's agreement with labels made by reading is in results/.)
#[test]
fn hand_labels_give_the_judges_agreement_and_list_the_disagreements() {
    use retask::eval::labels::{sequence_fingerprint, HandLabel};
    let dir = tempfile::tempdir().unwrap();
    let outcome = baseline_run(dir.path(), 12, None);
    let info = run_info(
        &no_model(),
        vec![System::RuleBaseline],
        outcome.selected_pairs,
    );
    let (records, _) = read_records(&dir.path().join(RESULTS_FILE)).unwrap();
    assert_eq!(records.len(), 12);
    let mut labels: Vec<HandLabel> = records
        .iter()
        .enumerate()
        .map(|(i, r)| HandLabel {
            key: r.key.clone(),
            success: if i < 3 {
                !r.verdict.success
            } else {
                r.verdict.success
            },
            failed: "procedure".into(),
            reason: format!("label {i}"),
            // Half the labels carry the fingerprint of the S_t they were written for.
            sequence_sha256: (i % 2 == 0).then(|| sequence_fingerprint(r).unwrap()),
        })
        .collect();
    let mut stale = labels[5].clone();
    stale.key.prompt_hash = "an older prompt version".into();
    labels.push(stale);
    // A label written for another S_t of the same key (another build's run) is left out.
    let mut other_text = labels[7].clone();
    other_text.key = records[7].key.clone();
    other_text.success = !records[7].verdict.success;
    other_text.sequence_sha256 = Some("0".repeat(64));
    labels[7] = other_text;
    let labels_dir = tempfile::tempdir().unwrap();
    let lines: Vec<String> = labels
        .iter()
        .map(|l| serde_json::to_string(l).unwrap())
        .collect();
    std::fs::write(labels_dir.path().join("test.jsonl"), lines.join("\n")).unwrap();

    let summary = eval::write_summary(dir.path(), &info, Some(labels_dir.path())).unwrap();
    let rule = &summary.agreement[0];
    assert_eq!(
        rule.n, 11,
        "neither the stale label nor the one of another S_t is counted"
    );
    assert!((rule.accuracy - 8.0 / 11.0).abs() < 1e-12, "{rule:?}");
    assert_eq!(rule.confusion.iter().sum::<usize>(), 11);
    assert_eq!(summary.labels_of_other_texts, 1);
    let listed: Vec<&str> = summary
        .disagreements
        .iter()
        .map(|d| d.label_reason.as_str())
        .collect();
    assert_eq!(listed, ["label 0", "label 1", "label 2"]);
    for (d, r) in summary.disagreements.iter().zip(&records) {
        assert_eq!(d.pair_id, r.key.pair_id);
        assert_eq!(d.judge_success, r.verdict.success);
        assert_eq!(d.label_success, !r.verdict.success);
    }
    let md = std::fs::read_to_string(dir.path().join("summary.md")).unwrap();
    assert!(
        md.contains("Where the rule judge and the labels disagree"),
        "{md}"
    );
    assert!(md.contains(&records[0].key.pair_id), "{md}");
    assert!(md.contains("1 more labels have the key"), "{md}");

    std::fs::write(labels_dir.path().join("bad.jsonl"), "{\"key\": 3}\n").unwrap();
    let err = eval::write_summary(dir.path(), &info, Some(labels_dir.path()))
        .unwrap_err()
        .to_string();
    assert!(err.contains("bad.jsonl"), "{err}");
}

/// `summarize --rejudge` on a run this build judged changes nothing; a verdict that is not
/// this judge's (as after a judge fix) is put right, and everything else is kept.
#[test]
fn rejudging_restores_this_judges_verdicts_and_keeps_the_rest() {
    let dir = tempfile::tempdir().unwrap();
    baseline_run(dir.path(), 6, None);
    let path = dir.path().join(RESULTS_FILE);
    let (judged, _) = read_records(&path).unwrap();
    assert_eq!(eval::rejudge_dir(dataset(), dir.path()).unwrap(), 0);
    assert_eq!(read_records(&path).unwrap().0, judged);

    let mut tampered = judged.clone();
    tampered[2].verdict.success = !tampered[2].verdict.success;
    tampered[2]
        .verdict
        .grounded
        .problems
        .push("an old rule".into());
    eval::results::replace_records(&path, &tampered).unwrap();
    assert_eq!(eval::rejudge_dir(dataset(), dir.path()).unwrap(), 1);
    assert_eq!(read_records(&path).unwrap().0, judged);
}

/// `summarize --judge-model` gives every record with an S_t the LLM's procedure verdict and
/// folds it into success, as a run with `--judge-model` does, without rerunning the transfers:
/// the rule verdicts and everything the transfers recorded stay as they were; the summary
/// gets a procedure column and names the judge.
#[test]
fn summarize_with_a_judge_model_adds_the_procedure_verdicts() {
    let run = small_run();
    let dir = tempfile::tempdir().unwrap();
    for file in [RESULTS_FILE, "run.json"] {
        std::fs::copy(run.dir.path().join(file), dir.path().join(file)).unwrap();
    }
    let output = Command::new(env!("CARGO_BIN_EXE_retask"))
        .args(["eval", "summarize"])
        .arg(dir.path())
        .args(["--judge-model", SMOLLM2, "--threads", "2", "--labels"])
        .arg(dir.path().join("no-labels"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    let (records, _) = read_records(&dir.path().join(RESULTS_FILE)).unwrap();
    assert_eq!(records.len(), run.records.len());
    let mut judged = 0;
    for (after, before) in records.iter().zip(&run.records) {
        assert_eq!(after.key, before.key);
        assert_eq!(after.transfer, before.transfer);
        assert_eq!(after.tokens, before.tokens);
        assert_eq!(after.verdict.grounded, before.verdict.grounded);
        assert_eq!(after.verdict.roles, before.verdict.roles);
        assert_eq!(after.verdict.executable, before.verdict.executable);
        assert_eq!(after.verdict.rule_success(), before.verdict.success);
        match (&after.transfer, &after.verdict.procedure) {
            (Some(_), Some(procedure)) => {
                judged += 1;
                assert_eq!(procedure.model, SMOLLM2);
                assert!(!procedure.reason.trim().is_empty(), "{after:?}");
                assert_eq!(
                    after.verdict.success,
                    before.verdict.success && procedure.pass,
                    "success = rule success ∧ procedure: {after:?}"
                );
            }
            (None, None) => assert_eq!(after.verdict, before.verdict),
            (transfer, procedure) => panic!(
                "a procedure verdict ({}) must come with an S_t ({})",
                procedure.is_some(),
                transfer.is_some()
            ),
        }
    }
    assert!(judged > 0, "the small run has LLM transfers");
    assert!(stderr.contains(&format!("judged the procedure of {judged} records")));

    let info: RunInfo =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("run.json")).unwrap())
            .unwrap();
    assert_eq!(info.judge_model.as_deref(), Some(SMOLLM2));
    let summary: Summary =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("summary.json")).unwrap())
            .unwrap();
    for row in &summary.criteria {
        let with_plan = records
            .iter()
            .any(|r| r.key.system == row.system && r.transfer.is_some());
        assert_eq!(row.procedure.is_some(), with_plan, "{row:?}");
    }
    assert!(!summary
        .notes
        .iter()
        .any(|n| n.starts_with("No judge model")));
}

/// A `--pairs` file that is not there is named with the system's reason, once (the library's
/// error quotes its cause, which the binary's chain printed a second time).
#[test]
fn a_missing_pairs_file_is_named_with_its_reason_once() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no-such-pairs.txt");
    let output = Command::new(env!("CARGO_BIN_EXE_retask"))
        .args(["eval", "--pairs"])
        .arg(&missing)
        .arg("--out")
        .arg(dir.path().join("out"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "{stderr}");
    let reason = std::fs::read(&missing).unwrap_err().to_string();
    assert!(stderr.contains(&missing.display().to_string()), "{stderr}");
    assert_eq!(stderr.matches(&reason).count(), 1, "{stderr}");
}

/// The PNG figure decodes at the expected size and shows every curve that has a point: a
/// system's colour, which nothing else in the figure uses, covers at least its dots.
fn assert_png_draws_every_curve(path: &Path, summary: &Summary) {
    let file = std::fs::File::open(path).unwrap();
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .unwrap();
    let mut pixels = vec![0; reader.output_buffer_size()];
    let frame = reader.next_frame(&mut pixels).unwrap();
    assert_eq!(frame.color_type, png::ColorType::Rgb);
    assert_eq!(
        (frame.width, frame.height),
        (
            eval::plot::WIDTH * eval::plot::PNG_SCALE,
            eval::plot::HEIGHT * eval::plot::PNG_SCALE
        )
    );
    let count = |rgb: [u8; 3]| pixels.chunks_exact(3).filter(|p| *p == rgb).count();
    let mut drawn = 0;
    for curve in &summary.curves {
        if curve.points.iter().all(|p| p.rate.percent().is_none()) {
            continue;
        }
        let c = eval::plot::color(curve.system);
        let n = count([c.0, c.1, c.2]);
        assert!(n >= 40, "{:?}: {n} pixels of its colour", curve.system);
        drawn += 1;
    }
    assert!(drawn > 0, "no curve has a point");
    let dark = pixels
        .chunks_exact(3)
        .filter(|p| p.iter().all(|&v| v < 60))
        .count();
    assert!(
        dark > 2_000,
        "{dark} dark pixels: the text and axes are missing"
    );
}
