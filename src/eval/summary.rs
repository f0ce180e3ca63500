//! `summary.json` and `summary.md`: the paper's tables computed from the records, with the
//! paper's GPT-4o numbers beside ours.
//!
//! # Filters
//!
//! The success rate is successes over *filtered* pairs, as in the paper. Two filters, both
//! reported, each table naming its own:
//!
//! - **(a) `requirements`** — model-independent: the pair's task requirements can be met in
//!   G_t (every required role has an acceptable object; `EvalPair::feasible`). The same pairs
//!   for every variant and model.
//! - **(b) `predicted`** — the paper's: the variant's own predicted core activity is feasible
//!   in G_t ([`crate::eval::activity`]); `direct` uses its separately inferred one; the rule
//!   baseline, which predicts nothing, uses (a).
//!
//! # Inclusion ranges
//!
//! `0–0.33` is r ≤ 1/3, `0.33–0.67` is 1/3 < r ≤ 2/3, `0.67–1.0` is r > 2/3.

use crate::eval::record::{EvalRecord, System, FORMAT_VERSION};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;

/// The three inclusion-ratio ranges of the paper's table.
pub const RANGES: [&str; 3] = ["0–0.33", "0.33–0.67", "0.67–1.0"];

/// The range an inclusion ratio falls in (see the module docs).
pub fn range_of(ratio: f64) -> usize {
    const EPS: f64 = 1e-9;
    if ratio <= 1.0 / 3.0 + EPS {
        0
    } else if ratio <= 2.0 / 3.0 + EPS {
        1
    } else {
        2
    }
}

/// Which filter a table uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Filter {
    /// (a) the task's requirements can be met in G_t.
    Requirements,
    /// (b) the system's predicted core activity is feasible in G_t (the paper's).
    Predicted,
}

impl Filter {
    pub fn passes(self, r: &EvalRecord) -> bool {
        match self {
            Filter::Requirements => r.feasible,
            Filter::Predicted => r.feasible_by_prediction(),
        }
    }

    pub fn describe(self) -> &'static str {
        match self {
            Filter::Requirements => {
                "filter (a): pairs whose task requirements can be met in the target \
                 (model-independent)"
            }
            Filter::Predicted => {
                "filter (b): pairs where the system's own predicted core activity is feasible \
                 in the target (the paper's)"
            }
        }
    }
}

/// Successes over filtered pairs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Rate {
    pub success: usize,
    pub filtered: usize,
}

impl Rate {
    /// Percent, `None` with nothing filtered.
    pub fn percent(&self) -> Option<f64> {
        (self.filtered > 0).then(|| 100.0 * self.success as f64 / self.filtered as f64)
    }

    fn add(&mut self, success: bool) {
        self.filtered += 1;
        self.success += usize::from(success);
    }
}

/// One row of the success table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SuccessRow {
    pub system: System,
    /// By inclusion range ([`RANGES`]).
    pub ranges: [Rate; 3],
    pub total: Rate,
    /// Records of this system (before filtering).
    pub records: usize,
}

/// A success table under one filter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SuccessTable {
    pub filter: Filter,
    pub rows: Vec<SuccessRow>,
}

/// A row of the paper's tables (GPT-4o).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PaperRow {
    pub system: System,
    /// Percent by inclusion range.
    pub ranges: [f64; 3],
    pub total_percent: f64,
    pub success: usize,
    pub filtered: usize,
    /// Action counts of successful pairs: mean (sd) of source and target.
    pub source_actions: (f64, f64),
    pub target_actions: (f64, f64),
}

/// The paper's GPT-4o numbers (its Tables "Percentage of successful transfer across inclusion
/// ratio ranges" and "Action count for a successful pair of sequences").
pub fn paper_rows() -> Vec<PaperRow> {
    let row = |system, ranges, total_percent, success, filtered, source, target| PaperRow {
        system,
        ranges,
        total_percent,
        success,
        filtered,
        source_actions: source,
        target_actions: target,
    };
    vec![
        row(
            System::Direct,
            [81.2, 90.0, 94.8],
            90.4,
            292,
            323,
            (10.7, 7.6),
            (8.0, 6.2),
        ),
        row(
            System::Goal,
            [82.1, 96.7, 98.1],
            94.3,
            297,
            315,
            (10.4, 7.4),
            (5.6, 5.0),
        ),
        row(
            System::GoalRag,
            [85.9, 96.3, 97.5],
            94.5,
            328,
            347,
            (10.4, 7.1),
            (5.7, 4.8),
        ),
        row(
            System::Property,
            [94.0, 93.7, 97.3],
            95.5,
            299,
            313,
            (10.3, 7.2),
            (4.0, 3.2),
        ),
        row(
            System::PropertyRag,
            [96.0, 95.9, 98.1],
            97.0,
            318,
            328,
            (10.3, 7.2),
            (4.1, 2.8),
        ),
    ]
}

/// Mean and sample standard deviation.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct MeanSd {
    pub mean: f64,
    pub sd: f64,
}

impl MeanSd {
    pub fn of(values: &[f64]) -> Option<MeanSd> {
        if values.is_empty() {
            return None;
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let sd = if values.len() > 1 {
            (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
        } else {
            0.0
        };
        Some(MeanSd { mean, sd })
    }
}

/// Action counts of the successful pairs of one system (filter (b), as the paper's).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ActionRow {
    pub system: System,
    pub successful: usize,
    pub source: Option<MeanSd>,
    pub target: Option<MeanSd>,
}

/// Each criterion's pass rate over the records of one system that pass filter (a).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CriteriaRow {
    pub system: System,
    pub records: usize,
    /// Transfers that produced no S_t (an error in the chain).
    pub failed_transfers: usize,
    pub grounded: Rate,
    pub roles: Rate,
    /// Absent for the rule baseline.
    pub executable: Option<Rate>,
    /// Present only with a judge model.
    pub procedure: Option<Rate>,
    /// Mean ProgPrompt Exec over records with a plan.
    pub exec_share: Option<f64>,
    pub success: Rate,
}

/// Executor failures by kind, and transfer errors, per system (all records).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ErrorRow {
    pub system: System,
    /// Failure findings by executor kind, summed over records.
    pub findings: BTreeMap<String, usize>,
    /// Records whose first failure is of each kind.
    pub first_failure: BTreeMap<String, usize>,
    /// Records with an error instead of an S_t, by the error's first words.
    pub transfer_errors: BTreeMap<String, usize>,
}

/// Core-activity accuracy against the reference (H2), all records with a prediction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ActivityRow {
    pub system: System,
    pub predicted: usize,
    pub verb: Rate,
    pub noun: Rate,
    /// Verb and noun.
    pub both: Rate,
    /// Predictions feasible in G_t (what filter (b) keeps).
    pub feasible: Rate,
}

/// One point of the success-vs-inclusion figure: the pairs of one inclusion level.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CurvePoint {
    pub level: u8,
    /// Mean inclusion ratio of the level's filtered pairs.
    pub inclusion: f64,
    pub rate: Rate,
}

/// The figure's series of one system, under filter (a).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Curve {
    pub system: System,
    pub points: Vec<CurvePoint>,
}

/// Agreement of a judge with the hand labels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Agreement {
    pub judge: String,
    /// Labelled records found in this run.
    pub n: usize,
    pub accuracy: f64,
    pub cohen_kappa: Option<f64>,
    /// (judge success, label success) counts: tp, fp, fn, tn.
    pub confusion: [usize; 4],
}

/// A labelled record on which the rule judge and the hand label disagree, for a reader to
/// check which is wrong (a judge that disagrees with careful reading is a bug in the judge).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Disagreement {
    pub pair_id: String,
    pub system: System,
    pub label_success: bool,
    /// The label's first failed criterion (`none` for a success) and its reason.
    pub label_failed: String,
    pub label_reason: String,
    pub judge_success: bool,
    /// The judge's first failed criterion (`none` for a success) and its words for it.
    pub judge_failed: String,
    pub judge_detail: String,
}

/// The run that made the records.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RunInfo {
    /// The command line, as typed.
    pub command: String,
    pub model: String,
    pub model_sha256: String,
    pub judge_model: Option<String>,
    pub seed: u64,
    pub prompt_hash: String,
    /// CPU model (lscpu's "Model name") and thread count.
    pub machine: String,
    pub threads: usize,
    pub pairs: usize,
    pub systems: Vec<System>,
    /// Wall seconds of the runs that made the records (summed over resumed runs and shards).
    pub wall_seconds: f64,
    pub shard: Option<String>,
}

impl RunInfo {
    /// "1 thread", "2 threads".
    pub fn threads_text(&self) -> String {
        match self.threads {
            1 => "1 thread".to_owned(),
            n => format!("{n} threads"),
        }
    }

    /// The model as a reader should see it in a title: a run of the rule baseline alone has
    /// no model (its `model` field is [`runner::NO_MODEL`](crate::eval::runner::NO_MODEL)).
    pub fn model_title(&self) -> &str {
        if self.model == crate::eval::runner::NO_MODEL {
            "rule baseline, no model"
        } else {
            &self.model
        }
    }
}

/// Tokens and time over all records.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Usage {
    pub calls: usize,
    pub shared_calls: usize,
    pub prompt_tokens: usize,
    pub reused_prompt_tokens: usize,
    pub generated_tokens: usize,
    pub forced_tokens: usize,
    pub prompt_seconds: f64,
    pub decode_seconds: f64,
    pub retrieval_seconds: f64,
    pub executor_seconds: f64,
    pub judge_seconds: f64,
    /// Prompt tokens computed (not reused) per prompt second.
    pub prompt_tokens_per_second: f64,
    pub generated_tokens_per_second: f64,
}

/// `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Summary {
    /// [`FORMAT_VERSION`].
    pub format: u32,
    pub run: RunInfo,
    pub records: usize,
    /// Filter (b) first: the paper's table.
    pub success: Vec<SuccessTable>,
    pub paper: Vec<PaperRow>,
    pub action_counts: Vec<ActionRow>,
    pub criteria: Vec<CriteriaRow>,
    pub errors: Vec<ErrorRow>,
    pub activity: Vec<ActivityRow>,
    pub curves: Vec<Curve>,
    pub agreement: Vec<Agreement>,
    /// Labelled records where the rule judge's success differs from the label's.
    #[serde(default)]
    pub disagreements: Vec<Disagreement>,
    /// Labels whose key names a record of this run with another S_t than the one labelled
    /// (another build's text), left out of the agreement.
    #[serde(default)]
    pub labels_of_other_texts: usize,
    pub usage: Usage,
    /// Warnings a reader must see (a baseline near the LLM variants, few records).
    pub notes: Vec<String>,
}

fn systems_of(records: &[EvalRecord]) -> Vec<System> {
    let mut s: Vec<System> = records.iter().map(|r| r.key.system).collect();
    s.sort();
    s.dedup();
    s
}

fn success_table(records: &[EvalRecord], filter: Filter) -> SuccessTable {
    let rows = systems_of(records)
        .into_iter()
        .map(|system| {
            let mut row = SuccessRow {
                system,
                ranges: [Rate::default(); 3],
                total: Rate::default(),
                records: 0,
            };
            for r in records.iter().filter(|r| r.key.system == system) {
                row.records += 1;
                if filter.passes(r) {
                    row.ranges[range_of(r.inclusion_ratio)].add(r.verdict.success);
                    row.total.add(r.verdict.success);
                }
            }
            row
        })
        .collect();
    SuccessTable { filter, rows }
}

fn first_words(error: &str) -> String {
    error
        .split(':')
        .next()
        .unwrap_or(error)
        .split_whitespace()
        .take(6)
        .collect::<Vec<_>>()
        .join(" ")
}

impl Summary {
    /// Computes every table from `records` (one run: one model, seed and prompt hash).
    pub fn compute(records: &[EvalRecord], run: RunInfo) -> Summary {
        let systems = systems_of(records);
        let of = |s: System| records.iter().filter(move |r| r.key.system == s);
        let success = vec![
            success_table(records, Filter::Predicted),
            success_table(records, Filter::Requirements),
        ];
        let action_counts = systems
            .iter()
            .map(|&system| {
                let ok: Vec<&EvalRecord> = of(system)
                    .filter(|r| Filter::Predicted.passes(r) && r.verdict.success)
                    .collect();
                let src: Vec<f64> = ok.iter().map(|r| r.source_actions as f64).collect();
                let tgt: Vec<f64> = ok.iter().map(|r| r.target_actions as f64).collect();
                ActionRow {
                    system,
                    successful: ok.len(),
                    source: MeanSd::of(&src),
                    target: MeanSd::of(&tgt),
                }
            })
            .collect();
        let criteria = systems
            .iter()
            .map(|&system| {
                let rs: Vec<&EvalRecord> = of(system).filter(|r| r.feasible).collect();
                let mut row = CriteriaRow {
                    system,
                    records: rs.len(),
                    failed_transfers: rs.iter().filter(|r| r.error.is_some()).count(),
                    grounded: Rate::default(),
                    roles: Rate::default(),
                    executable: None,
                    procedure: None,
                    exec_share: None,
                    success: Rate::default(),
                };
                let mut shares = Vec::new();
                for r in &rs {
                    row.grounded.add(r.verdict.grounded.pass);
                    row.roles.add(r.verdict.roles.pass);
                    row.success.add(r.verdict.success);
                    if let Some(e) = &r.verdict.executable {
                        row.executable.get_or_insert_with(Rate::default).add(e.pass);
                        if let Some(s) = e.exec_share {
                            shares.push(s);
                        }
                    }
                    if let Some(p) = &r.verdict.procedure {
                        row.procedure.get_or_insert_with(Rate::default).add(p.pass);
                    }
                }
                row.exec_share = MeanSd::of(&shares).map(|m| m.mean);
                row
            })
            .collect();
        let errors = systems
            .iter()
            .map(|&system| {
                let mut row = ErrorRow {
                    system,
                    findings: BTreeMap::new(),
                    first_failure: BTreeMap::new(),
                    transfer_errors: BTreeMap::new(),
                };
                for r in of(system) {
                    if let Some(e) = &r.error {
                        *row.transfer_errors.entry(first_words(e)).or_default() += 1;
                    }
                    if let Some(t) = &r.transfer {
                        for f in t.execution.failures() {
                            let kind = serde_json::to_value(f.kind)
                                .ok()
                                .and_then(|v| v.as_str().map(str::to_owned))
                                .unwrap_or_default();
                            *row.findings.entry(kind).or_default() += 1;
                        }
                        if let Some(f) = t.execution.first_failure() {
                            let kind = serde_json::to_value(f.kind)
                                .ok()
                                .and_then(|v| v.as_str().map(str::to_owned))
                                .unwrap_or_default();
                            *row.first_failure.entry(kind).or_default() += 1;
                        }
                    }
                }
                row
            })
            .collect();
        let activity = systems
            .iter()
            .filter(|s| **s != System::RuleBaseline)
            .map(|&system| {
                let mut row = ActivityRow {
                    system,
                    predicted: 0,
                    verb: Rate::default(),
                    noun: Rate::default(),
                    both: Rate::default(),
                    feasible: Rate::default(),
                };
                for a in of(system).filter_map(|r| r.activity.as_ref()) {
                    row.predicted += 1;
                    row.verb.add(a.verb_match);
                    row.noun.add(a.noun_match);
                    row.both.add(a.correct());
                    row.feasible.add(a.feasible);
                }
                row
            })
            .collect();
        let curves = systems
            .iter()
            .map(|&system| {
                let mut by_level: BTreeMap<u8, (Rate, f64)> = BTreeMap::new();
                for r in of(system).filter(|r| r.feasible) {
                    let e = by_level.entry(r.level).or_default();
                    e.0.add(r.verdict.success);
                    e.1 += r.inclusion_ratio;
                }
                Curve {
                    system,
                    points: by_level
                        .into_iter()
                        .map(|(level, (rate, sum))| CurvePoint {
                            level,
                            inclusion: sum / rate.filtered.max(1) as f64,
                            rate,
                        })
                        .collect(),
                }
            })
            .collect();
        let mut usage = Usage::default();
        for r in records {
            usage.calls += r.tokens.calls;
            usage.shared_calls += r.tokens.shared_calls;
            usage.prompt_tokens += r.tokens.prompt;
            usage.reused_prompt_tokens += r.tokens.reused;
            usage.generated_tokens += r.tokens.generated;
            usage.forced_tokens += r.tokens.forced;
            usage.prompt_seconds += r.seconds.prompt;
            usage.decode_seconds += r.seconds.decode;
            usage.retrieval_seconds += r.seconds.retrieval;
            usage.executor_seconds += r.seconds.executor;
            usage.judge_seconds += r.seconds.judge;
        }
        if usage.prompt_seconds > 0.0 {
            usage.prompt_tokens_per_second =
                (usage.prompt_tokens - usage.reused_prompt_tokens) as f64 / usage.prompt_seconds;
        }
        if usage.decode_seconds > 0.0 {
            usage.generated_tokens_per_second =
                usage.generated_tokens as f64 / usage.decode_seconds;
        }
        let mut summary = Summary {
            format: FORMAT_VERSION,
            run,
            records: records.len(),
            success,
            paper: paper_rows(),
            action_counts,
            criteria,
            errors,
            activity,
            curves,
            agreement: Vec::new(),
            disagreements: Vec::new(),
            labels_of_other_texts: 0,
            usage,
            notes: Vec::new(),
        };
        summary.notes = summary.warnings();
        summary
    }

    /// What a reader must be told about these numbers.
    fn warnings(&self) -> Vec<String> {
        let mut notes = Vec::new();
        let Some(table) = self
            .success
            .iter()
            .find(|t| t.filter == Filter::Requirements)
        else {
            return notes;
        };
        let rate = |s: System| {
            table
                .rows
                .iter()
                .find(|r| r.system == s)
                .and_then(|r| r.total.percent())
        };
        if let Some(base) = rate(System::RuleBaseline) {
            let best = System::ALL[..5]
                .iter()
                .filter_map(|&s| rate(s))
                .fold(None, |m: Option<f64>, v| Some(m.map_or(v, |m| m.max(v))));
            if let Some(best) = best {
                if base == 0.0 && best == 0.0 {
                    // No floor to be near: "too easy" would say the opposite of the numbers.
                    notes.push(
                        "Nothing succeeds under filter (a), neither an LLM variant nor the no-LLM \
                         rule baseline: these pairs separate no system; the criteria pass rates \
                         below say where each one fails."
                            .to_owned(),
                    );
                } else if base > best {
                    notes.push(format!(
                        "The no-LLM rule baseline succeeds on {base:.1}% of the filter-(a) pairs, \
                         above every LLM variant (best {best:.1}%): the model's transfers do \
                         worse than copying S with same-class substitutes (the baseline is \
                         judged on grounded ∧ roles alone, since it makes no plan)."
                    ));
                } else if base >= best - 10.0 {
                    notes.push(format!(
                        "The no-LLM rule baseline succeeds on {base:.1}% of the filter-(a) pairs, \
                         within 10 points of the best LLM variant ({best:.1}%) — on grounded ∧ \
                         roles alone, since it makes no plan: the judge or the pairs are too \
                         easy to separate the variants on those criteria."
                    ));
                }
            }
        }
        let filtered: usize = table
            .rows
            .iter()
            .map(|r| r.total.filtered)
            .max()
            .unwrap_or(0);
        if filtered < 100 {
            notes.push(format!(
                "At most {filtered} filtered pairs per system: each rate has a 95% interval of \
                 roughly ±{:.0} points; differences between variants are not significant.",
                if filtered > 0 {
                    98.0 / (filtered as f64).sqrt()
                } else {
                    100.0
                }
            ));
        }
        if self.run.judge_model.is_none() {
            notes.push(
                "No judge model: success is grounded ∧ roles ∧ executable; the paper's raters \
                 also judged the procedure, so these rates are not directly comparable to its \
                 (they can be higher or lower)."
                    .to_owned(),
            );
        }
        notes
    }

    /// The JSON Schema of `summary.json`.
    pub fn json_schema() -> serde_json::Value {
        schemars::schema_for!(Summary).to_value()
    }

    /// `summary.md`.
    pub fn to_markdown(&self) -> String {
        let mut md = String::new();
        let run = &self.run;
        let _ = writeln!(md, "# Evaluation: {}\n", run.model_title());
        let _ = writeln!(
            md,
            "- command: `{}`\n- model sha256: `{}`\n- seed {}, prompt hash `{}`\n- machine: {} \
             ({})\n- {} pairs, {} records, wall time {:.0} s{}\n",
            run.command,
            run.model_sha256,
            run.seed,
            short(&run.prompt_hash),
            run.machine,
            run.threads_text(),
            run.pairs,
            self.records,
            run.wall_seconds,
            run.shard
                .as_ref()
                .map(|s| format!(", shard {s}"))
                .unwrap_or_default(),
        );
        for note in &self.notes {
            let _ = writeln!(md, "> {note}\n");
        }
        for table in &self.success {
            let _ = writeln!(
                md,
                "## Success by inclusion ratio — {}\n\nSuccess percentage for filtered samples; \
                 total as success / filtered. GPT-4o rows are the paper's (human-rated, its \
                 own filter (b)).\n",
                table.filter.describe()
            );
            let _ = writeln!(
                md,
                "| system | {} | {} | {} | total (success / filtered) |\n|---|---|---|---|---|",
                RANGES[0], RANGES[1], RANGES[2]
            );
            for row in &table.rows {
                let cells: Vec<String> = row.ranges.iter().map(pct).collect();
                let _ = writeln!(
                    md,
                    "| {} | {} | {} | {} | {} ({} / {}) |",
                    row.system.label(),
                    cells[0],
                    cells[1],
                    cells[2],
                    pct(&row.total),
                    row.total.success,
                    row.total.filtered
                );
            }
            for p in &self.paper {
                let _ = writeln!(
                    md,
                    "| GPT-4o {} (paper) | {:.1} | {:.1} | {:.1} | {:.1} ({} / {}) |",
                    p.system.label(),
                    p.ranges[0],
                    p.ranges[1],
                    p.ranges[2],
                    p.total_percent,
                    p.success,
                    p.filtered
                );
            }
            md.push('\n');
        }
        let _ = writeln!(
            md,
            "## Action counts of successful pairs (filter (b))\n\nMean (sd); paper's GPT-4o in \
             brackets.\n\n| system | successful | source | target | paper source | paper target \
             |\n|---|---|---|---|---|---|"
        );
        for row in &self.action_counts {
            let paper = self.paper.iter().find(|p| p.system == row.system);
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} | {} | {} |",
                row.system.label(),
                row.successful,
                mean_sd(row.source),
                mean_sd(row.target),
                paper.map_or("–".into(), |p| format!(
                    "{:.1} ({:.1})",
                    p.source_actions.0, p.source_actions.1
                )),
                paper.map_or("–".into(), |p| format!(
                    "{:.1} ({:.1})",
                    p.target_actions.0, p.target_actions.1
                )),
            );
        }
        let _ = writeln!(
            md,
            "\n## Criteria pass rates (filter (a))\n\n| system | records | no S_t | grounded | \
             roles | executable | Exec | procedure | success |\n|---|---|---|---|---|---|---|---|---|"
        );
        for row in &self.criteria {
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                row.system.label(),
                row.records,
                row.failed_transfers,
                pct(&row.grounded),
                pct(&row.roles),
                row.executable.as_ref().map_or("n/a".into(), pct),
                row.exec_share
                    .map_or("n/a".into(), |s| format!("{:.1}", 100.0 * s)),
                row.procedure.as_ref().map_or("–".into(), pct),
                pct(&row.success),
            );
        }
        let kinds: Vec<String> = {
            let mut k: Vec<String> = self
                .errors
                .iter()
                .flat_map(|r| r.findings.keys().cloned())
                .collect();
            k.sort();
            k.dedup();
            k
        };
        let _ = writeln!(
            md,
            "\n## Executor failures (all records)\n\nFailure findings by kind (records whose \
             first failure is of the kind in brackets); transfer errors are chains that \
             produced no S_t.\n"
        );
        let _ = writeln!(
            md,
            "| system | {} | transfer errors |\n|---|{}---|",
            kinds.join(" | "),
            "---|".repeat(kinds.len())
        );
        for row in &self.errors {
            let cells: Vec<String> = kinds
                .iter()
                .map(|k| {
                    format!(
                        "{} ({})",
                        row.findings.get(k).copied().unwrap_or(0),
                        row.first_failure.get(k).copied().unwrap_or(0)
                    )
                })
                .collect();
            let errors: Vec<String> = row
                .transfer_errors
                .iter()
                .map(|(e, n)| format!("{n}× {e}"))
                .collect();
            let _ = writeln!(
                md,
                "| {} | {}{}{} |",
                row.system.label(),
                cells.join(" | "),
                if cells.is_empty() { "" } else { " | " },
                if errors.is_empty() {
                    "0".to_owned()
                } else {
                    errors.join("; ")
                }
            );
        }
        let _ = writeln!(
            md,
            "\n## Core activity (H2)\n\nPredicted verb–noun against the record's reference \
             activity (same base form or executor action group for the verb; same singular \
             word or lexicon class for the noun), and the share feasible in the target.\n\n| \
             system | predicted | verb | noun | both | feasible |\n|---|---|---|---|---|---|"
        );
        for row in &self.activity {
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} | {} | {} |",
                row.system.label(),
                row.predicted,
                pct(&row.verb),
                pct(&row.noun),
                pct(&row.both),
                pct(&row.feasible)
            );
        }
        if !self.agreement.is_empty() {
            let _ = writeln!(
                md,
                "\n## Judge agreement with hand labels\n\n| judge | labelled | accuracy | Cohen's \
                 κ | tp / fp / fn / tn |\n|---|---|---|---|---|"
            );
            for a in &self.agreement {
                let _ = writeln!(
                    md,
                    "| {} | {} | {:.1}% | {} | {} / {} / {} / {} |",
                    a.judge,
                    a.n,
                    100.0 * a.accuracy,
                    a.cohen_kappa.map_or("–".into(), |k| format!("{k:.2}")),
                    a.confusion[0],
                    a.confusion[1],
                    a.confusion[2],
                    a.confusion[3]
                );
            }
        }
        if self.labels_of_other_texts > 0 {
            let _ = writeln!(
                md,
                "\n{} more labels have the key of a record of this run but were written for \
                 another S_t (another build's run of the same pair and prompt): left out.",
                self.labels_of_other_texts
            );
        }
        if !self.disagreements.is_empty() {
            let _ = writeln!(
                md,
                "\nWhere the rule judge and the labels disagree (first failed criterion of each):\n\n\
                 | pair | system | label | label's reason | judge | judge's words |\n\
                 |---|---|---|---|---|---|"
            );
            for d in &self.disagreements {
                let _ = writeln!(
                    md,
                    "| {} | {} | {} | {} | {} | {} |",
                    d.pair_id,
                    d.system.as_str(),
                    d.label_failed,
                    cell(&d.label_reason),
                    d.judge_failed,
                    cell(&d.judge_detail)
                );
            }
        }
        let u = &self.usage;
        let _ = writeln!(
            md,
            "\n## Where the time goes\n\n| | value |\n|---|---|\n| model calls (shared by \
             variants) | {} ({}) |\n| prompt tokens (reused from cache) | {} ({}) |\n| decoded \
             tokens (forced by grammar) | {} ({}) |\n| prompt s / decode s, summed over \
             sequences (a batch's sequences share each forward pass) | {:.1} / {:.1} |\n| \
             prompt tok/s, decode tok/s per sequence | {:.1}, {:.1} |\n| computed prompt + \
             decoded tokens per wall second | {:.1} |\n| retrieval s / executor s / judge s | \
             {:.2} / {:.2} / {:.2} |",
            u.calls,
            u.shared_calls,
            u.prompt_tokens,
            u.reused_prompt_tokens,
            u.generated_tokens,
            u.forced_tokens,
            u.prompt_seconds,
            u.decode_seconds,
            u.prompt_tokens_per_second,
            u.generated_tokens_per_second,
            if self.run.wall_seconds > 0.0 {
                (u.prompt_tokens - u.reused_prompt_tokens + u.generated_tokens) as f64
                    / self.run.wall_seconds
            } else {
                0.0
            },
            u.retrieval_seconds,
            u.executor_seconds,
            u.judge_seconds
        );
        md
    }
}

fn short(hash: &str) -> &str {
    &hash[..hash.len().min(12)]
}

fn pct(rate: &Rate) -> String {
    rate.percent().map_or("–".into(), |p| format!("{p:.1}"))
}

fn mean_sd(m: Option<MeanSd>) -> String {
    m.map_or("–".into(), |m| format!("{:.1} ({:.1})", m.mean, m.sd))
}

/// Text made safe for one Markdown table cell (no pipes or line breaks), cut at 200 characters.
fn cell(text: &str) -> String {
    let flat: String = text
        .chars()
        .map(|c| match c {
            '|' => '/',
            '\n' | '\r' => ' ',
            c => c,
        })
        .collect();
    match flat.char_indices().nth(200) {
        Some((at, _)) => format!("{}…", &flat[..at]),
        None => flat,
    }
}
