//! Hand labels and the judges' agreement with them.
//!
//! A label file (`results/labels/*.jsonl`) holds one [`HandLabel`] a line: the record's key,
//! the labeller's success / failure and why, written by a person reading the transfer (see
//! `results/labels/GUIDELINE.md`). [`agreement`] compares a judge's verdicts with the labels
//! of the records it judged: accuracy and Cohen's κ; [`disagreements`] lists the records on
//! which they differ, for a reader to settle.

use crate::eval::error::EvalError;
use crate::eval::record::{EvalRecord, RecordKey};
use crate::eval::summary::{Agreement, Disagreement};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// One hand label.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct HandLabel {
    pub key: RecordKey,
    /// The labeller's verdict: the transfer uses available objects and follows an appropriate
    /// procedure for the activity.
    pub success: bool,
    /// The criterion that failed first (`grounded`, `roles`, `executable`, `procedure`), or
    /// `none` for a success.
    pub failed: String,
    /// One sentence: why.
    pub reason: String,
    /// The fingerprint ([`sequence_fingerprint`]) of the S_t the labeller read. A key names a
    /// pair, system, model, seed and prompt, not a build: another build's run of the same key
    /// can write another S_t (greedy decoding flips at near-ties), which this label does not
    /// describe, so it counts only for records with this S_t. Labels without one count for
    /// any record of their key.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sequence_sha256: Option<String>,
}

/// sha256 (hex) of a record's S_t (the baseline's steps, or the transfer's target sequence),
/// one line per step, dropped ones included: `decision \t text \t object,object \n`. `None`
/// when the record has no S_t. `scripts/label-view.py` prints the same for each record it
/// shows.
pub fn sequence_fingerprint(record: &EvalRecord) -> Option<String> {
    use sha2::{Digest, Sha256};
    let sequence = match (&record.baseline, &record.transfer) {
        (Some(sequence), _) => sequence,
        (None, Some(result)) => &result.target_sequence,
        (None, None) => return None,
    };
    let mut hash = Sha256::new();
    for step in &sequence.steps {
        hash.update(step.decision.as_str().as_bytes());
        hash.update(b"\t");
        hash.update(step.text.as_bytes());
        hash.update(b"\t");
        hash.update(step.objects.join(",").as_bytes());
        hash.update(b"\n");
    }
    Some(crate::eval::hex(&hash.finalize()))
}

/// The record a label describes: the one of its key, if its S_t is the one labelled.
fn labelled<'r>(
    by_key: &BTreeMap<&RecordKey, &'r EvalRecord>,
    label: &HandLabel,
) -> Option<&'r EvalRecord> {
    let record = *by_key.get(&label.key)?;
    match &label.sequence_sha256 {
        Some(read) => (sequence_fingerprint(record).as_ref() == Some(read)).then_some(record),
        None => Some(record),
    }
}

/// Labels whose key names a record of `records` with another S_t than the one labelled: left
/// out of [`agreement`] and [`disagreements`].
pub fn labels_of_other_texts(records: &[EvalRecord], labels: &[HandLabel]) -> usize {
    let by_key: BTreeMap<&RecordKey, &EvalRecord> = records.iter().map(|r| (&r.key, r)).collect();
    labels
        .iter()
        .filter(|l| by_key.contains_key(&l.key) && labelled(&by_key, l).is_none())
        .count()
}

/// Reads every label file (`*.jsonl`) in `dir`; a missing directory has none.
pub fn read_labels(dir: &Path) -> Result<Vec<HandLabel>, EvalError> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(Vec::new());
    };
    let mut files: Vec<_> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "jsonl"))
        .collect();
    files.sort();
    let mut labels = Vec::new();
    for path in files {
        let text = std::fs::read_to_string(&path).map_err(EvalError::io(&path))?;
        for (i, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            labels.push(
                crate::json_input::parse(line).map_err(|e| EvalError::Parse {
                    path: path.clone(),
                    line: i + 1,
                    message: format!(
                        "not a hand label ({}); see results/labels/GUIDELINE.md",
                        e.pointed_message()
                    ),
                })?,
            );
        }
    }
    Ok(labels)
}

/// Cohen's κ from a confusion of (judge, label): tp, fp, fn, tn. `None` when chance agreement
/// is total (both sides constant and equal).
pub fn cohen_kappa(confusion: [usize; 4]) -> Option<f64> {
    let [tp, fp, fn_, tn] = confusion.map(|c| c as f64);
    let n = tp + fp + fn_ + tn;
    if n == 0.0 {
        return None;
    }
    let po = (tp + tn) / n;
    let pe = ((tp + fp) * (tp + fn_) + (fn_ + tn) * (fp + tn)) / (n * n);
    (pe < 1.0).then(|| (po - pe) / (1.0 - pe))
}

/// How a judge's verdicts agree with the labels of the records it judged. `verdict` gives the
/// judge's success for a record, `None` where it gave none.
pub fn agreement(
    judge: &str,
    records: &[EvalRecord],
    labels: &[HandLabel],
    verdict: impl Fn(&EvalRecord) -> Option<bool>,
) -> Option<Agreement> {
    let by_key: BTreeMap<&RecordKey, &EvalRecord> = records.iter().map(|r| (&r.key, r)).collect();
    let mut confusion = [0usize; 4];
    for label in labels {
        let Some(judged) = labelled(&by_key, label).and_then(&verdict) else {
            continue;
        };
        let cell = match (judged, label.success) {
            (true, true) => 0,
            (true, false) => 1,
            (false, true) => 2,
            (false, false) => 3,
        };
        confusion[cell] += 1;
    }
    let n: usize = confusion.iter().sum();
    (n > 0).then(|| Agreement {
        judge: judge.to_owned(),
        n,
        accuracy: (confusion[0] + confusion[3]) as f64 / n as f64,
        cohen_kappa: cohen_kappa(confusion),
        confusion,
    })
}

/// The labelled records on which the rule judge's success ([`crate::eval::Verdict::rule_success`], without
/// any procedure judge) differs from the label's, in label order.
pub fn disagreements(records: &[EvalRecord], labels: &[HandLabel]) -> Vec<Disagreement> {
    let by_key: BTreeMap<&RecordKey, &EvalRecord> = records.iter().map(|r| (&r.key, r)).collect();
    labels
        .iter()
        .filter_map(|label| {
            let record = labelled(&by_key, label)?;
            let rule_success = record.verdict.rule_success();
            if rule_success == label.success {
                return None;
            }
            let (judge_failed, judge_detail) = if rule_success {
                ("none", String::new())
            } else {
                record
                    .verdict
                    .first_failure()
                    .map_or(("none", String::new()), |(c, d)| (c, d))
            };
            Some(Disagreement {
                pair_id: label.key.pair_id.clone(),
                system: label.key.system,
                label_success: label.success,
                label_failed: label.failed.clone(),
                label_reason: label.reason.clone(),
                judge_success: record.verdict.success,
                judge_failed: judge_failed.to_owned(),
                judge_detail,
            })
        })
        .collect()
}

/// The rule judge's and (when present) the procedure judge's agreement.
pub fn agreements(records: &[EvalRecord], labels: &[HandLabel]) -> Vec<Agreement> {
    let mut out = Vec::new();
    out.extend(agreement("rule judge (success)", records, labels, |r| {
        Some(r.verdict.rule_success())
    }));
    out.extend(agreement(
        "rule judge without executable",
        records,
        labels,
        |r| Some(r.verdict.grounded.pass && r.verdict.roles.pass),
    ));
    out.extend(agreement("procedure judge (LLM)", records, labels, |r| {
        r.verdict.procedure.as_ref().map(|p| p.pass)
    }));
    out.extend(agreement(
        "rule judge ∧ procedure judge (success)",
        records,
        labels,
        |r| r.verdict.procedure.as_ref().map(|_| r.verdict.success),
    ));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kappa_is_one_for_perfect_agreement_and_zero_for_chance() {
        assert_eq!(cohen_kappa([5, 0, 0, 5]), Some(1.0));
        // Judge always says success, labels half and half: agreement is chance.
        assert_eq!(cohen_kappa([5, 5, 0, 0]), Some(0.0));
        assert_eq!(cohen_kappa([10, 0, 0, 0]), None);
        let k = cohen_kappa([20, 5, 10, 15]).unwrap();
        assert!((k - 0.4).abs() < 1e-9, "{k}");
    }
}
