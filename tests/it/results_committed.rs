//! The committed results (`results/runs/*/`) and hand labels (`results/labels/`) agree with
//! each other and with this build: every label names a committed record, each committed
//! summary's judge agreement is what the committed records and labels give, re-judging the
//! committed records with this build's judge changes no verdict (so a judge change must come
//! with `retask eval summarize --rejudge` and the re-committed runs), and the README quotes
//! the baseline's committed figure.

use flate2::read::GzDecoder;
use retask::data::Dataset;
use retask::eval::judge::Judge;
use retask::eval::labels::{agreements, read_labels, HandLabel};
use retask::eval::runner::rejudge;
use retask::eval::summary::Filter;
use retask::eval::{EvalRecord, RecordKey, Summary, System};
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
