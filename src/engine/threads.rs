//! The persistent thread team that runs a forward pass.
//!
//! A decode step of a small model is a few hundred short matrix products, each followed by a
//! dependency on all of its output. Handing each product to a work-stealing pool costs a
//! fork-join (and, when the workers have gone to sleep, a futex wake-up) per product. Instead
//! the whole pass runs on a fixed team: the calling thread is member 0, `threads - 1` workers
//! are started once, and every member executes the same pass (SPMD, as ggml's thread pool
//! does), taking chunks of each operation from a shared counter and meeting at a spinning
//! barrier before the next operation. One pass is one hand-off.
//!
//! Workers spin briefly between passes (a decode loop starts the next pass within
//! microseconds) and then sleep on a condition variable, so an idle engine costs no CPU.
//!
//! Only one pass runs on a team at a time; a second caller waits for the first. The team is
//! process-wide ([`team`]) and sized by [`set_threads`] (the engine's `configure_threads`).

use std::cell::Cell;
use std::cell::UnsafeCell;
use std::ops::Range;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex, OnceLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How long an idle worker spins for the next pass before it sleeps.
const IDLE_SPIN: Duration = Duration::from_micros(300);
/// How long a member spins at a barrier before it starts yielding its core (which matters only
/// when the machine has fewer free cores than the team has members).
const BARRIER_SPIN: Duration = Duration::from_micros(100);

type Job = dyn Fn(&Member<'_>) + Sync;

#[repr(align(128))]
struct Padded<T>(T);

struct Shared {
    threads: usize,

    /// The current job, valid while a pass runs. Written by [`Team::run`] before it publishes
    /// a new epoch (release) and read by workers after they observe it (acquire).
    job: UnsafeCell<Option<&'static Job>>,
    /// Incremented when a pass starts; workers run each epoch once.
    epoch: Padded<AtomicU64>,
    /// Workers that finished the current pass.
    done: Padded<AtomicUsize>,
    /// Barrier arrivals and generation.
    arrived: Padded<AtomicUsize>,
    generation: Padded<AtomicUsize>,
    /// Chunk counters of the two most recent operations (see [`Member::for_chunks`]).
    counters: [Padded<AtomicUsize>; 2],
    /// Set when a member panicked: the others stop waiting for it.
    poisoned: AtomicBool,
    shutdown: AtomicBool,
    sleep_lock: Mutex<()>,
    wake: Condvar,
}

// SAFETY: `job` is the only non-Sync field; see its documentation.
unsafe impl Sync for Shared {}

/// A fixed team of threads running one pass at a time.
pub struct Team {
    shared: Arc<Shared>,
    workers: Vec<JoinHandle<()>>,
    running: Mutex<()>,
}

/// One member's view of a running pass.
pub struct Member<'t> {
    shared: &'t Shared,
    id: usize,
    /// Number of [`Member::for_chunks`] operations this member has done in this pass.
    ops: Cell<usize>,
}

impl Team {
    /// A team of `threads` members (the caller of [`Team::run`] plus `threads - 1` workers).
    pub fn new(threads: usize) -> Team {
        let threads = threads.max(1);
        let shared = Arc::new(Shared {
            threads,
            job: UnsafeCell::new(None),
            epoch: Padded(AtomicU64::new(0)),
            done: Padded(AtomicUsize::new(0)),
            arrived: Padded(AtomicUsize::new(0)),
            generation: Padded(AtomicUsize::new(0)),
            counters: [Padded(AtomicUsize::new(0)), Padded(AtomicUsize::new(0))],
            poisoned: AtomicBool::new(false),
            shutdown: AtomicBool::new(false),
            sleep_lock: Mutex::new(()),
            wake: Condvar::new(),
        });
        let workers = (1..threads)
            .map(|id| {
                let shared = shared.clone();
                std::thread::Builder::new()
                    .name(format!("retask-team-{id}"))
                    .spawn(move || worker(&shared, id))
                    .expect("cannot start a thread for the engine's thread team")
            })
            .collect();
        Team {
            shared,
            workers,
            running: Mutex::new(()),
        }
    }

    pub fn threads(&self) -> usize {
        self.shared.threads
    }

    /// Runs `job` on every member (the calling thread is member 0) and returns when all are
    /// done. A panic in any member is re-raised here after the others have stopped.
    pub fn run(&self, job: &(dyn Fn(&Member<'_>) + Sync)) {
        let _one_at_a_time = self.running.lock().unwrap_or_else(|e| e.into_inner());
        let shared = &*self.shared;
        shared.poisoned.store(false, Ordering::Relaxed);
        shared.counters[0].0.store(0, Ordering::Relaxed);
        shared.counters[1].0.store(0, Ordering::Relaxed);
        shared.arrived.0.store(0, Ordering::Relaxed);
        if shared.threads > 1 {
            // SAFETY: workers only use the job between observing the epoch increment below and
            // their `done` increment, and this function does not return (so `job` outlives
            // every use) until all workers have incremented `done`. No worker reads the cell
            // now: all finished the previous pass.
            unsafe {
                *shared.job.get() = Some(std::mem::transmute::<
                    &(dyn Fn(&Member<'_>) + Sync),
                    &'static Job,
                >(job));
            }
            shared.done.0.store(0, Ordering::Relaxed);
            shared.epoch.0.fetch_add(1, Ordering::Release);
            {
                // Wake sleepers; taking the lock orders this with a worker about to sleep.
                let _g = shared.sleep_lock.lock().unwrap_or_else(|e| e.into_inner());
                shared.wake.notify_all();
            }
        }
        let me = Member {
            shared,
            id: 0,
            ops: Cell::new(0),
        };
        let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| job(&me)));
        if result.is_err() {
            shared.poisoned.store(true, Ordering::Release);
        }
        if shared.threads > 1 {
            let mut spins = 0u32;
            while shared.done.0.load(Ordering::Acquire) < shared.threads - 1 {
                spins = spins.wrapping_add(1);
                if spins.is_multiple_of(1024) {
                    std::thread::yield_now();
                } else {
                    std::hint::spin_loop();
                }
            }
            // SAFETY: every worker is done with the job.
            unsafe { *shared.job.get() = None };
        }
        if let Err(panic) = result {
            std::panic::resume_unwind(panic);
        }
        if shared.poisoned.load(Ordering::Acquire) {
            panic!("a thread of the engine's team panicked during a forward pass");
        }
    }
}

impl Drop for Team {
    fn drop(&mut self) {
        self.shared.shutdown.store(true, Ordering::Release);
        {
            let _g = self
                .shared
                .sleep_lock
                .lock()
                .unwrap_or_else(|e| e.into_inner());
            self.shared.wake.notify_all();
        }
        for w in self.workers.drain(..) {
            let _ = w.join();
        }
    }
}

fn worker(shared: &Shared, id: usize) {
    let mut seen = 0u64;
    loop {
        // Wait for a new epoch: spin first, then sleep.
        let started = Instant::now();
        let mut spins = 0u32;
        loop {
            if shared.shutdown.load(Ordering::Acquire) {
                return;
            }
            if shared.epoch.0.load(Ordering::Acquire) != seen {
                break;
            }
            spins = spins.wrapping_add(1);
            if spins.is_multiple_of(256) && started.elapsed() > IDLE_SPIN {
                let guard = shared.sleep_lock.lock().unwrap_or_else(|e| e.into_inner());
                if shared.epoch.0.load(Ordering::Acquire) == seen
                    && !shared.shutdown.load(Ordering::Acquire)
                {
                    // A spurious or timed wake-up just goes round the loop again.
                    let _unused = shared
                        .wake
                        .wait_timeout(guard, Duration::from_millis(100))
                        .unwrap_or_else(|e| e.into_inner());
                }
            } else {
                std::hint::spin_loop();
            }
        }
        seen = shared.epoch.0.load(Ordering::Acquire);
        // SAFETY: see Team::run: written before the epoch was published, valid until `done`
        // reaches threads - 1.
        if let Some(job) = unsafe { *shared.job.get() } {
            let me = Member {
                shared,
                id,
                ops: Cell::new(0),
            };
            if std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| job(&me))).is_err() {
                shared.poisoned.store(true, Ordering::Release);
            }
        }
        shared.done.0.fetch_add(1, Ordering::Release);
    }
}

impl Member<'_> {
    /// This member's index, `0..threads()`.
    pub fn id(&self) -> usize {
        self.id
    }

    pub fn threads(&self) -> usize {
        self.shared.threads
    }

    /// Waits until every member has arrived.
    pub fn barrier(&self) {
        self.barrier_then(|| {});
    }

    /// A barrier whose last arriving member runs `last` before releasing the others.
    fn barrier_then(&self, last: impl FnOnce()) {
        let s = self.shared;
        if s.threads == 1 {
            last();
            return;
        }
        let generation = s.generation.0.load(Ordering::Acquire);
        if s.arrived.0.fetch_add(1, Ordering::AcqRel) + 1 == s.threads {
            last();
            s.arrived.0.store(0, Ordering::Relaxed);
            s.generation.0.fetch_add(1, Ordering::Release);
            return;
        }
        let started = Instant::now();
        let mut spins = 0u32;
        while s.generation.0.load(Ordering::Acquire) == generation {
            if s.poisoned.load(Ordering::Relaxed) {
                panic!("another member of the team panicked");
            }
            spins = spins.wrapping_add(1);
            if spins.is_multiple_of(64) && started.elapsed() > BARRIER_SPIN {
                std::thread::yield_now();
            } else {
                std::hint::spin_loop();
            }
        }
    }

    /// Splits `0..n` into chunks of `chunk` items, lets the members take chunks from a shared
    /// counter (so a member slowed down by another process on its core takes fewer) and calls
    /// `f` with each chunk this member took. Ends with a barrier: when it returns, every chunk
    /// has been processed by someone.
    pub fn for_chunks(&self, n: usize, chunk: usize, mut f: impl FnMut(Range<usize>)) {
        let chunk = chunk.max(1);
        let op = self.ops.get();
        self.ops.set(op + 1);
        let counter = &self.shared.counters[op & 1].0;
        let chunks = n.div_ceil(chunk);
        if self.shared.threads == 1 {
            for c in 0..chunks {
                f(c * chunk..((c + 1) * chunk).min(n));
            }
            return;
        }
        loop {
            let c = counter.fetch_add(1, Ordering::Relaxed);
            if c >= chunks {
                break;
            }
            f(c * chunk..((c + 1) * chunk).min(n));
        }
        // The counter of the next operation was last used by the one before this: nobody
        // touches it until everyone has passed this barrier, so the last arrival resets it.
        let next = &self.shared.counters[(op + 1) & 1].0;
        self.barrier_then(|| next.store(0, Ordering::Relaxed));
    }

    /// `for_chunks` with a chunk size that gives each member about `per_member` chunks.
    pub fn for_each_split(
        &self,
        n: usize,
        align: usize,
        per_member: usize,
        f: impl FnMut(Range<usize>),
    ) {
        let align = align.max(1);
        let units = n.div_ceil(align);
        let per = units.div_ceil(self.threads() * per_member.max(1)).max(1);
        // Work in units of `align` items, then map back to items.
        let mut f = f;
        self.for_chunks(units, per, |r| {
            f(r.start * align..(r.end * align).min(n));
        });
    }
}

static TEAM: OnceLock<Mutex<Option<Arc<Team>>>> = OnceLock::new();
static WANTED: AtomicUsize = AtomicUsize::new(0);

/// Sets the size of the process-wide team; takes effect for passes started afterwards.
pub fn set_threads(threads: usize) {
    WANTED.store(threads.max(1), Ordering::Relaxed);
    let slot = TEAM.get_or_init(|| Mutex::new(None));
    let mut slot = slot.lock().unwrap_or_else(|e| e.into_inner());
    if slot.as_ref().is_some_and(|t| t.threads() != threads.max(1)) {
        *slot = None;
    }
}

/// The number of threads passes run on.
pub fn threads() -> usize {
    match WANTED.load(Ordering::Relaxed) {
        0 => std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1),
        n => n,
    }
}

/// The process-wide team (started on first use with [`threads`] members).
pub fn team() -> Arc<Team> {
    let slot = TEAM.get_or_init(|| Mutex::new(None));
    let mut slot = slot.lock().unwrap_or_else(|e| e.into_inner());
    slot.get_or_insert_with(|| Arc::new(Team::new(threads())))
        .clone()
}

/// A growable buffer that a thread team writes in disjoint parts (see
/// this module): resized only through `&mut`, accessed through `&` with
/// `unsafe` range accessors whose callers guarantee the ranges do not overlap in time.
pub struct Buf<T> {
    v: Vec<T>,
    /// `v`'s buffer, taken through `&mut` so that writes through it are allowed.
    ptr: *mut T,
}

// SAFETY: accesses through `&` are `unsafe` and callers guarantee disjointness.
unsafe impl<T: Send> Sync for Buf<T> {}
unsafe impl<T: Send> Send for Buf<T> {}

impl<T> Default for Buf<T> {
    fn default() -> Self {
        let mut v = Vec::new();
        let ptr = v.as_mut_ptr();
        Buf { v, ptr }
    }
}

impl<T: Default + Clone> Buf<T> {
    /// Grows (never shrinks) the buffer to at least `n` elements.
    pub fn resize(&mut self, n: usize) {
        if self.v.len() < n {
            self.v.resize(n, T::default());
            self.ptr = self.v.as_mut_ptr();
        }
    }
}

impl<T> Buf<T> {
    pub fn len(&self) -> usize {
        self.v.len()
    }

    pub fn is_empty(&self) -> bool {
        self.v.is_empty()
    }

    pub fn as_mut_slice(&mut self) -> &mut [T] {
        &mut self.v
    }

    pub fn as_slice(&mut self) -> &[T] {
        &self.v
    }

    /// # Safety
    /// No other thread accesses `range` during the borrow.
    #[allow(clippy::mut_from_ref)]
    pub unsafe fn slice_mut(&self, range: std::ops::Range<usize>) -> &mut [T] {
        assert!(range.start <= range.end && range.end <= self.v.len());
        std::slice::from_raw_parts_mut(self.ptr.add(range.start), range.end - range.start)
    }

    /// # Safety
    /// No other thread writes `range` during the borrow.
    pub unsafe fn slice(&self, range: std::ops::Range<usize>) -> &[T] {
        assert!(range.start <= range.end && range.end <= self.v.len());
        std::slice::from_raw_parts(self.ptr.add(range.start), range.end - range.start)
    }

    /// # Safety
    /// As for [`Self::slice_mut`], for every element written through the pointer, which
    /// stays valid until the next `resize`.
    pub unsafe fn ptr(&self) -> *mut T {
        self.ptr
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_chunk_runs_once_and_barriers_order_the_operations() {
        for threads in [1, 2, 3] {
            let team = Team::new(threads);
            let n = 1000;
            let mut shared = Buf::<u32>::default();
            shared.resize(n);
            for _pass in 0..50 {
                team.run(&|m| {
                    for step in 0..5u32 {
                        m.for_chunks(n, 7, |r| {
                            // SAFETY: chunks are disjoint.
                            let s = unsafe { shared.slice_mut(r) };
                            for v in s {
                                // Every element must have seen the previous operation.
                                assert_eq!(*v % 5, step);
                                *v += 1;
                            }
                        });
                    }
                });
            }
            assert!(
                shared.as_slice().iter().all(|&v| v == 250),
                "{threads} threads"
            );
        }
    }

    #[test]
    fn a_panicking_member_is_reported_not_hung() {
        let team = Team::new(2);
        let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            team.run(&|m| {
                if m.id() == 1 {
                    panic!("boom");
                }
                m.barrier();
            })
        }));
        assert!(result.is_err());
        // The team still works afterwards.
        let count = AtomicUsize::new(0);
        team.run(&|m| {
            m.for_chunks(10, 1, |_| {
                count.fetch_add(1, Ordering::Relaxed);
            })
        });
        assert_eq!(count.load(Ordering::Relaxed), 10);
    }
}
