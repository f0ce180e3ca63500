//! Running the chain: many tasks and variants advanced stage by stage together.
//!
//! [`transfer_many`] takes tasks and the variants to run on each. Every (task, variant) is a
//! job walking its variant's stages. Each round collects the next call of every live job,
//! answers from the task's memo the calls another variant already made (same rendered
//! prompt, model and seed: computed once per task), and sends the rest to the generator as
//! **one** [`TextGenerator::generate_batch`] call (the engine decodes them in one batched
//! forward pass; a remote backend sends them concurrently). [`transfer`] is the batch of one.
//!
//! Rounds are aligned so that batches hold alike calls: while any job still has
//! representation stages (Φc, Φp, Φcp, Φtp) to run, the jobs that reached Φts wait, so all
//! Φts calls (the long ones) of a batch are decoded together instead of one per round.
//!
//! Prefix reuse: every call of a task starts with the same system message, S, G (and G_t)
//! (see [`crate::transfer::prompt`]); the pipeline asks the generator to keep one cached
//! prefix per task of the batch alive ([`TextGenerator::reserve_prefix_cache`]).

use super::context::{Guidance, PairContext, StageCall};
use super::error::TransferError;
use super::rag::{self, RetrievalOptions};
use super::result::{StageUse, TransferResult};
use super::stages::target_sequence::{self, TargetSequenceDoc};
use super::stages::{
    common_property, target_property, CoreActivity, CoreProperty, Stage, TargetSequence,
};
use super::task::TransferTask;
use super::trace::CallRecord;
use super::variant::Variant;
use crate::engine::json::{parse_json_generation, JsonGenerationError};
use crate::engine::{GenerateRequest, Generation, Prompt, SamplingOptions, TextGenerator};
use crate::retrieval::RetrievalDatabases;
use serde::de::DeserializeOwned;
use std::collections::HashMap;
use std::time::Instant;

/// How to run the chain.
#[derive(Debug, Clone, PartialEq)]
pub struct TransferOptions {
    /// Sampling for every call (default greedy: the same task gives the same result).
    pub sampling: SamplingOptions,
    /// How p_rag is retrieved and cut.
    pub retrieval: RetrievalOptions,
}

impl Default for TransferOptions {
    fn default() -> Self {
        TransferOptions {
            sampling: SamplingOptions::greedy(),
            retrieval: RetrievalOptions::default(),
        }
    }
}

/// The results of one task: one per requested variant, in the order asked.
pub type TaskResults = Vec<(Variant, Result<TransferResult, TransferError>)>;

/// What [`transfer_many`] returns.
pub struct BatchOutcome {
    /// Per task, in input order: its variants' results, or why none could start (an invalid
    /// task, a prompt larger than the context, failed retrieval).
    pub tasks: Vec<Result<TaskResults, TransferError>>,
    /// Every model call made, in the order made.
    pub calls: Vec<CallRecord>,
}

/// Runs one variant on one task.
pub fn transfer(
    generator: &mut dyn TextGenerator,
    databases: Option<&RetrievalDatabases>,
    task: &TransferTask,
    variant: Variant,
    options: &TransferOptions,
) -> (Result<TransferResult, TransferError>, Vec<CallRecord>) {
    let mut outcome = transfer_many(
        generator,
        databases,
        std::slice::from_ref(task),
        &[variant],
        options,
    );
    let result = match outcome.tasks.pop().expect("one task") {
        Ok(mut results) => results.pop().expect("one variant").1,
        Err(e) => Err(e),
    };
    (result, outcome.calls)
}

/// Where a job is in its chain.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Next {
    Stage(Stage),
    Done,
}

/// One (task, variant) walking its stages.
struct Job {
    task: usize,
    variant: Variant,
    next: Next,
    /// The call the job waits on: its memo key and the call.
    pending: Option<(String, StageCall)>,
    core_activity: Option<CoreActivity>,
    core_property: Option<CoreProperty>,
    common_property: Option<CoreProperty>,
    target_property: Option<CoreProperty>,
    target_sequence: Option<TargetSequence>,
    uses: Vec<StageUse>,
    error: Option<TransferError>,
}

impl Job {
    fn new(task: usize, variant: Variant) -> Job {
        let first = variant
            .representation_stages()
            .first()
            .copied()
            .unwrap_or(Stage::TargetSequence);
        Job {
            task,
            variant,
            next: Next::Stage(first),
            pending: None,
            core_activity: None,
            core_property: None,
            common_property: None,
            target_property: None,
            target_sequence: None,
            uses: Vec::new(),
            error: None,
        }
    }

    fn live(&self) -> bool {
        self.error.is_none() && self.next != Next::Done
    }

    /// True while the job has representation stages left (see the module docs).
    fn in_representation(&self) -> bool {
        matches!(self.next, Next::Stage(s) if s < Stage::TargetSequence)
    }

    /// The stage after `stage` in this job's chain.
    fn after(&self, stage: Stage) -> Next {
        let stages = self.variant.representation_stages();
        match stages.iter().position(|&s| s == stage) {
            Some(i) if i + 1 < stages.len() => Next::Stage(stages[i + 1]),
            Some(_) => Next::Stage(Stage::TargetSequence),
            None => Next::Done,
        }
    }

    /// The job's next call.
    fn call(&self, ctx: &PairContext) -> Result<Option<StageCall>, TransferError> {
        let rag = self.variant.uses_retrieval();
        let Next::Stage(stage) = self.next else {
            return Ok(None);
        };
        let missing = || TransferError::Mismatch {
            task: ctx.task_name(),
            stage,
            message: "an earlier stage's answer is missing (a pipeline bug)".into(),
        };
        let c = self.core_activity.as_ref();
        let p = self.core_property.as_ref();
        Ok(Some(match stage {
            Stage::CoreActivity => ctx.core_activity(rag)?,
            Stage::CoreProperty => ctx.core_property(rag, c.ok_or_else(missing)?)?,
            Stage::CommonProperty => {
                ctx.common_property(c.ok_or_else(missing)?, p.ok_or_else(missing)?)?
            }
            Stage::TargetProperty => ctx.target_property(
                c.ok_or_else(missing)?,
                p.ok_or_else(missing)?,
                self.common_property.as_ref().ok_or_else(missing)?,
            )?,
            Stage::TargetSequence => ctx.target_sequence(
                Guidance {
                    core_activity: c,
                    core_property: p,
                    target_property: self.target_property.as_ref(),
                },
                None,
            )?,
            Stage::Decompose => return Ok(None),
        }))
    }

    /// Takes the answer to the job's pending call.
    fn accept(
        &mut self,
        ctx: &PairContext,
        stage: Stage,
        generation: &Generation,
    ) -> Result<(), TransferError> {
        let task = || ctx.task_name();
        let mismatch = |message: String| TransferError::Mismatch {
            task: task(),
            stage,
            message,
        };
        match stage {
            Stage::CoreActivity => {
                let c: CoreActivity = parse(ctx, stage, generation)?;
                if !ctx.nouns.contains(&c.noun) {
                    return Err(mismatch(format!("noun `{}` is not a word of G", c.noun)));
                }
                self.core_activity = Some(c);
            }
            Stage::CoreProperty => {
                let p: CoreProperty = parse(ctx, stage, generation)?;
                if let Some((_, e)) = p.entries().find(|(_, e)| {
                    e.kind == super::stages::ValueKind::Object
                        && !ctx.source_names.contains(&e.value)
                }) {
                    return Err(mismatch(format!("`{}` is not an object of G", e.value)));
                }
                self.core_property = Some(p);
            }
            Stage::CommonProperty => {
                let p_cp: CoreProperty = parse(ctx, stage, generation)?;
                let p = self.core_property.as_ref().expect("P before P_cp");
                if !common_property::follows(p, &p_cp) {
                    return Err(mismatch("P_cp changes a key or a value of P".into()));
                }
                self.common_property = Some(p_cp);
            }
            Stage::TargetProperty => {
                let p_t: CoreProperty = parse(ctx, stage, generation)?;
                let p_cp = self.common_property.as_ref().expect("P_cp before P_t");
                if !target_property::follows(p_cp, &p_t, &ctx.target_names) {
                    return Err(mismatch(
                        "P_t changes a kept value or names an object outside G_t".into(),
                    ));
                }
                self.target_property = Some(p_t);
            }
            Stage::TargetSequence => {
                let doc: TargetSequenceDoc = parse(ctx, stage, generation)?;
                let s_t = target_sequence::from_doc(doc, &ctx.task.source_sequence, &ctx.products)
                    .map_err(|e| mismatch(e.to_string()))?;
                if let Some(id) = s_t
                    .steps
                    .iter()
                    .flat_map(|s| &s.objects)
                    .find(|id| !ctx.target_ids.contains(id))
                {
                    return Err(mismatch(format!("`{id}` is not an id of G_t")));
                }
                self.target_sequence = Some(s_t);
            }
            Stage::Decompose => {}
        }
        self.next = self.after(stage);
        Ok(())
    }

    fn finish(
        self,
        ctx: &PairContext,
        model: &str,
        retrieval_seconds: f64,
    ) -> Result<TransferResult, TransferError> {
        if let Some(e) = self.error {
            return Err(e);
        }
        let target_sequence = self
            .target_sequence
            .ok_or_else(|| TransferError::Mismatch {
                task: ctx.task_name(),
                stage: Stage::TargetSequence,
                message: "the chain ended without a target sequence (a pipeline bug)".into(),
            })?;
        let rag = self.variant.uses_retrieval();
        Ok(TransferResult {
            task: ctx.task.id.clone(),
            variant: self.variant,
            model: model.to_owned(),
            retrieval: if rag { ctx.retrieval.clone() } else { None },
            core_activity: self.core_activity,
            core_property: self.core_property,
            common_property: self.common_property,
            target_property: self.target_property,
            products: ctx.products.clone(),
            target_sequence,
            calls: self.uses,
            retrieval_seconds: if rag { retrieval_seconds } else { 0.0 },
        })
    }
}

/// The document of a generation, as `T`.
fn parse<T: DeserializeOwned>(
    ctx: &PairContext,
    stage: Stage,
    generation: &Generation,
) -> Result<T, TransferError> {
    let answer = |source| TransferError::Answer {
        task: ctx.task_name(),
        stage,
        source,
    };
    let document = parse_json_generation(generation).map_err(answer)?;
    serde_json::from_value(document.clone())
        .map_err(|source| answer(JsonGenerationError::WrongShape { document, source }))
}

/// A task's state during a batch.
struct TaskState {
    ctx: PairContext,
    /// Answers by memo key: the generation and the index of its trace record.
    memo: HashMap<String, (Generation, usize)>,
    retrieval_seconds: f64,
}

/// Checks that `call` fits the generator's context, when the generator can tell.
fn check_fits(
    generator: &dyn TextGenerator,
    ctx: &PairContext,
    call: &StageCall,
) -> Result<(), TransferError> {
    let (Some(context), Some(prompt)) = (
        generator.context_length(),
        generator
            .count_prompt_tokens(&Prompt::Chat(call.messages.clone()))
            .map_err(|source| TransferError::Engine {
                task: ctx.task_name(),
                stage: call.stage,
                source,
            })?,
    ) else {
        return Ok(());
    };
    let needed = prompt + call.max_tokens;
    if needed > context {
        return Err(TransferError::ContextTooSmall {
            task: ctx.task_name(),
            stage: call.stage,
            needed,
            prompt,
            answer: call.max_tokens,
            context,
            model: generator.model_id().to_owned(),
        });
    }
    Ok(())
}

/// Validates a task, retrieves its p_rag when a variant needs it, renders its shared blocks
/// and checks that its largest first prompt (the direct Φts, which every variant's Φts
/// extends) fits the model.
fn prepare(
    generator: &dyn TextGenerator,
    databases: Option<&RetrievalDatabases>,
    task: &TransferTask,
    variants: &[Variant],
    options: &TransferOptions,
) -> Result<TaskState, TransferError> {
    task.validate()
        .map_err(|problems| super::task::TaskError::Invalid {
            path: None,
            problems,
        })?;
    let mut retrieval = None;
    let mut retrieval_seconds = 0.0;
    if let Some(&variant) = variants.iter().find(|v| v.uses_retrieval()) {
        let databases = databases.ok_or(TransferError::NeedsRetrieval { variant })?;
        let started = Instant::now();
        let (goal_step, spatial) = rag::retrieve(
            databases,
            &task.source_sequence,
            &task.source_scene,
            options.retrieval.k,
        )
        .map_err(|source| TransferError::Retrieval {
            task: task.id.clone().unwrap_or_else(|| "the task".into()),
            source,
        })?;
        let count = |text: &str| {
            generator
                .count_prompt_tokens(&Prompt::Raw(text.to_owned()))
                .ok()
                .flatten()
                .unwrap_or_else(|| rag::estimate_tokens(text))
        };
        retrieval = Some(rag::render(
            &goal_step,
            &spatial,
            options.retrieval.token_budget,
            &count,
        ));
        retrieval_seconds = started.elapsed().as_secs_f64();
    }
    let ctx = PairContext::new(task.clone(), retrieval)?;
    check_fits(
        generator,
        &ctx,
        &ctx.target_sequence(Guidance::default(), None)?,
    )?;
    Ok(TaskState {
        ctx,
        memo: HashMap::new(),
        retrieval_seconds,
    })
}

/// Runs `variants` on every task, advancing all of them stage by stage together (see the
/// module docs). Tasks fail alone: a bad task, or a failing call of one job, never stops the
/// others.
pub fn transfer_many(
    generator: &mut dyn TextGenerator,
    databases: Option<&RetrievalDatabases>,
    tasks: &[TransferTask],
    variants: &[Variant],
    options: &TransferOptions,
) -> BatchOutcome {
    let model = generator.model_id().to_owned();
    let mut states: Vec<Result<TaskState, TransferError>> = tasks
        .iter()
        .map(|t| prepare(generator, databases, t, variants, options))
        .collect();
    let mut jobs: Vec<Job> = Vec::new();
    for (t, state) in states.iter().enumerate() {
        if state.is_ok() {
            jobs.extend(variants.iter().map(|&v| Job::new(t, v)));
        }
    }
    let live_tasks = states.iter().filter(|s| s.is_ok()).count();
    generator.reserve_prefix_cache(live_tasks + 1);
    let mut calls: Vec<CallRecord> = Vec::new();

    loop {
        // Settle: take every answer the memos already have; leave each live job with the
        // call it waits on.
        for job in jobs.iter_mut().filter(|j| j.live() && j.pending.is_none()) {
            let state = states[job.task]
                .as_mut()
                .expect("jobs only of prepared tasks");
            loop {
                let call = match job.call(&state.ctx) {
                    Ok(Some(call)) => call,
                    Ok(None) => break,
                    Err(e) => {
                        job.error = Some(e);
                        break;
                    }
                };
                let key = serde_json::to_string(&call.request(&options.sampling))
                    .expect("requests serialize");
                match state.memo.get(&key) {
                    Some((generation, record)) => {
                        let stage = call.stage;
                        let generation = generation.clone();
                        let record = *record;
                        note_use(&mut calls[record], job, false);
                        if let Err(e) = job.accept(&state.ctx, stage, &generation) {
                            job.error = Some(e);
                            break;
                        }
                    }
                    None => {
                        if let Err(e) = check_fits(generator, &state.ctx, &call) {
                            job.error = Some(e);
                        } else {
                            job.pending = Some((key, call));
                        }
                        break;
                    }
                }
            }
        }
        let representing = jobs
            .iter()
            .any(|j| j.pending.is_some() && j.in_representation());
        // The distinct calls of this round, grouped by task (so one task's requests sit
        // together), with the jobs waiting on each.
        let mut batch: Vec<(usize, String, StageCall)> = Vec::new();
        let mut waiting: Vec<(usize, usize)> = Vec::new(); // (job, index in batch)
        for (j, job) in jobs.iter().enumerate() {
            let Some((key, call)) = &job.pending else {
                continue;
            };
            if representing && !job.in_representation() {
                continue;
            }
            let index = match batch
                .iter()
                .position(|(t, k, _)| *t == job.task && k == key)
            {
                Some(i) => i,
                None => {
                    batch.push((job.task, key.clone(), call.clone()));
                    batch.len() - 1
                }
            };
            waiting.push((j, index));
        }
        if batch.is_empty() {
            break;
        }
        let mut order: Vec<usize> = (0..batch.len()).collect();
        order.sort_by_key(|&i| batch[i].0);
        let requests: Vec<GenerateRequest> = order
            .iter()
            .map(|&i| batch[i].2.request(&options.sampling))
            .collect();
        let generations = generate_isolated(generator, &requests);
        let mut record_of = vec![0usize; batch.len()];
        let mut outcome_of: Vec<Option<Result<Generation, String>>> = vec![None; batch.len()];
        for (slot, &i) in order.iter().enumerate() {
            let (t, key, call) = &batch[i];
            let state = states[*t].as_mut().expect("prepared");
            match &generations[slot] {
                Ok(generation) => {
                    let mut record = CallRecord::from_generation(
                        generation,
                        call.stage,
                        0,
                        call.messages.clone(),
                        &model,
                        requests.len(),
                    );
                    record.task = state.ctx.task.id.clone();
                    record.parsed = parse_json_generation(generation).ok();
                    if record.parsed.is_none() {
                        record.error = parse_json_generation(generation)
                            .err()
                            .map(|e| e.to_string());
                    }
                    calls.push(record);
                    record_of[i] = calls.len() - 1;
                    state
                        .memo
                        .insert(key.clone(), (generation.clone(), calls.len() - 1));
                    outcome_of[i] = Some(Ok(generation.clone()));
                }
                Err(message) => outcome_of[i] = Some(Err(message.clone())),
            }
        }
        for (j, i) in waiting {
            let job = &mut jobs[j];
            let (_, call) = job.pending.take().expect("waiting job has a call");
            let state = states[job.task].as_ref().expect("prepared");
            match outcome_of[i]
                .as_ref()
                .expect("every batch entry has an outcome")
            {
                Ok(generation) => {
                    // The first job on a call computed it; the others share it.
                    let first = calls[record_of[i]].variants.is_empty();
                    note_use(&mut calls[record_of[i]], job, first);
                    if let Err(e) = job.accept(&state.ctx, call.stage, generation) {
                        job.error = Some(e);
                    }
                }
                Err(message) => {
                    job.error = Some(TransferError::Mismatch {
                        task: state.ctx.task_name(),
                        stage: call.stage,
                        message: format!("the model failed: {message}"),
                    });
                }
            }
        }
    }

    let mut per_task: Vec<TaskResults> = (0..tasks.len()).map(|_| Vec::new()).collect();
    for job in jobs {
        let state = states[job.task].as_ref().expect("prepared");
        let (t, variant) = (job.task, job.variant);
        let result = job.finish(&state.ctx, &model, state.retrieval_seconds);
        per_task[t].push((variant, result));
    }
    BatchOutcome {
        tasks: states
            .drain(..)
            .zip(per_task)
            .map(|(state, results)| state.map(|_| results))
            .collect(),
        calls,
    }
}

/// Adds a job's variant to a call's record and the call to the job's uses.
fn note_use(record: &mut CallRecord, job: &mut Job, computed: bool) {
    if !record.variants.contains(&job.variant) {
        record.variants.push(job.variant);
    }
    job.uses.push(StageUse::from_record(record, computed));
}

/// Runs a batch; if it fails as a whole, runs its requests one by one so that one bad
/// request fails alone.
fn generate_isolated(
    generator: &mut dyn TextGenerator,
    requests: &[GenerateRequest],
) -> Vec<Result<Generation, String>> {
    match generator.generate_batch(requests) {
        Ok(generations) => generations.into_iter().map(Ok).collect(),
        Err(_) if requests.len() > 1 => requests
            .iter()
            .map(|r| generator.generate(r).map_err(|e| e.to_string()))
            .collect(),
        Err(e) => vec![Err(e.to_string())],
    }
}
