//! The committed results (`results/runs/*/`) and hand labels (`results/labels/`) agree with
//! each other and with this build: every label names a committed record, each committed
//! summary's judge agreement is what the committed records and labels give, re-judging the
//! committed records with this build's judge changes no verdict (so a judge change must come
//! with `retask eval summarize --rejudge` and the re-committed runs), and the README quotes
//! the baseline's committed figure.

use flate2::read::GzDecoder;
use retask::data::Dataset;
use retask::eval::judge::Judge;
use retask::eval::labels::{
    agreements, labels_of_other_texts, read_labels, sequence_fingerprint, HandLabel,
};
use retask::eval::plot;
use retask::eval::runner::rejudge;
use retask::eval::summary::Filter;
use retask::eval::{EvalRecord, RecordKey, Summary, System, FIGURE_PNG, FIGURE_SVG};
use std::collections::BTreeSet;
use std::io::Read;
use std::path::{Path, PathBuf};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn runs() -> Vec<PathBuf> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(root().join("results/runs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.join("results.jsonl.gz").exists())
        .collect();
    dirs.sort();
    assert!(dirs.len() >= 3, "committed runs: {dirs:?}");
    dirs
}

fn records(dir: &Path) -> Vec<EvalRecord> {
    let mut text = String::new();
    GzDecoder::new(std::fs::File::open(dir.join("results.jsonl.gz")).unwrap())
        .read_to_string(&mut text)
        .unwrap();
    text.lines()
        .enumerate()
        .map(|(i, l)| {
            serde_json::from_str(l).unwrap_or_else(|e| panic!("{}:{}: {e}", dir.display(), i + 1))
        })
        .collect()
}

fn summary(dir: &Path) -> Summary {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

fn labels() -> Vec<HandLabel> {
    read_labels(&root().join("results/labels")).unwrap()
}

#[test]
fn every_hand_label_names_a_committed_record_and_the_summaries_report_their_agreement() {
    let labels = labels();
    assert!(labels.len() >= 60, "{} labels", labels.len());
    let mut keys: BTreeSet<RecordKey> = BTreeSet::new();
    for dir in runs() {
        let records = records(&dir);
        keys.extend(records.iter().map(|r| r.key.clone()));
        let committed = summary(&dir);
        assert_eq!(committed.records, records.len(), "{}", dir.display());
        let recomputed = agreements(&records, &labels);
        assert_eq!(committed.agreement, recomputed, "{}", dir.display());
        assert_eq!(
            committed.labels_of_other_texts,
            labels_of_other_texts(&records, &labels),
            "{}",
            dir.display()
        );
    }
    let orphans: Vec<&RecordKey> = labels
        .iter()
        .map(|l| &l.key)
        .filter(|k| !keys.contains(*k))
        .collect();
    assert!(
        orphans.is_empty(),
        "labels of no committed record: {orphans:?}"
    );
    let distinct: BTreeSet<&RecordKey> = labels.iter().map(|l| &l.key).collect();
    assert_eq!(distinct.len(), labels.len(), "a record labelled twice");
}

/// Each committed label names the S_t it was written for (`sequence_sha256`, stamped by
/// `scripts/label-view.py`), and some committed record of its key has that S_t by this
/// build's fingerprint: the script and `sequence_fingerprint` agree, and no label describes a
/// text no committed run holds.
#[test]
fn every_hand_label_is_tied_to_the_committed_s_t_it_was_written_for() {
    let mut fingerprints: BTreeSet<(RecordKey, String)> = BTreeSet::new();
    for dir in runs() {
        for record in records(&dir) {
            if let Some(f) = sequence_fingerprint(&record) {
                fingerprints.insert((record.key.clone(), f));
            }
        }
    }
    for label in labels() {
        let read = label.sequence_sha256.clone().unwrap_or_else(|| {
            panic!("{:?}: a committed label without sequence_sha256", label.key)
        });
        assert!(
            fingerprints.contains(&(label.key.clone(), read)),
            "{:?}: no committed record of this key has the S_t the label was written for",
            label.key
        );
    }
}

#[test]
fn the_committed_verdicts_are_this_builds_judges() {
    let dataset = Dataset::load_default().unwrap();
    let judge = Judge::new(&dataset);
    for dir in runs() {
        for mut record in records(&dir) {
            let stored = record.verdict.clone();
            rejudge(&dataset, &judge, &mut record).unwrap();
            assert_eq!(
                record.verdict,
                stored,
                "{} {:?}: the judge changed; run `retask eval summarize DIR --rejudge` on \
                 the committed runs and commit them",
                dir.display(),
                record.key
            );
        }
    }
}

#[test]
fn the_readme_quotes_the_committed_rule_baseline_figure() {
    let baseline = summary(&root().join("results/runs/rule-baseline-600"));
    let table = baseline
        .success
        .iter()
        .find(|t| t.filter == Filter::Requirements)
        .unwrap();
    let row = table
        .rows
        .iter()
        .find(|r| r.system == System::RuleBaseline)
        .unwrap();
    let quoted = format!(
        "{:.1} % ({} / {})",
        row.total.percent().unwrap(),
        row.total.success,
        row.total.filtered
    );
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    assert!(readme.contains(&quoted), "README should quote {quoted}");
}

#[test]
fn the_committed_figures_and_tables_are_this_builds_drawing_of_the_committed_summaries() {
    for dir in runs() {
        let committed = summary(&dir);
        let redraw = "redraw it with `retask eval summarize DIR` and commit the figures";
        let md = std::fs::read_to_string(dir.join("summary.md")).unwrap();
        assert!(
            md == committed.to_markdown(),
            "{}: summary.md is not this build's rendering of summary.json; {redraw}",
            dir.display()
        );
        let svg = std::fs::read_to_string(dir.join(FIGURE_SVG)).unwrap();
        assert!(
            svg == plot::success_svg(&committed).unwrap(),
            "{}: {FIGURE_SVG} is not this build's drawing of summary.json; {redraw}",
            dir.display()
        );
        let png = std::fs::read(dir.join(FIGURE_PNG)).unwrap();
        assert!(
            png == plot::success_png(&committed).unwrap(),
            "{}: {FIGURE_PNG} is not this build's drawing of summary.json; {redraw}",
            dir.display()
        );
    }
}

/// The full SmolLM2 run (`…-600pairs`), or the newest snapshot of it (`…-600pairs-first<N>`).
fn full_run_snapshot() -> PathBuf {
    runs()
        .into_iter()
        .filter(|d| {
            d.file_name().and_then(|n| n.to_str()).is_some_and(|n| {
                n == "smollm2-135m-600pairs" || n.starts_with("smollm2-135m-600pairs-first")
            })
        })
        .max()
        .expect("a committed snapshot of the full run")
}

fn python_script(args: &[&std::ffi::OsStr]) -> String {
    let output = std::process::Command::new("python3")
        .arg(root().join("scripts/eval-continue.py"))
        .args(args)
        .output()
        .expect("python3 runs");
    assert!(
        output.status.success(),
        "eval-continue.py {args:?}: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8(output.stdout).unwrap()
}

/// `scripts/eval-continue.py` carries the full run from one machine to the next: its split
/// gives each shard directory exactly the records of the pairs `--shard K/N` selects (so the
/// resumed shard redoes none of them and runs no pair twice), and its snapshot of those
/// directories gives back the committed snapshot, record for record.
#[test]
fn the_full_runs_snapshot_splits_into_shards_and_back() {
    use retask::eval::{Selection, Shard};
    let snapshot = full_run_snapshot();
    let committed = records(&snapshot);
    let dataset = Dataset::load_default().unwrap();
    let work = tempfile::tempdir().unwrap();
    let prefix = work.path().join("run");
    python_script(&[
        "split".as_ref(),
        snapshot.join("results.jsonl.gz").as_os_str(),
        prefix.as_os_str(),
        "2".as_ref(),
    ]);
    let mut shard_dirs = Vec::new();
    for k in 1..=2 {
        let dir = work.path().join(format!("run-shard{k}of2"));
        let selection = Selection {
            shard: Some(format!("{k}/2").parse::<Shard>().unwrap()),
            ..Selection::default()
        };
        let owned: BTreeSet<&str> = selection
            .select(&dataset)
            .unwrap()
            .iter()
            .map(|p| p.pair_id.as_str())
            .collect();
        let (held, torn) = retask::eval::results::read_records(&dir.join("results.jsonl")).unwrap();
        assert!(torn.is_none());
        assert!(!held.is_empty(), "shard {k} got no records");
        for r in &held {
            assert!(
                owned.contains(r.key.pair_id.as_str()),
                "shard {k} got {:?}, a pair of the other shard",
                r.key
            );
        }
        let expected = committed
            .iter()
            .filter(|r| owned.contains(r.key.pair_id.as_str()))
            .count();
        assert_eq!(held.len(), expected, "shard {k}");
        shard_dirs.push(dir);
    }
    let out = work.path().join("snapshot");
    let run_json = snapshot.join("run.json");
    let mut args: Vec<&std::ffi::OsStr> =
        vec!["snapshot".as_ref(), out.as_os_str(), run_json.as_os_str()];
    args.extend(shard_dirs.iter().map(|d| d.as_os_str()));
    python_script(&args);
    let (mut again, _) = retask::eval::results::read_records(&out.join("results.jsonl")).unwrap();
    let mut committed = committed;
    again.sort_by(|a, b| a.key.cmp(&b.key));
    committed.sort_by(|a, b| a.key.cmp(&b.key));
    assert_eq!(again.len(), committed.len());
    assert!(again == committed, "the snapshot of the split differs");
    let run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("run.json")).unwrap()).unwrap();
    assert_eq!(run["pairs"].as_u64().unwrap() as usize * 6, committed.len());
}

/// Where nothing succeeds, the summary says so instead of calling the pairs too easy (the
/// baseline "within 10 points" of 0 %): the committed 12-pair SmolLM2 run cut to the pairs
/// the baseline fails.
#[test]
fn a_summary_where_nothing_succeeds_says_so() {
    let dir = root().join("results/runs/smollm2-135m-12pairs");
    let all = records(&dir);
    let failed: BTreeSet<String> = all
        .iter()
        .filter(|r| r.key.system == System::RuleBaseline && !r.verdict.success)
        .map(|r| r.key.pair_id.clone())
        .collect();
    let kept: Vec<EvalRecord> = all
        .into_iter()
        .filter(|r| failed.contains(&r.key.pair_id))
        .collect();
    assert!(
        kept.iter().all(|r| !r.verdict.success),
        "no success is left"
    );
    let summary = Summary::compute(&kept, summary(&dir).run);
    let notes = summary.notes.join("\n");
    assert!(notes.contains("Nothing succeeds"), "{notes}");
    assert!(!notes.contains("too easy"), "{notes}");
}

/// `retask eval compare` over every committed run: one row per run and system, each with the
/// success rates its summary.json holds under both filters, then the paper's five rows.
#[test]
fn compare_prints_each_committed_runs_rates_and_the_papers_rows() {
    let dirs = runs();
    let table = retask::eval::compare(&dirs).unwrap();
    let lines: Vec<&str> = table.lines().collect();
    let rate = |r: &retask::eval::summary::Rate| match r.percent() {
        Some(p) => format!("{p:.1} ({}/{})", r.success, r.filtered),
        None => "–".into(),
    };
    let mut rows = 0;
    for dir in &dirs {
        let s = summary(dir);
        let of = |f: Filter| s.success.iter().find(|t| t.filter == f).unwrap();
        for row in &of(Filter::Predicted).rows {
            let a = of(Filter::Requirements)
                .rows
                .iter()
                .find(|r| r.system == row.system)
                .unwrap();
            let want = format!(
                "| {} | {} | {} | {} |",
                s.run.model_title(),
                row.system,
                rate(&row.total),
                rate(&a.total)
            );
            assert!(
                lines.iter().any(|l| l.starts_with(&want)),
                "{}: no line starting {want:?} in\n{table}",
                dir.display()
            );
            rows += 1;
        }
    }
    assert_eq!(lines.len(), 2 + rows + 5, "{table}");
    for (system, rate) in [
        ("direct", "90.4 (292/323)"),
        ("property-rag", "97.0 (318/328)"),
    ] {
        let want = format!("| GPT-4o (paper) | {system} | {rate} |");
        assert!(lines.iter().any(|l| l.starts_with(&want)), "{want}");
    }
    // The run of the rule baseline alone is named as such, not by its placeholder model.
    assert!(
        table.contains("| rule baseline, no model | rule-baseline |"),
        "{table}"
    );
    assert!(!table.contains("| none |"), "{table}");
}

/// A summary.json without a table under filter (b) is an error naming the file and the
/// field, not a panic; a directory without one names the missing file.
#[test]
fn compare_names_the_file_and_field_it_cannot_use() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = summary(&runs()[0]);
    s.success.retain(|t| t.filter != Filter::Predicted);
    let path = dir.path().join("summary.json");
    std::fs::write(&path, serde_json::to_string(&s).unwrap()).unwrap();
    let err = retask::eval::compare(&[dir.path().to_owned()])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains(&path.display().to_string()) && err.contains("`success`"),
        "{err}"
    );
    let empty = tempfile::tempdir().unwrap();
    let err = retask::eval::compare(&[empty.path().to_owned()])
        .unwrap_err()
        .to_string();
    assert!(err.contains("summary.json"), "{err}");
}
