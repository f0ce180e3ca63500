//! The one boundary between the HTTP side and the model: a worker thread that owns the
//! [`Llm`], fed by a channel of jobs, sending each job's events back on its own channel.
//!
//! The HTTP side sees only [`Scheduler::submit`] (a request in, a [`JobHandle`] out) and
//! [`JobEvent`]s; how the worker decodes is this file's business alone.
//!
//! How it decodes now: the jobs waiting when the worker becomes free (up to
//! `max_sequences`) are admitted together (prompt tokenized and bounded, schema compiled, the
//! client told `Started`) and run as one batch through [`Llm::generate_batch`], one batched
//! forward pass per step; a lone job runs through [`Llm::generate_streaming`] and streams
//! token by token. A job whose client went away before its batch started is dropped; one that
//! goes away during its batch is decoded to its end (bounded by `max_tokens`) and its output
//! discarded, since `Llm` cannot stop one sequence of a running batch.
//! TODO(engine batch sessions): move to the engine's steppable session (sequences join a
//! running batch, are stepped one forward pass at a time and cancelled at once) when it is
//! on main; only this file changes.

use super::error::ApiError;
use crate::engine::error::EngineError;
use crate::engine::llm::{GenerateRequest, GenerationStats, Llm, TextGenerator};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::thread::JoinHandle;
use tokio::sync::mpsc as events;

/// What happens to a job, in order: `Started` or `Failed`; then `Text`s; then `Finished` or
/// `Failed`.
#[derive(Debug)]
pub enum JobEvent {
    /// The request was accepted by the model: its prompt fits and its schema compiled.
    Started {
        prompt_tokens: usize,
    },
    Text(String),
    Finished(GenerationStats),
    Failed(ApiError),
}

/// A submitted job: its events, and cancellation when dropped (a client that goes away).
pub struct JobHandle {
    pub events: events::UnboundedReceiver<JobEvent>,
    cancelled: Arc<AtomicBool>,
}

impl Drop for JobHandle {
    fn drop(&mut self) {
        self.cancelled.store(true, Ordering::Relaxed);
    }
}

struct Job {
    request: GenerateRequest,
    events: events::UnboundedSender<JobEvent>,
    cancelled: Arc<AtomicBool>,
}

impl Job {
    fn send(&self, event: JobEvent) {
        // A closed channel means the client is gone; the job is then only finished off.
        let _ = self.events.send(event);
    }

    fn is_cancelled(&self) -> bool {
        self.cancelled.load(Ordering::Relaxed) || self.events.is_closed()
    }
}

/// Bounds the scheduler enforces.
#[derive(Debug, Clone, Copy)]
pub struct SchedulerLimits {
    /// Sequences decoded together.
    pub max_sequences: usize,
    /// Jobs waiting for a slot; beyond this `submit` answers 429.
    pub max_queued: usize,
    /// The longest prompt accepted, in tokens.
    pub max_prompt_tokens: usize,
}

/// How many jobs are where, for `/health` and the tests that check nothing leaks.
#[derive(Default)]
struct Load {
    queued: AtomicUsize,
    running: AtomicUsize,
    completed: AtomicUsize,
    failed: AtomicUsize,
    cancelled: AtomicUsize,
    batched_steps: AtomicUsize,
}

/// A snapshot of the scheduler's counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct SchedulerStats {
    /// Jobs waiting for the model.
    pub queued: usize,
    /// Jobs the model holds (decoding, or about to).
    pub running: usize,
    pub completed: usize,
    /// Jobs refused by the model (prompt too long, bad schema) or failed while decoding.
    pub failed: usize,
    /// Jobs whose client went away before they finished.
    pub cancelled: usize,
    /// Forward passes that carried more than one sequence.
    pub batched_steps: usize,
}

/// The model worker and its queue.
pub struct Scheduler {
    model_id: String,
    context_length: usize,
    jobs: Mutex<Option<mpsc::Sender<Job>>>,
    load: Arc<Load>,
    limits: SchedulerLimits,
    worker: Mutex<Option<JoinHandle<()>>>,
}

impl Scheduler {
    /// Moves `llm` onto a worker thread of its own.
    pub fn start(llm: Llm, limits: SchedulerLimits) -> Scheduler {
        let model_id = llm.model_id().to_owned();
        let context_length = llm.info().context_length;
        let (tx, rx) = mpsc::channel();
        let load = Arc::new(Load::default());
        let worker_load = load.clone();
        let worker = std::thread::Builder::new()
            .name("serve-model".into())
            .spawn(move || {
                Worker {
                    llm,
                    limits,
                    load: worker_load,
                }
                .run(rx)
            })
            .expect("spawn the model worker thread");
        Scheduler {
            model_id,
            context_length,
            jobs: Mutex::new(Some(tx)),
            load,
            limits,
            worker: Mutex::new(Some(worker)),
        }
    }

    pub fn model_id(&self) -> &str {
        &self.model_id
    }

    pub fn context_length(&self) -> usize {
        self.context_length
    }

    /// Queues a request; 429 when the queue is full, 503 once shutting down.
    pub fn submit(&self, request: GenerateRequest) -> Result<JobHandle, ApiError> {
        let queued = self.load.queued.fetch_add(1, Ordering::SeqCst);
        if queued >= self.limits.max_queued {
            self.load.queued.fetch_sub(1, Ordering::SeqCst);
            return Err(ApiError::busy(format!(
                "{} requests are already waiting for the model; retry shortly",
                self.limits.max_queued
            )));
        }
        let (tx, rx) = events::unbounded_channel();
        let cancelled = Arc::new(AtomicBool::new(false));
        let job = Job {
            request,
            events: tx,
            cancelled: cancelled.clone(),
        };
        let sent = lock(&self.jobs)
            .as_ref()
            .is_some_and(|jobs| jobs.send(job).is_ok());
        if !sent {
            self.load.queued.fetch_sub(1, Ordering::SeqCst);
            return Err(ApiError::unavailable(
                "the server is shutting down and takes no new requests",
            ));
        }
        Ok(JobHandle {
            events: rx,
            cancelled,
        })
    }

    pub fn stats(&self) -> SchedulerStats {
        let get = |c: &AtomicUsize| c.load(Ordering::SeqCst);
        SchedulerStats {
            queued: get(&self.load.queued),
            running: get(&self.load.running),
            completed: get(&self.load.completed),
            failed: get(&self.load.failed),
            cancelled: get(&self.load.cancelled),
            batched_steps: get(&self.load.batched_steps),
        }
    }

    /// Takes no new jobs, lets the worker finish the queued ones, and waits for it.
    pub fn shutdown(&self) {
        lock(&self.jobs).take();
        if let Some(worker) = lock(&self.worker).take() {
            let _ = worker.join();
        }
    }
}

impl Drop for Scheduler {
    fn drop(&mut self) {
        self.shutdown();
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

struct Worker {
    llm: Llm,
    limits: SchedulerLimits,
    load: Arc<Load>,
}

impl Worker {
    fn run(mut self, jobs: mpsc::Receiver<Job>) {
        let load = self.load.clone();
        while let Ok(first) = jobs.recv() {
            let mut batch = vec![first];
            while batch.len() < self.limits.max_sequences {
                match jobs.try_recv() {
                    Ok(job) => batch.push(job),
                    Err(_) => break,
                }
            }
            let taken = batch.len();
            load.running.fetch_add(taken, Ordering::SeqCst);
            load.queued.fetch_sub(taken, Ordering::SeqCst);
            let admitted: Vec<Job> = batch.into_iter().filter(|j| self.admit(j)).collect();
            match admitted.len() {
                0 => {}
                1 => self.run_alone(&admitted[0]),
                _ => self.run_together(&admitted),
            }
            load.running.fetch_sub(taken, Ordering::SeqCst);
        }
    }

    /// Checks a job before it joins a batch, so that one bad request cannot fail the others.
    fn admit(&self, job: &Job) -> bool {
        if job.is_cancelled() {
            self.load.cancelled.fetch_add(1, Ordering::SeqCst);
            return false;
        }
        let tokens = match self.llm.prompt_tokens(&job.request.prompt) {
            Ok(tokens) => tokens.len(),
            Err(e) => {
                self.fail(job, request_error(e));
                return false;
            }
        };
        let limit = self
            .limits
            .max_prompt_tokens
            .min(self.llm.info().context_length.saturating_sub(1));
        if tokens == 0 || tokens > limit {
            self.fail(
                job,
                ApiError::invalid(
                    format!(
                        "the prompt has {tokens} tokens; this server takes 1 to {limit} \
                         (the model's context window is {})",
                        self.llm.info().context_length
                    ),
                    Some("messages"),
                )
                .with_code("context_length_exceeded"),
            );
            return false;
        }
        if let Some(schema) = &job.request.options.json_schema {
            let info = self.llm.info();
            if let Err(e) = crate::engine::json::compile_json_schema(
                schema,
                self.llm.tokenizer(),
                self.llm.stop_tokens(),
                info.vocab_size,
            ) {
                self.fail(job, request_error(e));
                return false;
            }
        }
        job.send(JobEvent::Started {
            prompt_tokens: tokens,
        });
        true
    }

    fn fail(&self, job: &Job, error: ApiError) {
        self.load.failed.fetch_add(1, Ordering::SeqCst);
        job.send(JobEvent::Failed(error));
    }

    fn finish(&self, job: &Job, stats: GenerationStats) {
        let counter = if job.is_cancelled() {
            &self.load.cancelled
        } else {
            &self.load.completed
        };
        counter.fetch_add(1, Ordering::SeqCst);
        job.send(JobEvent::Finished(stats));
    }

    fn run_alone(&mut self, job: &Job) {
        let result = self.llm.generate_streaming(&job.request, &mut |text| {
            job.send(JobEvent::Text(text.to_owned()))
        });
        match result {
            Ok(generation) => self.finish(job, generation.stats),
            Err(e) => self.fail(job, ApiError::internal(e.to_string())),
        }
    }

    fn run_together(&mut self, jobs: &[Job]) {
        let requests: Vec<GenerateRequest> = jobs.iter().map(|j| j.request.clone()).collect();
        self.load.batched_steps.fetch_add(1, Ordering::SeqCst);
        match self.llm.generate_batch(&requests) {
            Ok(generations) => {
                for (job, generation) in jobs.iter().zip(generations) {
                    if !generation.text.is_empty() {
                        job.send(JobEvent::Text(generation.text));
                    }
                    self.finish(job, generation.stats);
                }
            }
            Err(e) => {
                for job in jobs {
                    self.fail(job, ApiError::internal(e.to_string()));
                }
            }
        }
    }
}

/// An engine error caused by the request (400) or by the server (500).
fn request_error(e: EngineError) -> ApiError {
    match e {
        EngineError::JsonSchema(_) => {
            ApiError::invalid(e.to_string(), Some("response_format.json_schema.schema"))
        }
        EngineError::ChatTemplate(_) | EngineError::Tokenizer(_) => {
            ApiError::invalid(e.to_string(), Some("messages"))
        }
        EngineError::Options(_) => ApiError::invalid(e.to_string(), None),
        EngineError::ContextOverflow { .. } => {
            ApiError::invalid(e.to_string(), Some("messages")).with_code("context_length_exceeded")
        }
        other => ApiError::internal(other.to_string()),
    }
}
