//! `retask eval`: the paper's benchmark (its section "Evaluation") on local models, judged
//! automatically, resumable, comparable with the paper's GPT-4o numbers.
//!
//! Read in this order:
//!
//! - [`record`]: one line of `results.jsonl` ([`EvalRecord`]), its key and verdicts — the
//!   format the report reads (JSON Schema: `retask eval schema results`).
//! - [`judge`]: the rule judge (grounded, roles, executable); [`procedure`]: the optional LLM
//!   judge of the procedure; [`activity`]: feasibility of a predicted core activity (filter
//!   (b)) and its accuracy against the reference (H2); [`text`]: the word matching they share.
//! - [`baseline`]: the no-LLM `rule-baseline`.
//! - [`runner`]: pair selection, resume, batching through the pipeline, judging, durable
//!   appends; [`results`]: the crash-safe `results.jsonl`.
//! - [`summary`]: the tables (`summary.json`, `summary.md`); [`plot`]: the figure;
//!   [`labels`]: hand labels and judge agreement.
//!
//! Substitution knowledge and task requirements are read here for judging only; the one
//! module that renders a prompt ([`procedure`]) never sees them.

pub mod activity;
pub mod baseline;
pub mod error;
pub mod journal;
pub mod judge;
pub mod labels;
pub mod plot;
pub mod procedure;
pub mod record;
pub mod results;
pub mod runner;
pub mod summary;
pub mod text;

pub use error::EvalError;
pub use record::{EvalRecord, RecordKey, System, Verdict, FORMAT_VERSION};
pub use runner::{run, EvalConfig, ModelIdentity, Models, Progress, RunOutcome, Selection, Shard};
pub use summary::{RunInfo, Summary};

use sha2::{Digest, Sha256};
use std::collections::BTreeSet;
use std::io::Read;
use std::path::{Path, PathBuf};

/// The run description in an output directory.
pub const RUN_FILE: &str = "run.json";
pub const SUMMARY_JSON: &str = "summary.json";
pub const SUMMARY_MD: &str = "summary.md";
pub const FIGURE_SVG: &str = "success_vs_inclusion.svg";
pub const FIGURE_PNG: &str = "success_vs_inclusion.png";

/// sha256 over every compiled-in prompt template (name and text, in order) and the procedure
/// judge's prompt: records made with other prompts never mix with these.
pub fn prompt_hash() -> String {
    let mut h = Sha256::new();
    for (name, text) in crate::transfer::prompt::TEMPLATES {
        h.update(name.as_bytes());
        h.update([0]);
        h.update(text.as_bytes());
        h.update([0]);
    }
    h.update(procedure::schema().to_string().as_bytes());
    let messages = procedure::messages(&procedure::ProcedureCase {
        goal: String::new(),
        source_steps: Vec::new(),
        core_activity: None,
        target_steps: Vec::new(),
    });
    for m in messages {
        h.update(m.content.as_bytes());
    }
    hex(&h.finalize())
}

pub(crate) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Lowercase hex sha256 of a file, streamed.
pub fn sha256_file(path: &Path) -> Result<String, EvalError> {
    let mut file = std::fs::File::open(path).map_err(EvalError::io(path))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = file.read(&mut buf).map_err(EvalError::io(path))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(hex(&h.finalize()))
}

/// The identity of a model on an OpenAI-compatible server, which has no file to hash:
/// lowercase hex sha256 of its base URL and name (`openai:NAME`), so records of one endpoint
/// resume together and never mix with another's. The outputs behind it are not
/// bit-reproducible (the transfer results' `provenance` says so).
pub fn remote_model_sha256(base_url: &str, model: &str) -> String {
    let mut h = Sha256::new();
    h.update(base_url.trim_end_matches('/').as_bytes());
    h.update([0]);
    h.update(model.as_bytes());
    hex(&h.finalize())
}

/// The CPU model (`model name` of /proc/cpuinfo), or `unknown CPU`.
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_owned())
        })
        .unwrap_or_else(|| "unknown CPU".into())
}

/// Reads `dir/run.json`, when there is one.
pub fn read_run(dir: &Path) -> Result<Option<RunInfo>, EvalError> {
    let path = dir.join(RUN_FILE);
    match std::fs::read_to_string(&path) {
        Ok(text) => serde_json::from_str(&text)
            .map(Some)
            .map_err(|e| EvalError::Parse {
                path,
                line: e.line(),
                message: e.to_string(),
            }),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(EvalError::io(path)(e)),
    }
}

/// Writes `dir/run.json` (atomically, creating `dir`). A run writes it when it starts and
/// again after each batch of records, so an interrupted run's directory says what made its
/// records and for how long (up to its last batch) and can be summarized or merged as it is.
pub fn write_run(dir: &Path, run: &RunInfo) -> Result<(), EvalError> {
    std::fs::create_dir_all(dir).map_err(EvalError::io(dir))?;
    write_file(
        &dir.join(RUN_FILE),
        serde_json::to_string_pretty(run)
            .expect("run info serializes")
            .as_bytes(),
    )
}

fn write_file(path: &Path, contents: &[u8]) -> Result<(), EvalError> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, contents).map_err(EvalError::io(&tmp))?;
    std::fs::rename(&tmp, path).map_err(EvalError::io(path))
}

/// The records of `dir/results.jsonl` that belong to `run` (its model or the baseline, its
/// seed and prompt hash, its systems).
pub fn records_of_run(dir: &Path, run: &RunInfo) -> Result<Vec<EvalRecord>, EvalError> {
    let (records, _) = results::read_records(&dir.join(results::RESULTS_FILE))?;
    let mut seen = BTreeSet::new();
    Ok(records
        .into_iter()
        .filter(|r| {
            (r.key.model_sha256 == run.model_sha256 || r.key.model_sha256 == runner::NO_MODEL)
                && r.key.seed == run.seed
                && r.key.prompt_hash == run.prompt_hash
                && run.systems.contains(&r.key.system)
                && seen.insert(r.key.clone())
        })
        .collect())
}

/// Judges every record of `dir`'s results.jsonl again with this build's judge
/// ([`runner::rejudge`]) and rewrites the file atomically; returns how many verdicts changed.
/// Not while a run is writing to `dir`.
pub fn rejudge_dir(dataset: &crate::data::Dataset, dir: &Path) -> Result<usize, EvalError> {
    let path = dir.join(results::RESULTS_FILE);
    let mut records = complete_records(&path, dir)?;
    let judge = judge::Judge::new(dataset);
    let mut changed = 0;
    for record in &mut records {
        let before = record.verdict.clone();
        runner::rejudge(dataset, &judge, record)?;
        changed += usize::from(record.verdict != before);
    }
    results::replace_records(&path, &records)?;
    Ok(changed)
}

/// Judges the procedure of every record in `dir`'s results.jsonl with `judge_model`
/// ([`runner::judge_procedures`]) and rewrites the file atomically; returns how many records
/// were judged. Not while a run is writing to `dir`.
pub fn judge_procedures_dir(
    dataset: &crate::data::Dataset,
    dir: &Path,
    judge_model: &mut dyn crate::engine::TextGenerator,
    identity: &ModelIdentity,
    seed: u64,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<usize, EvalError> {
    let path = dir.join(results::RESULTS_FILE);
    let mut records = complete_records(&path, dir)?;
    let judged = runner::judge_procedures(
        dataset,
        &mut records,
        judge_model,
        identity,
        seed,
        4,
        progress,
    )?;
    results::replace_records(&path, &records)?;
    Ok(judged)
}

/// The records of a results file that no run is still appending to.
fn complete_records(path: &Path, dir: &Path) -> Result<Vec<EvalRecord>, EvalError> {
    let (records, torn) = results::read_records(path)?;
    if torn.is_some() {
        return Err(EvalError::Mismatch(format!(
            "{} ends in a half-written record; resume the run (same command) before re-judging",
            path.display()
        )));
    }
    if records.is_empty() {
        return Err(EvalError::Empty {
            dir: dir.to_owned(),
        });
    }
    Ok(records)
}

/// Computes the summary of `dir` for `run`, adds judge agreement with the labels in
/// `labels_dir`, and writes `run.json`, `summary.json`, `summary.md` and the figure.
pub fn write_summary(
    dir: &Path,
    run: &RunInfo,
    labels_dir: Option<&Path>,
) -> Result<Summary, EvalError> {
    let records = records_of_run(dir, run)?;
    if records.is_empty() {
        return Err(EvalError::Empty {
            dir: dir.to_owned(),
        });
    }
    let mut summary = Summary::compute(&records, run.clone());
    if let Some(labels_dir) = labels_dir {
        let labels = labels::read_labels(labels_dir)?;
        summary.agreement = labels::agreements(&records, &labels);
        summary.disagreements = labels::disagreements(&records, &labels);
        summary.labels_of_other_texts = labels::labels_of_other_texts(&records, &labels);
    }
    write_run(dir, run)?;
    write_file(
        &dir.join(SUMMARY_JSON),
        serde_json::to_string_pretty(&summary)
            .expect("summaries serialize")
            .as_bytes(),
    )?;
    write_file(&dir.join(SUMMARY_MD), summary.to_markdown().as_bytes())?;
    let svg = plot::success_svg(&summary).map_err(|message| EvalError::Plot {
        path: dir.join(FIGURE_SVG),
        message,
    })?;
    write_file(&dir.join(FIGURE_SVG), svg.as_bytes())?;
    let png = plot::success_png(&summary).map_err(|message| EvalError::Plot {
        path: dir.join(FIGURE_PNG),
        message,
    })?;
    write_file(&dir.join(FIGURE_PNG), &png)?;
    Ok(summary)
}

/// Joins the outputs of several runs (shards) into `out`: their records into one
/// `results.jsonl` and one summary. Refuses runs of different models, seeds or prompt hashes.
pub fn merge(dirs: &[PathBuf], out: &Path, command: &str) -> Result<Summary, EvalError> {
    let mut merged: Option<RunInfo> = None;
    let mut records: Vec<EvalRecord> = Vec::new();
    for dir in dirs {
        let run = read_run(dir)?.ok_or_else(|| EvalError::Empty { dir: dir.clone() })?;
        match &mut merged {
            None => merged = Some(run.clone()),
            Some(m) => {
                for (what, a, b) in [
                    ("model", &m.model_sha256, &run.model_sha256),
                    ("prompt hash", &m.prompt_hash, &run.prompt_hash),
                ] {
                    if a != b {
                        return Err(EvalError::Mismatch(format!(
                            "{}: its {what} `{b}` differs from the first run's `{a}`; merge only \
                             shards of one run",
                            dir.display()
                        )));
                    }
                }
                if m.seed != run.seed {
                    return Err(EvalError::Mismatch(format!(
                        "{}: its seed {} differs from the first run's {}; merge only shards of \
                         one run",
                        dir.display(),
                        run.seed,
                        m.seed
                    )));
                }
                m.wall_seconds += run.wall_seconds;
                m.pairs += run.pairs;
                for s in &run.systems {
                    if !m.systems.contains(s) {
                        m.systems.push(*s);
                    }
                }
            }
        }
        records.extend(records_of_run(dir, &run)?);
    }
    let mut run = merged.ok_or_else(|| EvalError::Empty {
        dir: out.to_owned(),
    })?;
    run.command = command.to_owned();
    run.shard = None;
    run.systems.sort();
    let mut file = results::ResultsFile::open(out)?;
    records.sort_by(|a, b| a.key.cmp(&b.key));
    for r in records {
        file.append(r)?;
    }
    write_summary(out, &run, None)
}

/// One table across runs (models × systems): success under both filters, with the paper's
/// GPT-4o rows.
pub fn compare(dirs: &[PathBuf]) -> Result<String, EvalError> {
    let mut out = String::from(
        "| model | system | success (b) | success (a) | grounded | roles | executable | core \
         activity |\n|---|---|---|---|---|---|---|---|\n",
    );
    let fmt = |r: &summary::Rate| {
        r.percent().map_or("–".into(), |p| {
            format!("{p:.1} ({}/{})", r.success, r.filtered)
        })
    };
    for dir in dirs {
        let path = dir.join(SUMMARY_JSON);
        let text = std::fs::read_to_string(&path).map_err(EvalError::io(&path))?;
        let s: Summary = serde_json::from_str(&text).map_err(|e| EvalError::Parse {
            path: path.clone(),
            line: e.line(),
            message: format!("not a summary.json of this version ({e})"),
        })?;
        let table = |filter| s.success.iter().find(|t| t.filter == filter);
        let (Some(b), a) = (
            table(summary::Filter::Predicted),
            table(summary::Filter::Requirements),
        ) else {
            return Err(EvalError::Invalid {
                path,
                message: "field `success` has no table under filter (b) (`\"filter\": \
                          \"predicted\"`); write the summary again with `retask eval summarize \
                          DIR`"
                    .into(),
            });
        };
        for row in &b.rows {
            let a = a.and_then(|a| a.rows.iter().find(|r| r.system == row.system));
            let c = s.criteria.iter().find(|r| r.system == row.system);
            let act = s.activity.iter().find(|r| r.system == row.system);
            out.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} | {} | {} |\n",
                s.run.model_title(),
                row.system,
                fmt(&row.total),
                a.map_or("–".into(), |a| fmt(&a.total)),
                c.map_or("–".into(), |c| fmt(&c.grounded)),
                c.map_or("–".into(), |c| fmt(&c.roles)),
                c.and_then(|c| c.executable.as_ref())
                    .map_or("n/a".into(), fmt),
                act.map_or("–".into(), |a| fmt(&a.both)),
            ));
        }
    }
    for p in summary::paper_rows() {
        out.push_str(&format!(
            "| GPT-4o (paper) | {} | {:.1} ({}/{}) | – | – | – | – | – |\n",
            p.system, p.total_percent, p.success, p.filtered
        ));
    }
    Ok(out)
}
