//! An evaluation run as a page: `results.jsonl` gives the list and one transfer view per
//! record, `summary.json` the tables and the figure (shown as written, so the page says what
//! `summary.md` says), and the dataset the tasks (S, G, G_t) the records were made from.

use super::page::{line_chart, Cell, ListRow, Page, Row, Series, Table};
use super::view::{CriterionView, TransferView, VerdictView};
use super::ReportError;
use crate::data::Dataset;
use crate::eval::record::{EvalRecord, System};
use crate::eval::summary::{range_of, MeanSd, Rate, Summary, RANGES};
use crate::transfer::stages::TargetSequence;
use crate::transfer::task::TransferTask;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// The criteria in the order the judge applies them (the names of the list's filter).
pub const CRITERIA: [&str; 4] = ["grounded", "roles", "executable", "procedure"];

/// The judged criteria of a record: name, passed, why not.
pub fn criteria(record: &EvalRecord) -> Vec<CriterionView> {
    let v = &record.verdict;
    let mut out = vec![
        CriterionView {
            name: "grounded".into(),
            pass: v.grounded.pass,
            detail: (!v.grounded.pass).then(|| match v.grounded.problems.as_slice() {
                [] => String::new(),
                [one] => one.clone(),
                [first, rest @ ..] => format!("{first} (and {} more)", rest.len()),
            }),
        },
        CriterionView {
            name: "roles".into(),
            pass: v.roles.pass,
            detail: (!v.roles.pass).then(|| v.roles.problems()),
        },
    ];
    if let Some(e) = &v.executable {
        out.push(CriterionView {
            name: "executable".into(),
            pass: e.pass,
            detail: if e.pass {
                None
            } else {
                e.first_failure.clone()
            },
        });
    }
    if let Some(p) = &v.procedure {
        out.push(CriterionView {
            name: "procedure".into(),
            pass: p.pass,
            detail: (!p.pass).then(|| p.reason.clone()),
        });
    }
    out
}

/// The list row of a record.
pub fn list_row(record: &EvalRecord, range: Option<String>) -> ListRow {
    ListRow {
        pair: record.key.pair_id.clone(),
        variant: record.key.system.as_str().to_owned(),
        inclusion: Some(record.inclusion_ratio),
        range,
        success: Some(record.verdict.success),
        failed: criteria(record)
            .into_iter()
            .filter(|c| !c.pass)
            .map(|c| c.name)
            .collect(),
        errors: record
            .verdict
            .executable
            .as_ref()
            .map(|e| e.failure_kinds.keys().cloned().collect())
            .unwrap_or_default(),
        source_steps: record.source_actions,
        target_steps: record.target_actions,
    }
}

/// The transfer view of a record for its task.
pub fn record_view(task: &TransferTask, record: &EvalRecord) -> TransferView {
    let variant = record.key.system.as_str();
    let mut view = match (&record.transfer, &record.baseline) {
        (Some(result), _) => TransferView::of_result(task, result),
        (None, Some(sequence)) => TransferView::of_sequence(task, variant, &record.model, sequence),
        (None, None) => TransferView::of_sequence(
            task,
            variant,
            &record.model,
            &TargetSequence { steps: Vec::new() },
        ),
    };
    view.pair = Some(record.key.pair_id.clone());
    view.variant = variant.to_owned();
    view.inclusion = Some(record.inclusion_ratio);
    view.error = record.error.clone();
    view.verdict = VerdictView {
        success: Some(record.verdict.success),
        criteria: criteria(record),
    };
    if view.core_activity.is_none() {
        view.core_activity = record.activity.as_ref().map(|a| a.predicted.clone());
    }
    view
}

/// The list and the transfer views of a run's records; `range_of` names the inclusion-ratio
/// range of the summary's tables a ratio falls in. `source` names the file for messages.
pub fn run_page(
    source: &Path,
    mut records: Vec<EvalRecord>,
    dataset: &Dataset,
    range_of: impl Fn(f64) -> Option<String>,
) -> Result<Page, ReportError> {
    let path = source.to_path_buf();
    // Table order: pair, then the systems in the paper's row order.
    records.sort_by(|a, b| {
        (&a.key.pair_id, a.key.system, &a.model).cmp(&(&b.key.pair_id, b.key.system, &b.model))
    });
    let mut tasks: BTreeMap<String, TransferTask> = BTreeMap::new();
    let mut page = Page::default();
    let mut kinds = BTreeSet::new();
    let mut systems = BTreeSet::new();
    let mut ranges: Vec<String> = Vec::new();
    for record in &records {
        let pair = &record.key.pair_id;
        if !tasks.contains_key(pair) {
            let task =
                TransferTask::from_pair(dataset, pair).map_err(|e| ReportError::Invalid {
                    path: path.clone(),
                    message: format!("record of pair `{pair}`: {e}"),
                })?;
            tasks.insert(pair.clone(), task);
        }
        let range = range_of(record.inclusion_ratio);
        if let Some(r) = &range {
            if !ranges.contains(r) {
                ranges.push(r.clone());
            }
        }
        let row = list_row(record, range);
        kinds.extend(row.errors.iter().cloned());
        systems.insert(record.key.system);
        page.rows.push(row);
        page.transfers.push(record_view(&tasks[pair], record));
    }
    ranges.sort();
    page.ranges = ranges;
    page.variants = System::ALL
        .iter()
        .filter(|s| systems.contains(s))
        .map(|s| s.as_str().to_owned())
        .collect();
    page.criteria = CRITERIA.iter().map(|c| c.to_string()).collect();
    page.error_kinds = kinds.into_iter().collect();
    Ok(page)
}

/// `summary.json` of a run directory.
pub fn read_summary(dir: &Path) -> Result<Summary, ReportError> {
    let path = dir.join("summary.json");
    let text = std::fs::read_to_string(&path).map_err(|e| ReportError::Read {
        path: path.clone(),
        cause: format!("{e} (a run writes summary.json when it finishes; `retask eval` again on the same --out completes it)"),
    })?;
    serde_json::from_str(&text).map_err(|e| ReportError::Parse {
        path,
        line: e.line(),
        message: format!("not an evaluation summary: {e}"),
    })
}

/// A rate as the summary's tables write it: percent with one decimal, `–` with nothing
/// filtered.
pub fn percent(rate: &Rate) -> String {
    rate.percent().map_or("–".into(), |p| format!("{p:.1}"))
}

fn rate_cell(rate: &Rate, col: &str) -> Cell {
    Cell {
        text: percent(rate),
        value: rate.percent(),
        col: Some(col.to_owned()),
    }
}

fn total_cell(rate: &Rate) -> Cell {
    Cell {
        text: format!("{} ({} / {})", percent(rate), rate.success, rate.filtered),
        value: rate.percent(),
        col: Some("total".into()),
    }
}

fn text_row(key: Option<String>, cells: Vec<String>) -> Row {
    Row {
        key,
        cells: cells.into_iter().map(Cell::text).collect(),
    }
}

/// The summary's tables, in `summary.md`'s order and with its numbers.
pub fn summary_tables(summary: &Summary) -> Vec<Table> {
    let mut tables = Vec::new();
    for (t, table) in summary.success.iter().enumerate() {
        let filter = serde_json::to_value(table.filter)
            .ok()
            .and_then(|v| v.as_str().map(str::to_owned))
            .unwrap_or_default();
        let mut rows: Vec<Row> = table
            .rows
            .iter()
            .map(|row| {
                let mut cells = vec![Cell::text(row.system.label())];
                for (i, rate) in row.ranges.iter().enumerate() {
                    cells.push(rate_cell(rate, RANGES[i]));
                }
                cells.push(total_cell(&row.total));
                Row {
                    key: Some(row.system.as_str().to_owned()),
                    cells,
                }
            })
            .collect();
        for p in &summary.paper {
            let mut cells = vec![Cell::text(format!("GPT-4o {} (paper)", p.system.label()))];
            for (i, v) in p.ranges.iter().enumerate() {
                cells.push(Cell::number(format!("{v:.1}"), *v, RANGES[i]));
            }
            cells.push(Cell::number(
                format!("{:.1} ({} / {})", p.total_percent, p.success, p.filtered),
                p.total_percent,
                "total",
            ));
            rows.push(Row {
                key: Some(format!("paper-{}", p.system.as_str())),
                cells,
            });
        }
        let mut header = vec!["system".to_owned()];
        header.extend(RANGES.iter().map(|r| r.to_string()));
        header.push("total (success / filtered)".into());
        tables.push(Table {
            id: format!("success-{filter}"),
            caption: format!("Success by inclusion ratio — {}", table.filter.describe()),
            note: (t == 0).then(|| {
                "Success percentage of the filtered pairs; total as success / filtered. GPT-4o \
                 rows are the paper's (human-rated, its own filter (b))."
                    .to_owned()
            }),
            header,
            rows,
        });
    }
    let mean_sd =
        |m: &Option<MeanSd>| m.map_or("–".into(), |m| format!("{:.1} ({:.1})", m.mean, m.sd));
    tables.push(Table {
        id: "action-counts".into(),
        caption: "Action counts of successful pairs (filter (b))".into(),
        note: Some(
            "Mean (sd) of the source and target sequences; the paper's GPT-4o beside.".into(),
        ),
        header: [
            "system",
            "successful",
            "source",
            "target",
            "paper source",
            "paper target",
        ]
        .map(String::from)
        .to_vec(),
        rows: summary
            .action_counts
            .iter()
            .map(|row| {
                let paper = summary.paper.iter().find(|p| p.system == row.system);
                let pair = |f: fn(&crate::eval::summary::PaperRow) -> (f64, f64)| {
                    paper.map_or("–".into(), |p| format!("{:.1} ({:.1})", f(p).0, f(p).1))
                };
                text_row(
                    Some(row.system.as_str().to_owned()),
                    vec![
                        row.system.label().to_owned(),
                        row.successful.to_string(),
                        mean_sd(&row.source),
                        mean_sd(&row.target),
                        pair(|p| p.source_actions),
                        pair(|p| p.target_actions),
                    ],
                )
            })
            .collect(),
    });
    tables.push(Table {
        id: "criteria".into(),
        caption: "Criteria pass rates (filter (a))".into(),
        note: Some(
            "Success = grounded ∧ roles ∧ executable (∧ procedure with a judge model); Exec is \
             ProgPrompt's share of executable steps."
                .into(),
        ),
        header: [
            "system",
            "records",
            "no S_t",
            "grounded",
            "roles",
            "executable",
            "Exec",
            "procedure",
            "success",
        ]
        .map(String::from)
        .to_vec(),
        rows: summary
            .criteria
            .iter()
            .map(|row| {
                let na = |r: &Option<Rate>, col: &str, none: &str| {
                    r.as_ref().map_or(Cell::text(none), |r| rate_cell(r, col))
                };
                Row {
                    key: Some(row.system.as_str().to_owned()),
                    cells: vec![
                        Cell::text(row.system.label()),
                        Cell::text(row.records.to_string()),
                        Cell::text(row.failed_transfers.to_string()),
                        rate_cell(&row.grounded, "grounded"),
                        rate_cell(&row.roles, "roles"),
                        na(&row.executable, "executable", "n/a"),
                        Cell::text(
                            row.exec_share
                                .map_or("n/a".into(), |s| format!("{:.1}", 100.0 * s)),
                        ),
                        na(&row.procedure, "procedure", "–"),
                        rate_cell(&row.success, "success"),
                    ],
                }
            })
            .collect(),
    });
    let mut kinds: Vec<&String> = summary
        .errors
        .iter()
        .flat_map(|r| r.findings.keys())
        .collect();
    kinds.sort();
    kinds.dedup();
    let mut header = vec!["system".to_owned()];
    header.extend(kinds.iter().map(|k| k.replace('_', " ")));
    header.push("transfer errors".into());
    tables.push(Table {
        id: "errors".into(),
        caption: "Executor failures (all records)".into(),
        note: Some(
            "Failure findings by kind, with the records whose first failure is of that kind in \
             brackets; transfer errors are chains that produced no S_t."
                .into(),
        ),
        header,
        rows: summary
            .errors
            .iter()
            .map(|row| {
                let mut cells = vec![Cell::text(row.system.label())];
                for k in &kinds {
                    let n = row.findings.get(*k).copied().unwrap_or(0);
                    cells.push(Cell::number(
                        format!("{n} ({})", row.first_failure.get(*k).copied().unwrap_or(0)),
                        n as f64,
                        k.as_str(),
                    ));
                }
                let errors: Vec<String> = row
                    .transfer_errors
                    .iter()
                    .map(|(e, n)| format!("{n}× {e}"))
                    .collect();
                cells.push(Cell::text(if errors.is_empty() {
                    "0".to_owned()
                } else {
                    errors.join("; ")
                }));
                Row {
                    key: Some(row.system.as_str().to_owned()),
                    cells,
                }
            })
            .collect(),
    });
    if !summary.activity.is_empty() {
        tables.push(Table {
            id: "activity".into(),
            caption: "Core activity (H2)".into(),
            note: Some(
                "Predicted verb–noun against the record's reference activity, and the share \
                 feasible in the target."
                    .into(),
            ),
            header: ["system", "predicted", "verb", "noun", "both", "feasible"]
                .map(String::from)
                .to_vec(),
            rows: summary
                .activity
                .iter()
                .map(|row| Row {
                    key: Some(row.system.as_str().to_owned()),
                    cells: vec![
                        Cell::text(row.system.label()),
                        Cell::text(row.predicted.to_string()),
                        rate_cell(&row.verb, "verb"),
                        rate_cell(&row.noun, "noun"),
                        rate_cell(&row.both, "both"),
                        rate_cell(&row.feasible, "feasible"),
                    ],
                })
                .collect(),
        });
    }
    tables
}

/// The success-vs-inclusion figure from the summary's curves (filter (a)): x is the pair's
/// inclusion level, y the success rate.
pub fn summary_figure(summary: &Summary) -> Option<String> {
    let mut levels: Vec<u8> = summary
        .curves
        .iter()
        .flat_map(|c| c.points.iter().map(|p| p.level))
        .collect();
    levels.sort();
    levels.dedup();
    if levels.is_empty() {
        return None;
    }
    let series: Vec<Series> = summary
        .curves
        .iter()
        .map(|c| Series {
            name: c.system.as_str().to_owned(),
            values: levels
                .iter()
                .map(|l| {
                    c.points
                        .iter()
                        .find(|p| p.level == *l)
                        .and_then(|p| p.rate.percent())
                })
                .collect(),
        })
        .collect();
    let labels: Vec<String> = levels
        .iter()
        .map(|l| format!("{:.1}", *l as f64 / 100.0))
        .collect();
    Some(line_chart(
        &format!(
            "Success rate against inclusion ratio, {} (filter (a))",
            summary.run.model
        ),
        &labels,
        &series,
    ))
}

/// The page of a run directory: `summary.json` and the records it was computed from.
pub fn run_html(dir: &Path, dataset: &Dataset) -> Result<String, ReportError> {
    let summary = read_summary(dir)?;
    let results = dir.join(crate::eval::results::RESULTS_FILE);
    // The records the summary was computed from (its model, seed, prompt hash and systems).
    let records =
        crate::eval::records_of_run(dir, &summary.run).map_err(|e| ReportError::Invalid {
            path: results.clone(),
            message: e.to_string(),
        })?;
    summary_page(&summary, &results, records, dataset)?.render()
}

/// The whole run page: header lines, the summary's notes and tables, the figure, and the
/// list with one transfer view per record (`source` names the records' file for messages).
pub fn summary_page(
    summary: &Summary,
    source: &Path,
    records: Vec<EvalRecord>,
    dataset: &Dataset,
) -> Result<Page, ReportError> {
    let mut page = run_page(source, records, dataset, |r| {
        Some(RANGES[range_of(r)].to_owned())
    })?;
    let run = &summary.run;
    page.title = format!("Evaluation: {}", run.model);
    page.subtitle = vec![
        format!("command: {}", run.command),
        format!(
            "model sha256 {} · seed {} · {} pairs, {} records · wall time {:.0} s",
            run.model_sha256, run.seed, run.pairs, summary.records, run.wall_seconds
        ),
        format!("machine: {} ({})", run.machine, run.threads_text()),
    ];
    page.subtitle
        .extend(summary.notes.iter().map(|n| format!("Note: {n}")));
    page.tables = summary_tables(summary);
    page.figure = summary_figure(summary);
    Ok(page)
}
