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
//! (see [`crate::transfer::prompt`]); the pipeline asks the generator to keep the cached
//! prefixes of every task's branches alive ([`TextGenerator::reserve_prefix_cache`]), and
//! the engine computes a prefix that several calls of one batch share once, before them
//! ([`crate::engine::Llm::generate_batch`]).

use super::context::{Guidance, PairContext, Refinement, StageCall};
use super::error::TransferError;
use super::executor::{execute, Execution};
use super::plan::Plan;
use super::rag::{self, RetrievalOptions};
use super::result::{Attempt, StageUse, TransferResult};
use super::stages::decompose::{self, DecompositionDoc};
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
    /// Sampling for every call (default: greedy with a repetition penalty of 1.2, so the same
    /// task gives the same result; without the penalty a small model lists one object id
    /// four times).
    pub sampling: SamplingOptions,
    /// How p_rag is retrieved and cut.
    pub retrieval: RetrievalOptions,
    /// How many times Φts may rewrite S_t after the executor finds a failure.
    pub refinement_rounds: usize,
    /// The temperature of the rewrites (seeded with `sampling.seed` + round, so still
    /// reproducible): greedy decoding tends to write the same S_t again.
    pub refinement_temperature: f32,
}

/// Rewrites after executor findings, unless configured otherwise.
pub const DEFAULT_REFINEMENT_ROUNDS: usize = 2;

/// Findings shown to Φts per rewrite (the first ones in plan order).
const FINDINGS_SHOWN: usize = 4;

impl Default for TransferOptions {
    fn default() -> Self {
        TransferOptions {
            sampling: default_sampling(),
            retrieval: RetrievalOptions::default(),
            refinement_rounds: DEFAULT_REFINEMENT_ROUNDS,
            refinement_temperature: 0.7,
        }
    }
}

/// Greedy decoding with a repetition penalty of 1.2 (see [`TransferOptions::sampling`]).
pub fn default_sampling() -> SamplingOptions {
    SamplingOptions {
        repetition_penalty: 1.2,
        ..SamplingOptions::greedy()
    }
}

impl TransferOptions {
    /// The sampling of a `stage` call in refinement round `round`: the chain's own, except
    /// for Φts rewrites.
    pub fn sampling_for(&self, stage: Stage, round: usize) -> SamplingOptions {
        if round == 0 || stage != Stage::TargetSequence {
            return self.sampling.clone();
        }
        SamplingOptions {
            temperature: self.refinement_temperature,
            top_k: 40,
            top_p: 0.95,
            seed: self.sampling.seed.wrapping_add(round as u64),
            ..self.sampling.clone()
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
    /// 0 for the first Φts and decomposition, n after the n-th executor failure.
    round: usize,
    /// The call the job waits on: its memo key and the call.
    pending: Option<(String, StageCall)>,
    core_activity: Option<CoreActivity>,
    core_property: Option<CoreProperty>,
    common_property: Option<CoreProperty>,
    target_property: Option<CoreProperty>,
    target_sequence: Option<TargetSequence>,
    /// Every S_t with its plan and verdict, in round order; the last is the result.
    attempts: Vec<Attempt>,
    executor_seconds: f64,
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
            round: 0,
            pending: None,
            core_activity: None,
            core_property: None,
            common_property: None,
            target_property: None,
            target_sequence: None,
            attempts: Vec::new(),
            executor_seconds: 0.0,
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
            None => match stage {
                Stage::TargetSequence => Next::Stage(Stage::Decompose),
                _ => Next::Done,
            },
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
            Stage::TargetSequence => {
                let findings: Vec<String>;
                let refinement = match self.attempts.last() {
                    Some(last) => {
                        findings = last
                            .execution
                            .failures()
                            .take(FINDINGS_SHOWN)
                            .map(|f| f.to_string())
                            .collect();
                        Some(Refinement {
                            previous: &last.target_sequence,
                            findings: &findings,
                        })
                    }
                    None => None,
                };
                ctx.target_sequence(
                    Guidance {
                        core_activity: c,
                        core_property: p,
                        target_property: self.target_property.as_ref(),
                    },
                    refinement,
                )?
            }
            Stage::Decompose => {
                ctx.decompose(self.target_sequence.as_ref().ok_or_else(missing)?)?
            }
        }))
    }

    /// Runs the executor on `plan` for the current S_t and decides what comes next: done
    /// when the plan executes or the rounds are spent, else a rewrite.
    fn judge(&mut self, ctx: &PairContext, plan: Plan, options: &TransferOptions) {
        let started = Instant::now();
        let execution = execute(&ctx.task.target_scene, &plan);
        self.executor_seconds += started.elapsed().as_secs_f64();
        let executable = execution.executable;
        let s_t = self.target_sequence.as_ref().expect("S_t before its plan");
        // A rewrite identical to an earlier S_t would get the same plan and the same verdict.
        let repeated = self.attempts.iter().any(|a| &a.target_sequence == s_t);
        self.attempts.push(Attempt {
            round: self.round,
            target_sequence: self.target_sequence.take().expect("S_t before its plan"),
            plan,
            execution,
        });
        if executable || repeated || self.round >= options.refinement_rounds {
            self.next = Next::Done;
        } else {
            self.round += 1;
            self.next = Next::Stage(Stage::TargetSequence);
        }
    }

    /// Takes the answer to the job's pending call.
    fn accept(
        &mut self,
        ctx: &PairContext,
        stage: Stage,
        generation: &Generation,
        options: &TransferOptions,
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
                let nothing_to_do = s_t.performed().next().is_none();
                self.target_sequence = Some(s_t);
                if nothing_to_do {
                    // Every step dropped: an empty plan, judged without a call.
                    self.judge(ctx, Plan::default(), options);
                    return Ok(());
                }
            }
            Stage::Decompose => {
                let doc: DecompositionDoc = parse(ctx, stage, generation)?;
                let s_t = self
                    .target_sequence
                    .as_ref()
                    .expect("S_t before decomposition");
                let plan = decompose::plan(doc, s_t, &ctx.products).map_err(mismatch)?;
                self.judge(ctx, plan, options);
                return Ok(());
            }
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
        let mut attempts = self.attempts;
        let last = attempts.pop().ok_or_else(|| TransferError::Mismatch {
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
            target_sequence: last.target_sequence,
            plan: last.plan,
            execution: last.execution,
            refinements: attempts,
            calls: self.uses,
            retrieval_seconds: if rag { retrieval_seconds } else { 0.0 },
            executor_seconds: self.executor_seconds,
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

/// What [`transfer_many_observed`] reports before each batched model call.
#[derive(Debug, Clone, PartialEq)]
pub struct Progress {
    /// The batch's number, from 1.
    pub batch: usize,
    /// The calls of this batch per stage, in chain order (refinement round > 0 included).
    pub stages: Vec<(Stage, usize)>,
    /// The highest refinement round among this batch's calls.
    pub round: usize,
    /// (task, variant) jobs finished so far (with a result or an error), and all of them.
    pub jobs_done: usize,
    pub jobs: usize,
    /// Model calls computed so far, and those answered from a task's memo instead.
    pub calls_computed: usize,
    pub calls_shared: usize,
}

impl std::fmt::Display for Progress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let stages: Vec<String> = self
            .stages
            .iter()
            .map(|(stage, n)| format!("{} x{n}", stage.symbol()))
            .collect();
        write!(f, "batch {}: {}", self.batch, stages.join(", "))?;
        if self.round > 0 {
            write!(f, " (rewrite round {})", self.round)?;
        }
        write!(
            f,
            "; {}/{} done, {} calls made, {} shared",
            self.jobs_done, self.jobs, self.calls_computed, self.calls_shared
        )
    }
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
    transfer_many_observed(generator, databases, tasks, variants, options, &mut |_| {})
}

/// [`transfer_many`], calling `on_progress` before each batched model call (a long run's
/// progress bar).
pub fn transfer_many_observed(
    generator: &mut dyn TextGenerator,
    databases: Option<&RetrievalDatabases>,
    tasks: &[TransferTask],
    variants: &[Variant],
    options: &TransferOptions,
    on_progress: &mut dyn FnMut(&Progress),
) -> BatchOutcome {
    let mut batches = 0usize;
    let mut shared = 0usize;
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
    // A task's calls branch after the shared S and G: p_rag (the RAG variants' Φc and Φp),
    // G_t (Φts, decomposition) and C + P (a property variant's later stages, one branch per
    // such variant); one cached prefix per branch per variant bounds them all. A rewrite's
    // prompt is its first Φts prompt and the findings, so that Φts entry must outlive the two
    // rounds of calls between them (its decomposition's, and the next), in which every live
    // chain stores an entry, a warmed shared prefix may be stored, and older entries are
    // used (which makes them recent). Chains of different variants reach Φts in different
    // rounds (direct after two stages, the property variants after five), so those rounds
    // hold all of the batch's chains: three entries per chain per round covers them. With
    // less, in batches of four tasks about half the first rewrites recomputed the Φts prompt
    // from G_t's end. Entries share what they share with their origin (`KvCache::freeze`),
    // so the room costs only their own tails (2 pairs × 5 variants: peak RSS 1.83 → 2.20 GB).
    generator.reserve_prefix_cache(live_tasks * (7 * variants.len() + 1) + 1);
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
                let key = serde_json::to_string(
                    &call.request(&options.sampling_for(call.stage, job.round)),
                )
                .expect("requests serialize");
                match state.memo.get(&key) {
                    Some((generation, record)) => {
                        let stage = call.stage;
                        let generation = generation.clone();
                        let record = *record;
                        note_use(&mut calls[record], job, false);
                        shared += 1;
                        if let Err(e) = job.accept(&state.ctx, stage, &generation, options) {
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
        let mut batch: Vec<(usize, String, StageCall, usize)> = Vec::new();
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
                .position(|(t, k, _, _)| *t == job.task && k == key)
            {
                Some(i) => i,
                None => {
                    batch.push((job.task, key.clone(), call.clone(), job.round));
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
            .map(|&i| {
                batch[i]
                    .2
                    .request(&options.sampling_for(batch[i].2.stage, batch[i].3))
            })
            .collect();
        batches += 1;
        let mut stages: Vec<(Stage, usize)> = Vec::new();
        for (_, _, call, _) in &batch {
            match stages.iter_mut().find(|(s, _)| *s == call.stage) {
                Some((_, n)) => *n += 1,
                None => stages.push((call.stage, 1)),
            }
        }
        stages.sort_by_key(|(s, _)| *s);
        on_progress(&Progress {
            batch: batches,
            stages,
            round: batch.iter().map(|b| b.3).max().unwrap_or(0),
            jobs_done: jobs.iter().filter(|j| !j.live()).count(),
            jobs: jobs.len(),
            calls_computed: calls.len(),
            calls_shared: shared,
        });
        let generations = generate_isolated(generator, &requests);
        let mut record_of = vec![0usize; batch.len()];
        let mut outcome_of: Vec<Option<Result<Generation, String>>> = vec![None; batch.len()];
        for (slot, &i) in order.iter().enumerate() {
            let (t, key, call, round) = &batch[i];
            let state = states[*t].as_mut().expect("prepared");
            match &generations[slot] {
                Ok(generation) => {
                    let mut record = CallRecord::from_generation(
                        generation,
                        call.stage,
                        *round,
                        call.messages.clone(),
                        requests[slot]
                            .options
                            .json_schema
                            .clone()
                            .unwrap_or_default(),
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
                    shared += usize::from(!first);
                    note_use(&mut calls[record_of[i]], job, first);
                    if let Err(e) = job.accept(&state.ctx, call.stage, generation, options) {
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
    let mut use_ = StageUse::from_record(record, computed);
    use_.round = job.round;
    job.uses.push(use_);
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

/// What [`decompose`] returns: the plan of a sequence and the executor's verdict on it.
pub struct Decomposition {
    pub plan: Plan,
    pub execution: Execution,
    /// The model call.
    pub call: CallRecord,
}

/// Decomposes a given S_t (from a transfer, or written by hand) in the target scene of
/// `task` into primitives and runs the executor on them: `retask decompose`.
pub fn decompose(
    generator: &mut dyn TextGenerator,
    task: &TransferTask,
    s_t: &TargetSequence,
    options: &TransferOptions,
) -> Result<Decomposition, TransferError> {
    task.validate()
        .map_err(|problems| super::task::TaskError::Invalid {
            path: None,
            problems,
        })?;
    let ctx = PairContext::new(task.clone(), None)?;
    let model = generator.model_id().to_owned();
    if s_t.performed().next().is_none() {
        return Err(TransferError::Mismatch {
            task: ctx.task_name(),
            stage: Stage::Decompose,
            message: "the sequence has no steps to decompose".into(),
        });
    }
    let call = ctx.decompose(s_t)?;
    check_fits(generator, &ctx, &call)?;
    let generation = generator
        .generate(&call.request(&options.sampling_for(Stage::Decompose, 0)))
        .map_err(|source| TransferError::Engine {
            task: ctx.task_name(),
            stage: Stage::Decompose,
            source,
        })?;
    let mut record = CallRecord::from_generation(
        &generation,
        Stage::Decompose,
        0,
        call.messages.clone(),
        call.schema.clone(),
        &model,
        1,
    );
    record.task = task.id.clone();
    record.parsed = parse_json_generation(&generation).ok();
    let doc: DecompositionDoc = parse(&ctx, Stage::Decompose, &generation)?;
    let plan =
        decompose::plan(doc, s_t, &ctx.products).map_err(|message| TransferError::Mismatch {
            task: ctx.task_name(),
            stage: Stage::Decompose,
            message,
        })?;
    let execution = execute(&task.target_scene, &plan);
    Ok(Decomposition {
        plan,
        execution,
        call: record,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::{GenerationStats, StopReason};
    use crate::transfer::scene::{Scene, SceneNode};

    /// Stands in for a model in this one test: answers each call from a script chosen by
    /// what its prompt asks, so the refinement loop can be driven through a failure.
    struct Scripted {
        prompts: Vec<String>,
    }

    impl TextGenerator for Scripted {
        fn model_id(&self) -> &str {
            "scripted"
        }

        fn generate(
            &mut self,
            request: &GenerateRequest,
        ) -> crate::engine::error::Result<Generation> {
            let Prompt::Chat(messages) = &request.prompt else {
                panic!("the pipeline sends chat prompts");
            };
            let user = &messages[1].content;
            self.prompts.push(user.clone());
            let text = if user.contains("primitive actions") {
                if user.contains("Open the fridge") {
                    r#"{"steps":[{"step":1,"primitives":[{"primitive":"move","object":"fridge"},{"primitive":"interact","object":"fridge","action":"open"},{"primitive":"take","object":"steak"}]}]}"#
                } else {
                    r#"{"steps":[{"step":1,"primitives":[{"primitive":"move","object":"fridge"},{"primitive":"take","object":"steak"}]}]}"#
                }
            } else if user.contains("could not carry it out") {
                r#"{"steps":[{"step":1,"decision":"modify","text":"Open the fridge and take the steak","objects":["fridge","steak"]}]}"#
            } else {
                r#"{"steps":[{"step":1,"decision":"keep","text":"Take the steak from the fridge","objects":["steak","fridge"]}]}"#
            };
            Ok(Generation {
                text: text.into(),
                tokens: vec![],
                stats: GenerationStats {
                    prompt_tokens: 100,
                    reused_prompt_tokens: 0,
                    generated_tokens: 10,
                    forced_tokens: 5,
                    prompt_seconds: 0.0,
                    decode_seconds: 0.0,
                    constraint_seconds: 0.0,
                    constraint_us_per_token: vec![],
                    sparse_logit_tokens: 0,
                    stop_reason: StopReason::ConstraintComplete,
                },
            })
        }
    }

    fn node(id: &str, state: Option<&str>) -> SceneNode {
        SceneNode {
            id: id.into(),
            name: id.into(),
            category: None,
            initial_state: state.map(Into::into),
            final_state: None,
        }
    }

    /// A steak in a closed fridge, to be taken out (a plan must open the fridge first).
    fn fridge_task() -> TransferTask {
        let scene = Scene {
            nodes: vec![node("fridge", Some("closed")), node("steak", Some("raw"))],
            edges: vec![crate::data::scene::Edge {
                from: "steak".into(),
                relation: crate::data::scene::Relation::In,
                to: "fridge".into(),
            }],
        };
        TransferTask {
            id: Some("steak".into()),
            source_sequence: vec!["Take the steak from the fridge".into()],
            source_scene: scene.clone(),
            target_scene: scene,
        }
    }

    #[test]
    fn a_failing_plan_is_rewritten_with_the_findings_and_the_verdict_is_on_the_final_plan() {
        let task = fridge_task();
        let mut model = Scripted { prompts: vec![] };
        let (result, calls) = transfer(
            &mut model,
            None,
            &task,
            Variant::Direct,
            &TransferOptions::default(),
        );
        let result = result.unwrap();
        assert_eq!(result.refinements.len(), 1, "one rewrite");
        let first = &result.refinements[0];
        assert!(!first.execution.executable);
        let finding = first.execution.first_failure().unwrap();
        assert_eq!(finding.at.step, 0);
        assert_eq!(finding.primitive.as_deref(), Some("take(steak)"));
        assert!(
            result.execution.executable,
            "{:?}",
            result.execution.failures().collect::<Vec<_>>()
        );
        assert_eq!(
            result.target_sequence.steps[0].text,
            "Open the fridge and take the steak"
        );
        let rounds: Vec<(Stage, usize)> = calls.iter().map(|c| (c.stage, c.round)).collect();
        assert_eq!(
            rounds,
            [
                (Stage::TargetSequence, 0),
                (Stage::Decompose, 0),
                (Stage::TargetSequence, 1),
                (Stage::Decompose, 1)
            ]
        );
        // The rewrite saw the previous S_t and the executor's finding.
        let rewrite = &model.prompts[2];
        assert!(
            rewrite.contains("1. Take the steak from the fridge [steak, fridge]"),
            "{rewrite}"
        );
        assert!(rewrite.contains(&finding.to_string()), "{rewrite}");
    }

    #[test]
    fn rounds_are_bounded() {
        let task = fridge_task();
        let options = TransferOptions {
            refinement_rounds: 0,
            ..TransferOptions::default()
        };
        let (result, calls) = transfer(
            &mut Scripted { prompts: vec![] },
            None,
            &task,
            Variant::Direct,
            &options,
        );
        let result = result.unwrap();
        assert!(result.refinements.is_empty());
        assert!(
            !result.execution.executable,
            "no rounds: the failing plan is the result"
        );
        assert_eq!(calls.len(), 2);
    }
}
