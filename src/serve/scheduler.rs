//! The one boundary between the HTTP side and the model: a worker thread that owns the
//! [`Llm`], fed by a channel of jobs, sending each job's events back on its own channel.
//!
//! The HTTP side sees only [`Scheduler::submit`] (a request in, a [`JobHandle`] out) and
//! [`JobEvent`]s; how the worker decodes is this file's business alone.
//!
//! How it decodes: one [`crate::engine::batch::Session`] for the server's life. A job joins
//! it as soon as a slot is free (up to `max_sequences` live sequences; prompt tokenized and
//! bounded, schema compiled, the client told `Started`), even while others are decoding; each
//! step is one forward pass over every live sequence and streams each one's text as it comes.
//! A job whose client went away is cancelled before the next step, which frees its slot and
//! returns its KV cache to the prefix cache.

use super::error::ApiError;
use crate::engine::batch::{Event, SeqId, Session};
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
    /// Continuous batching: jobs join the running session whenever a slot is free, every step
    /// is one forward pass over all live sequences, and a job whose client went away is
    /// cancelled before the next step. Returns once the queue is closed and drained.
    fn run(mut self, jobs: mpsc::Receiver<Job>) {
        let load = self.load.clone();
        let limits = self.limits;
        let mut session = self.llm.session();
        let mut live: Vec<(SeqId, Job)> = Vec::new();
        let mut closed = false;
        loop {
            while !closed && live.len() < limits.max_sequences {
                let job = if live.is_empty() {
                    match jobs.recv() {
                        Ok(job) => job,
                        Err(_) => return,
                    }
                } else {
                    match jobs.try_recv() {
                        Ok(job) => job,
                        Err(mpsc::TryRecvError::Empty) => break,
                        Err(mpsc::TryRecvError::Disconnected) => {
                            closed = true;
                            break;
                        }
                    }
                };
                load.queued.fetch_sub(1, Ordering::SeqCst);
                load.running.fetch_add(1, Ordering::SeqCst);
                match admit(&mut session, &job, &limits) {
                    Ok(id) => live.push((id, job)),
                    Err(Refusal::Cancelled) => retire(&load, &load.cancelled),
                    Err(Refusal::Invalid(error)) => {
                        job.send(JobEvent::Failed(error));
                        retire(&load, &load.failed);
                    }
                }
            }
            live.retain(|(id, job)| {
                if job.is_cancelled() {
                    session.cancel(*id);
                    retire(&load, &load.cancelled);
                    false
                } else {
                    true
                }
            });
            if live.is_empty() {
                if closed {
                    return;
                }
                continue;
            }
            if live.len() > 1 {
                load.batched_steps.fetch_add(1, Ordering::SeqCst);
            }
            let events = match session.step() {
                Ok(events) => events,
                Err(e) => {
                    // The forward pass itself failed: nothing in this batch can go on.
                    for (id, job) in live.drain(..) {
                        session.cancel(id);
                        job.send(JobEvent::Failed(ApiError::internal(e.to_string())));
                        retire(&load, &load.failed);
                    }
                    continue;
                }
            };
            for event in events {
                match event {
                    Event::Text { id, text } => {
                        if let Some((_, job)) = live.iter().find(|(i, _)| *i == id) {
                            job.send(JobEvent::Text(text));
                        }
                    }
                    Event::Finished { id, generation } => {
                        if let Some(at) = live.iter().position(|(i, _)| *i == id) {
                            let (_, job) = live.remove(at);
                            let counter = if job.is_cancelled() {
                                &load.cancelled
                            } else {
                                &load.completed
                            };
                            job.send(JobEvent::Finished(generation.stats));
                            retire(&load, counter);
                        }
                    }
                    Event::Failed { id, error } => {
                        if let Some(at) = live.iter().position(|(i, _)| *i == id) {
                            let (_, job) = live.remove(at);
                            job.send(JobEvent::Failed(request_error(error)));
                            retire(&load, &load.failed);
                        }
                    }
                }
            }
        }
    }
}

/// Why a job did not join the session.
enum Refusal {
    /// Its client went away while it waited.
    Cancelled,
    /// The request cannot run: its prompt does not fit or its schema does not compile.
    Invalid(ApiError),
}

/// Checks a job and adds it to the session, so that one bad request cannot fail the others;
/// the client is told `Started` with the prompt's size.
fn admit(session: &mut Session<'_>, job: &Job, limits: &SchedulerLimits) -> Result<SeqId, Refusal> {
    if job.is_cancelled() {
        return Err(Refusal::Cancelled);
    }
    let llm = session.llm();
    let tokens = llm
        .prompt_tokens(&job.request.prompt)
        .map_err(|e| Refusal::Invalid(request_error(e)))?
        .len();
    let context_length = llm.info().context_length;
    let limit = limits
        .max_prompt_tokens
        .min(context_length.saturating_sub(1));
    if tokens == 0 || tokens > limit {
        return Err(Refusal::Invalid(
            ApiError::invalid(
                format!(
                    "the prompt has {tokens} tokens; this server takes 1 to {limit} \
                     (the model's context window is {context_length})"
                ),
                Some("messages"),
            )
            .with_code("context_length_exceeded"),
        ));
    }
    let id = session
        .add(&job.request)
        .map_err(|e| Refusal::Invalid(request_error(e)))?;
    job.send(JobEvent::Started {
        prompt_tokens: tokens,
    });
    Ok(id)
}

/// A job leaves the model: it is no longer running, and `outcome` counts it.
fn retire(load: &Load, outcome: &AtomicUsize) {
    outcome.fetch_add(1, Ordering::SeqCst);
    load.running.fetch_sub(1, Ordering::SeqCst);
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
