//! Running an evaluation: select pairs (all, `--pairs FILE`, `--limit N`, `--shard K/N`), skip
//! the records `results.jsonl` already has, run the missing systems on batches of pairs
//! through [`crate::transfer::pipeline::transfer_many`] (every variant of every pair of a
//! batch advances together, the engine decodes alike calls in one batched pass, and calls the
//! variants share are made once per pair), judge each result, and append it durably. The
//! model calls of the batch in flight go through [`crate::eval::journal`], so a run killed
//! mid-batch resumes the batch without computing its finished calls again.
//!
//! For `direct`, which predicts no core activity, the feasibility filter and the H2 accuracy
//! use a separately inferred C, as in the paper: the no-RAG Φc answer of the same pair
//! (`goal`'s, which is the identical call) when `goal` runs too or ran before, else one Φc call
//! made for the purpose, batched over the pairs of a batch.

use crate::data::{Dataset, EvalPair};
use crate::engine::json::parse_json_generation;
use crate::engine::TextGenerator;
use crate::eval::activity::judge_activity;
use crate::eval::baseline;
use crate::eval::error::EvalError;
use crate::eval::journal::{CallJournal, JournaledGenerator};
use crate::eval::judge::{failed_verdict, Judge};
use crate::eval::procedure::{self, ProcedureCase};
use crate::eval::record::{
    ActivityVerdict, EvalRecord, ProcedureVerdict, RecordKey, System, Timings, Tokens,
    FORMAT_VERSION,
};
use crate::eval::results::ResultsFile;
use crate::retrieval::RetrievalDatabases;
use crate::transfer::context::PairContext;
use crate::transfer::pipeline::{transfer_many, TransferOptions};
use crate::transfer::result::TransferResult;
use crate::transfer::stages::{CoreActivity, Stage};
use crate::transfer::task::TransferTask;
use crate::transfer::variant::Variant;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The model id and file hash recorded with every record of the rule baseline.
pub const NO_MODEL: &str = "none";

/// A model as records name it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ModelIdentity {
    pub id: String,
    /// Lowercase hex sha256 of the model file.
    pub sha256: String,
}

/// Part K (1-based) of N of the selected pairs: pair i goes to shard i mod N.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl std::str::FromStr for Shard {
    type Err = EvalError;

    fn from_str(s: &str) -> Result<Shard, EvalError> {
        let bad = || EvalError::Shard(s.to_owned());
        let (k, n) = s.split_once('/').ok_or_else(bad)?;
        let k: usize = k.trim().parse().map_err(|_| bad())?;
        let n: usize = n.trim().parse().map_err(|_| bad())?;
        if k == 0 || n == 0 || k > n {
            return Err(bad());
        }
        Ok(Shard {
            index: k - 1,
            count: n,
        })
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index + 1, self.count)
    }
}

/// Which pairs to run.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Selection {
    /// Pair ids from `--pairs FILE` (with the file, for messages); all pairs when `None`.
    pub pairs: Option<(PathBuf, Vec<String>)>,
    /// Only pairs that pass filter (a) (`--feasible-only`): the others count in no success
    /// table of filter (a), so skipping them halves a run that reports that filter only.
    pub feasible_only: bool,
    /// The first N pairs of the selection (in dataset order: by source video, then level).
    pub limit: Option<usize>,
    pub shard: Option<Shard>,
}

impl Selection {
    /// The selected pairs, in dataset order.
    pub fn select<'a>(&self, dataset: &'a Dataset) -> Result<Vec<&'a EvalPair>, EvalError> {
        let mut pairs: Vec<&EvalPair> = match &self.pairs {
            Some((path, ids)) => {
                for id in ids {
                    if dataset.pair(id).is_none() {
                        return Err(EvalError::UnknownPair {
                            path: path.clone(),
                            pair_id: id.clone(),
                        });
                    }
                }
                dataset
                    .pairs
                    .iter()
                    .filter(|p| ids.contains(&p.pair_id))
                    .collect()
            }
            None => dataset.pairs.iter().collect(),
        };
        if self.feasible_only {
            pairs.retain(|p| p.feasible);
        }
        if let Some(n) = self.limit {
            pairs.truncate(n);
        }
        if let Some(shard) = self.shard {
            pairs = pairs
                .into_iter()
                .enumerate()
                .filter(|(i, _)| i % shard.count == shard.index)
                .map(|(_, p)| p)
                .collect();
        }
        Ok(pairs)
    }
}

/// Reads a `--pairs` file: pair ids one a line (blank lines and `#` comments ignored), or a
/// JSON array of ids.
pub fn read_pair_list(path: &Path) -> Result<Vec<String>, EvalError> {
    let text = std::fs::read_to_string(path).map_err(EvalError::io(path))?;
    if text.trim_start().starts_with('[') {
        return serde_json::from_str(&text).map_err(|e| EvalError::Parse {
            path: path.to_owned(),
            line: e.line(),
            message: format!("expected a JSON array of pair ids: {e}"),
        });
    }
    Ok(text
        .lines()
        .map(|l| l.split('#').next().unwrap_or("").trim())
        .filter(|l| !l.is_empty())
        .map(str::to_owned)
        .collect())
}

/// Everything a run needs besides the model.
#[derive(Debug, Clone)]
pub struct EvalConfig {
    pub systems: Vec<System>,
    pub selection: Selection,
    pub seed: u64,
    pub out: PathBuf,
    /// Pairs per batched pipeline call.
    pub batch_pairs: usize,
    pub transfer: TransferOptions,
    pub prompt_hash: String,
}

/// Where a run stands, after each record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Progress {
    /// Records of this run's selection that exist (resumed ones included).
    pub done: usize,
    pub total: usize,
    /// Records made by this process so far (for the ETA).
    pub made: usize,
    /// Successes among the done records that pass filter (a), and their count.
    pub successes: usize,
    pub feasible: usize,
}

/// What [`run`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct RunOutcome {
    pub selected_pairs: usize,
    /// Records found in `results.jsonl` already.
    pub resumed: usize,
    /// Model calls answered from `calls.jsonl`: the work an interrupted batch had done.
    pub replayed_calls: usize,
    /// Records made by this run.
    pub made: usize,
    pub wall_seconds: f64,
}

/// The models of a run: the one under test (absent for a baseline-only run), its retrieval
/// databases (for the RAG variants) and the optional procedure judge.
pub struct Models<'a> {
    pub generator: Option<(&'a mut dyn TextGenerator, ModelIdentity)>,
    pub databases: Option<&'a RetrievalDatabases>,
    pub judge: Option<(&'a mut dyn TextGenerator, ModelIdentity)>,
}

fn key(pair: &EvalPair, system: System, model: &ModelIdentity, config: &EvalConfig) -> RecordKey {
    RecordKey {
        pair_id: pair.pair_id.clone(),
        system,
        model_sha256: model.sha256.clone(),
        seed: config.seed,
        prompt_hash: config.prompt_hash.clone(),
    }
}

fn no_model() -> ModelIdentity {
    ModelIdentity {
        id: NO_MODEL.into(),
        sha256: NO_MODEL.into(),
    }
}

/// The identity records of `system` carry in this run.
fn identity_for(system: System, models: &Models<'_>) -> ModelIdentity {
    match (system, &models.generator) {
        (System::RuleBaseline, _) | (_, None) => no_model(),
        (_, Some((_, id))) => id.clone(),
    }
}

/// Runs the evaluation, resuming from `config.out/results.jsonl`. `progress` is called after
/// every record.
pub fn run(
    dataset: &Dataset,
    config: &EvalConfig,
    mut models: Models<'_>,
    progress: &mut dyn FnMut(Progress),
) -> Result<RunOutcome, EvalError> {
    let started = Instant::now();
    let judge = Judge::new(dataset);
    let pairs = config.selection.select(dataset)?;
    for pair in &pairs {
        if judge.requirements(pair).is_none() {
            return Err(EvalError::MissingRequirements {
                video: pair.source_video.clone(),
                pair_id: pair.pair_id.clone(),
            });
        }
    }
    let llm_systems: Vec<System> = config
        .systems
        .iter()
        .copied()
        .filter(|s| s.variant().is_some())
        .collect();
    if !llm_systems.is_empty() && models.generator.is_none() {
        return Err(EvalError::Mismatch(
            "the LLM variants need a model; pass --model, or --variants rule-baseline".into(),
        ));
    }
    let mut results = ResultsFile::open(&config.out)?;
    let keys: Vec<(usize, System, RecordKey)> = pairs
        .iter()
        .enumerate()
        .flat_map(|(i, p)| {
            config
                .systems
                .iter()
                .map(move |&s| (i, s, p))
                .collect::<Vec<_>>()
        })
        .map(|(i, s, p)| (i, s, key(p, s, &identity_for(s, &models), config)))
        .collect();
    let total = keys.len();
    let mut state = Progress {
        done: 0,
        total,
        made: 0,
        successes: 0,
        feasible: 0,
    };
    let count = |state: &mut Progress, r: &EvalRecord| {
        state.done += 1;
        if r.feasible {
            state.feasible += 1;
            state.successes += usize::from(r.verdict.success);
        }
    };
    let mut resumed = 0;
    for (_, _, k) in &keys {
        if let Some(r) = results.get(k) {
            count(&mut state, r);
            resumed += 1;
        }
    }
    progress(state);

    // The rule baseline: no model, instant.
    for (i, system, k) in &keys {
        if *system != System::RuleBaseline || results.contains(k) {
            continue;
        }
        let record = baseline_record(dataset, &judge, pairs[*i], k.clone())?;
        count(&mut state, &record);
        state.made += 1;
        results.append(record)?;
        progress(state);
    }

    // The LLM variants, batch by batch over the pairs that miss any.
    let mut replayed_calls = 0;
    if let Some((generator, identity)) = models.generator.as_mut() {
        let missing: Vec<usize> = (0..pairs.len())
            .filter(|&i| {
                llm_systems
                    .iter()
                    .any(|&s| !results.contains(&key(pairs[i], s, identity, config)))
            })
            .collect();
        let mut journal = CallJournal::open(&config.out, &identity.sha256)?;
        for chunk in missing.chunks(config.batch_pairs.max(1)) {
            let chunk_pairs: Vec<&EvalPair> = chunk.iter().map(|&i| pairs[i]).collect();
            let mut journaled = JournaledGenerator::new(&mut **generator, &mut journal);
            let records =
                run_batch(
                    dataset,
                    &judge,
                    config,
                    &mut journaled,
                    identity,
                    models.databases,
                    models.judge.as_mut().map(
                        |(g, id)| -> (&mut dyn TextGenerator, &ModelIdentity) { (&mut **g, &*id) },
                    ),
                    &chunk_pairs,
                    &llm_systems,
                    &results,
                )?;
            journaled.finish()?;
            for record in records {
                if results.contains(&record.key) {
                    continue;
                }
                count(&mut state, &record);
                state.made += 1;
                results.append(record)?;
                progress(state);
            }
            // The batch's records are durable: its calls are no longer needed.
            journal.clear()?;
        }
        replayed_calls = journal.replayed;
    }
    Ok(RunOutcome {
        selected_pairs: pairs.len(),
        resumed,
        replayed_calls,
        made: state.made,
        wall_seconds: started.elapsed().as_secs_f64(),
    })
}

/// The common fields of a pair's record.
fn base_record(pair: &EvalPair, task: &TransferTask, key: RecordKey, model: &str) -> EvalRecord {
    EvalRecord {
        format: FORMAT_VERSION,
        key,
        model: model.to_owned(),
        source_video: pair.source_video.clone(),
        level: pair.level,
        inclusion_ratio: pair.inclusion_ratio,
        feasible: pair.feasible,
        unmet_roles: pair.unmet_roles.clone(),
        source_actions: task.source_sequence.len(),
        target_actions: 0,
        activity: None,
        transfer: None,
        baseline: None,
        error: None,
        verdict: failed_verdict("not run", false),
        tokens: Tokens::default(),
        seconds: Timings::default(),
    }
}

fn baseline_record(
    dataset: &Dataset,
    judge: &Judge<'_>,
    pair: &EvalPair,
    key: RecordKey,
) -> Result<EvalRecord, EvalError> {
    let started = Instant::now();
    let task = TransferTask::from_eval_pair(dataset, pair)?;
    let requirements = judge.requirements(pair).expect("checked before the run");
    let sequence = baseline::transfer(
        &task.source_sequence,
        &task.source_scene,
        &task.target_scene,
        &dataset.lexicon,
    );
    let products = product_names(&task);
    let verdict = judge.judge(
        pair,
        requirements,
        &task.source_sequence,
        &task.source_scene,
        &task.target_scene,
        &sequence,
        &products,
        None,
    );
    let mut record = base_record(pair, &task, key, NO_MODEL);
    record.target_actions = sequence.performed().count();
    record.baseline = Some(sequence);
    record.verdict = verdict;
    record.seconds.judge = started.elapsed().as_secs_f64();
    Ok(record)
}

/// Judges a stored record again with this build's rules (after a judge fix), keeping its S_t,
/// plan, tokens, timings and any procedure verdict, so that no model run is repeated to apply
/// a corrected rule. A record whose chain produced no S_t keeps its failed verdict.
pub fn rejudge(
    dataset: &Dataset,
    judge: &Judge<'_>,
    record: &mut EvalRecord,
) -> Result<(), EvalError> {
    let pair = dataset
        .pair(&record.key.pair_id)
        .ok_or_else(|| EvalError::UnknownPair {
            path: dataset.layout.pairs(),
            pair_id: record.key.pair_id.clone(),
        })?;
    let requirements = judge
        .requirements(pair)
        .ok_or_else(|| EvalError::MissingRequirements {
            video: pair.source_video.clone(),
            pair_id: pair.pair_id.clone(),
        })?;
    let task = TransferTask::from_eval_pair(dataset, pair)?;
    let products = product_names(&task);
    let (sequence, execution) = match (&record.baseline, &record.transfer) {
        (Some(sequence), _) => (sequence, None),
        (None, Some(result)) => (&result.target_sequence, Some(&result.execution)),
        (None, None) => return Ok(()),
    };
    let mut verdict = judge.judge(
        pair,
        requirements,
        &task.source_sequence,
        &task.source_scene,
        &task.target_scene,
        sequence,
        &products,
        execution,
    );
    if let Some(procedure) = record.verdict.procedure.take() {
        verdict.success = verdict.success && procedure.pass;
        verdict.procedure = Some(procedure);
    }
    record.verdict = verdict;
    record.activity = record.activity.take().map(|a| {
        judge_activity(
            &a.predicted,
            &task.source_scene,
            &task.target_scene,
            pair,
            requirements,
            dataset,
        )
    });
    Ok(())
}

/// Judges the procedure of stored records with `judge_model` (`retask eval summarize
/// --judge-model`): each record's rule verdict is recomputed by this build ([`rejudge`]), any
/// earlier procedure verdict is replaced, and the new one joins success, as in a run with
/// `--judge-model`. Records without an S_t (the baseline, failed chains) get none. The judge
/// sees `pairs_per_batch` pairs' records at a time; `progress(done, total)` follows the
/// records. Returns how many records were judged.
pub fn judge_procedures(
    dataset: &Dataset,
    records: &mut [EvalRecord],
    judge_model: &mut dyn TextGenerator,
    identity: &ModelIdentity,
    seed: u64,
    pairs_per_batch: usize,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<usize, EvalError> {
    let judge = Judge::new(dataset);
    for record in records.iter_mut() {
        record.verdict.procedure = None;
        rejudge(dataset, &judge, record)?;
    }
    let mut pair_ids: Vec<String> = Vec::new();
    for record in records.iter() {
        if record.transfer.is_some() && !pair_ids.contains(&record.key.pair_id) {
            pair_ids.push(record.key.pair_id.clone());
        }
    }
    let total = records.iter().filter(|r| r.transfer.is_some()).count();
    let mut done = 0;
    progress(done, total);
    for chunk in pair_ids.chunks(pairs_per_batch.max(1)) {
        let pairs: Vec<&EvalPair> = chunk
            .iter()
            .map(|id| {
                dataset.pair(id).ok_or_else(|| EvalError::UnknownPair {
                    path: dataset.layout.pairs(),
                    pair_id: id.clone(),
                })
            })
            .collect::<Result<_, _>>()?;
        let tasks: Vec<TransferTask> = pairs
            .iter()
            .map(|p| TransferTask::from_eval_pair(dataset, p))
            .collect::<Result<_, _>>()?;
        let which: Vec<usize> = (0..records.len())
            .filter(|&i| records[i].transfer.is_some() && chunk.contains(&records[i].key.pair_id))
            .collect();
        let judged = which.len();
        let mut batch: Vec<EvalRecord> = which.iter().map(|&i| records[i].clone()).collect();
        add_procedure_verdicts(
            dataset,
            &tasks,
            &pairs,
            &mut batch,
            judge_model,
            identity,
            seed,
        );
        for (i, record) in which.into_iter().zip(batch) {
            records[i] = record;
        }
        done += judged;
        progress(done, total);
    }
    Ok(total)
}

/// Product id → name for the products Φts may make in a task.
fn product_names(task: &TransferTask) -> BTreeMap<String, String> {
    crate::transfer::stages::target_sequence::product_candidates(
        &task.source_scene,
        &task.target_scene,
    )
    .into_iter()
    .map(|p| (p.id, p.name))
    .collect()
}

/// The tokens and seconds of a transfer's computed calls.
fn usage(result: &TransferResult) -> (Tokens, Timings) {
    let mut tokens = Tokens::default();
    let mut seconds = Timings::default();
    for call in &result.calls {
        if call.computed {
            tokens.calls += 1;
            tokens.prompt += call.prompt_tokens;
            tokens.reused += call.reused_prompt_tokens;
            tokens.generated += call.generated_tokens;
            tokens.forced += call.forced_tokens;
            seconds.prompt += call.prompt_seconds;
            seconds.decode += call.decode_seconds;
        } else {
            tokens.shared_calls += 1;
        }
    }
    seconds.retrieval = result.retrieval_seconds;
    seconds.executor = result.executor_seconds;
    (tokens, seconds)
}

/// Φc without retrieval for each task (the separately inferred core activity of `direct`),
/// in one batched call, with the tokens and seconds each took.
fn infer_core_activities(
    generator: &mut dyn TextGenerator,
    tasks: &[&TransferTask],
    options: &TransferOptions,
) -> Vec<(Option<CoreActivity>, Tokens, Timings)> {
    let mut requests = Vec::new();
    let mut slots = Vec::new();
    for task in tasks {
        let call = PairContext::new((*task).clone(), None)
            .and_then(|ctx| ctx.core_activity(false))
            .ok();
        slots.push(call.is_some());
        if let Some(call) = call {
            requests.push(call.request(&options.sampling_for(Stage::CoreActivity, 0)));
        }
    }
    let generations = if requests.is_empty() {
        Vec::new()
    } else {
        generator.generate_batch(&requests).unwrap_or_default()
    };
    let mut generations = generations.into_iter();
    slots
        .into_iter()
        .map(|made| {
            let Some(g) = made.then(|| generations.next()).flatten() else {
                return (None, Tokens::default(), Timings::default());
            };
            let tokens = Tokens {
                prompt: g.stats.prompt_tokens,
                reused: g.stats.reused_prompt_tokens,
                generated: g.stats.generated_tokens,
                forced: g.stats.forced_tokens,
                calls: 1,
                shared_calls: 0,
            };
            let seconds = Timings {
                prompt: g.stats.prompt_seconds,
                decode: g.stats.decode_seconds,
                ..Timings::default()
            };
            let c = parse_json_generation(&g)
                .ok()
                .and_then(|v| serde_json::from_value::<CoreActivity>(v).ok());
            (c, tokens, seconds)
        })
        .collect()
}

/// One batch of pairs through the pipeline, judged.
#[allow(clippy::too_many_arguments)]
fn run_batch(
    dataset: &Dataset,
    judge: &Judge<'_>,
    config: &EvalConfig,
    generator: &mut dyn TextGenerator,
    identity: &ModelIdentity,
    databases: Option<&RetrievalDatabases>,
    procedure_judge: Option<(&mut dyn TextGenerator, &ModelIdentity)>,
    pairs: &[&EvalPair],
    systems: &[System],
    results: &ResultsFile,
) -> Result<Vec<EvalRecord>, EvalError> {
    let tasks: Vec<TransferTask> = pairs
        .iter()
        .map(|p| TransferTask::from_eval_pair(dataset, p))
        .collect::<Result<_, _>>()?;
    // The variants any pair of the batch misses (a pair that has some of them already gets
    // them recomputed and the duplicates are not appended).
    let variants: Vec<Variant> = systems
        .iter()
        .filter(|&&s| {
            pairs
                .iter()
                .any(|p| !results.contains(&key(p, s, identity, config)))
        })
        .filter_map(|s| s.variant())
        .collect();
    let outcome = transfer_many(generator, databases, &tasks, &variants, &config.transfer);

    // The core activity `direct` is filtered and scored by.
    let mut direct_activity: Vec<Option<CoreActivity>> = vec![None; pairs.len()];
    let mut direct_usage: Vec<(Tokens, Timings)> = vec![Default::default(); pairs.len()];
    if variants.contains(&Variant::Direct) {
        let mut need: Vec<usize> = Vec::new();
        for (i, pair) in pairs.iter().enumerate() {
            let from_goal = outcome.tasks[i]
                .as_ref()
                .ok()
                .and_then(|rs| rs.iter().find(|(v, _)| *v == Variant::Goal))
                .and_then(|(_, r)| r.as_ref().ok())
                .and_then(|r| r.core_activity.clone())
                .or_else(|| {
                    results
                        .get(&key(pair, System::Goal, identity, config))
                        .and_then(|r| r.activity.as_ref().map(|a| a.predicted.clone()))
                });
            match from_goal {
                Some(c) => direct_activity[i] = Some(c),
                None => need.push(i),
            }
        }
        if !need.is_empty() {
            let needed: Vec<&TransferTask> = need.iter().map(|&i| &tasks[i]).collect();
            for (&i, (c, tokens, seconds)) in
                need.iter()
                    .zip(infer_core_activities(generator, &needed, &config.transfer))
            {
                direct_activity[i] = c;
                direct_usage[i] = (tokens, seconds);
            }
        }
    }

    let mut records: Vec<EvalRecord> = Vec::new();
    for (i, pair) in pairs.iter().enumerate() {
        let task = &tasks[i];
        let requirements = judge.requirements(pair).expect("checked before the run");
        let products = product_names(task);
        let per_variant: Vec<(Variant, Result<TransferResult, String>)> = match &outcome.tasks[i] {
            Ok(rs) => rs
                .iter()
                .map(|(v, r)| (*v, r.as_ref().cloned().map_err(|e| e.to_string())))
                .collect(),
            Err(e) => variants.iter().map(|v| (*v, Err(e.to_string()))).collect(),
        };
        for (variant, result) in per_variant {
            let system = System::from_variant(variant);
            let k = key(pair, system, identity, config);
            if results.contains(&k) {
                continue;
            }
            let started = Instant::now();
            let mut record = base_record(pair, task, k, &identity.id);
            let activity = match variant {
                Variant::Direct => direct_activity[i].clone(),
                _ => result.as_ref().ok().and_then(|r| r.core_activity.clone()),
            };
            record.activity = activity.map(|c| -> ActivityVerdict {
                judge_activity(
                    &c,
                    &task.source_scene,
                    &task.target_scene,
                    pair,
                    requirements,
                    dataset,
                )
            });
            match result {
                Ok(result) => {
                    record.verdict = judge.judge(
                        pair,
                        requirements,
                        &task.source_sequence,
                        &task.source_scene,
                        &task.target_scene,
                        &result.target_sequence,
                        &products,
                        Some(&result.execution),
                    );
                    record.target_actions = result.target_sequence.performed().count();
                    let (tokens, seconds) = usage(&result);
                    record.tokens = tokens;
                    record.seconds = seconds;
                    record.transfer = Some(result);
                }
                Err(e) => {
                    record.verdict = failed_verdict(&e, true);
                    record.error = Some(e);
                }
            }
            if variant == Variant::Direct {
                let (tokens, seconds) = &direct_usage[i];
                record.tokens.prompt += tokens.prompt;
                record.tokens.reused += tokens.reused;
                record.tokens.generated += tokens.generated;
                record.tokens.forced += tokens.forced;
                record.tokens.calls += tokens.calls;
                record.seconds.prompt += seconds.prompt;
                record.seconds.decode += seconds.decode;
            }
            record.seconds.judge += started.elapsed().as_secs_f64();
            records.push(record);
        }
    }

    if let Some((judge_model, judge_identity)) = procedure_judge {
        add_procedure_verdicts(
            dataset,
            &tasks,
            pairs,
            &mut records,
            judge_model,
            judge_identity,
            config.seed,
        );
    }
    Ok(records)
}

/// Asks the judge model about every record with an S_t, in one batch, and folds its verdict
/// into success.
fn add_procedure_verdicts(
    dataset: &Dataset,
    tasks: &[TransferTask],
    pairs: &[&EvalPair],
    records: &mut [EvalRecord],
    judge_model: &mut dyn TextGenerator,
    identity: &ModelIdentity,
    seed: u64,
) {
    let started = Instant::now();
    let mut cases = Vec::new();
    let mut which = Vec::new();
    for (r, record) in records.iter().enumerate() {
        let Some(transfer) = &record.transfer else {
            continue;
        };
        let Some(t) = pairs.iter().position(|p| p.pair_id == record.key.pair_id) else {
            continue;
        };
        let task = &tasks[t];
        let name = |id: &str| {
            task.target_scene
                .node(id)
                .map(|n| n.name.clone())
                .or_else(|| {
                    transfer
                        .products
                        .iter()
                        .find(|p| p.id == id)
                        .map(|p| p.name.clone())
                })
                .unwrap_or_else(|| id.to_owned())
        };
        cases.push(ProcedureCase {
            goal: dataset
                .record(&record.source_video)
                .map(|r| r.goal_description.clone())
                .unwrap_or_default(),
            source_steps: task.source_sequence.clone(),
            core_activity: record.activity.as_ref().map(|a| a.predicted.to_string()),
            target_steps: transfer
                .target_sequence
                .performed()
                .map(|s| {
                    let objects: Vec<String> = s.objects.iter().map(|id| name(id)).collect();
                    format!("{} [{}]", s.text, objects.join(", "))
                })
                .collect(),
        });
        which.push(r);
    }
    let answers = procedure::judge_batch(judge_model, &cases, seed);
    let per_record = started.elapsed().as_secs_f64() / which.len().max(1) as f64;
    for (r, answer) in which.into_iter().zip(answers) {
        let verdict = match answer {
            Ok(a) => ProcedureVerdict {
                pass: a.verdict == procedure::Judgement::Appropriate,
                reason: a.reason,
                model: identity.id.clone(),
                model_sha256: identity.sha256.clone(),
            },
            Err(e) => ProcedureVerdict {
                pass: false,
                reason: format!("the judge's answer did not parse: {e}"),
                model: identity.id.clone(),
                model_sha256: identity.sha256.clone(),
            },
        };
        let record = &mut records[r];
        record.verdict.success = record.verdict.success && verdict.pass;
        record.verdict.procedure = Some(verdict);
        record.seconds.judge += per_record;
    }
}
