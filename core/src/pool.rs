//! The persistent workers of a [`crate::Simulation`] (design.md §5.1):
//! started once, parked between the phases of a step, joined on drop.
//!
//! Spawning scoped threads twice per step cost a fixed ≈100 µs a step and
//! allocated; waking parked workers costs a few µs and allocates nothing.
//! A phase's work is cut into more pieces than threads ([`Pool::claim`]):
//! thread `r` works through run `r` of them, so on an even machine each
//! run's data stays in one core's cache from phase to phase and step to
//! step, then claims the pieces the others have not begun, so a thread
//! slowed holds up the phase by the piece it holds, not by its run, and
//! one not scheduled yet not at all: the caller, once it has claimed the
//! last piece, closes the phase to workers that have not entered it
//! (rayon's pool would move every piece between threads, and its
//! broadcast allocates per call). Which thread computes a piece changes no
//! bit: a piece's work is the same serial code on the same data.

use std::any::Any;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;

/// How many times a worker polls for the next phase before it parks (and
/// the caller for the workers' end before it waits): a few µs, which
/// catches the next phase of a busy step without a futex wake-up. Longer
/// spins (4096) cost ≈0.5 ms a step on a loaded machine, where the spinner
/// holds the core that the thread it waits for needs (BENCHMARKS.md).
const SPIN: u32 = 256;

/// The name of the worker threads (seen in `/proc/self/task/*/comm`).
pub const WORKER_NAME: &str = "visync-worker";

/// A phase's work as the workers see it: `f(r)` for worker `r`. The
/// lifetime is erased; [`Pool::phase`] keeps the closure alive until
/// every worker that runs it is done with it.
#[derive(Clone, Copy)]
struct Job {
    f: *const (dyn Fn(usize) + Sync),
    /// A worker runs `f` only if it enters the phase's gate before the
    /// caller closes it (see [`Pool::claim`]); otherwise every worker runs it.
    gated: bool,
}

// SAFETY: the pointee is `Sync` and outlives every use (see `phase`).
unsafe impl Send for Job {}

/// In [`Shared::gate`]: the caller has closed the phase.
const CLOSED: u64 = 1 << 31;

struct State {
    /// Bumped for each phase; a worker runs each generation once.
    generation: u64,
    job: Option<Job>,
    /// Workers parked on `wake`.
    sleepers: usize,
    /// The caller is parked on `done`.
    caller_waiting: bool,
    /// The first panic of a worker in this phase.
    panic: Option<Box<dyn Any + Send>>,
    shutdown: bool,
    /// Workers running their loop ([`Pool::new`] waits for all).
    started: usize,
}

struct Shared {
    state: Mutex<State>,
    wake: Condvar,
    done: Condvar,
    /// `state.generation`, for polling without the lock.
    generation: AtomicU64,
    /// The current phase's entries: its generation's low 32 bits, above
    /// [`CLOSED`], above the count of workers that entered it.
    gate: AtomicU64,
    /// Workers done with the current phase.
    left: AtomicUsize,
    /// Threads started (for the end of a phase every worker runs).
    workers: AtomicUsize,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        // Nothing runs user code under this lock: a poisoned one is intact.
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

/// `workers` parked threads; with the calling thread, `workers + 1` runs
/// of a phase at once.
pub struct Pool {
    shared: Arc<Shared>,
    handles: Vec<JoinHandle<()>>,
}

impl std::fmt::Debug for Pool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pool")
            .field("workers", &self.handles.len())
            .finish()
    }
}

impl Pool {
    /// Start up to `workers` threads. A thread the system refuses is not an
    /// error: its runs are claimed by the other threads ([`Pool::claim`]),
    /// same bits.
    pub fn new(workers: usize) -> Pool {
        let shared = Arc::new(Shared {
            state: Mutex::new(State {
                generation: 0,
                job: None,
                sleepers: 0,
                caller_waiting: false,
                panic: None,
                shutdown: false,
                started: 0,
            }),
            wake: Condvar::new(),
            done: Condvar::new(),
            generation: AtomicU64::new(0),
            gate: AtomicU64::new(0),
            left: AtomicUsize::new(0),
            workers: AtomicUsize::new(0),
        });
        let mut handles = Vec::with_capacity(workers);
        for r in 1..=workers {
            let s = Arc::clone(&shared);
            match std::thread::Builder::new()
                .name(WORKER_NAME.into())
                .spawn(move || work(&s, r))
            {
                Ok(h) => handles.push(h),
                Err(_) => break,
            }
        }
        // Before any phase (each worker reads it after seeing one).
        shared.workers.store(handles.len(), Ordering::Release);
        // Every thread past its start (which allocates, in the thread):
        // the first claimed phase need not wait for a worker, so it would
        // not wait for that either, and a step would seem to allocate.
        let mut st = shared.lock();
        while st.started < handles.len() {
            st = shared.done.wait(st).unwrap_or_else(PoisonError::into_inner);
        }
        drop(st);
        Pool { shared, handles }
    }

    /// Threads running (the calling thread not counted).
    pub fn workers(&self) -> usize {
        self.handles.len()
    }

    /// `f(0)` on the calling thread and `f(r)` on worker `r` for
    /// `r = 1..=workers()`, all at once; returns when all are done. A panic
    /// of any of them is passed on here (the caller's first), after all
    /// have finished.
    pub fn broadcast(&self, f: &(dyn Fn(usize) + Sync)) {
        self.phase(f, false);
    }

    /// [`Self::broadcast`], or (`gated`) `f(0)` and `f(r)` on the workers
    /// that come to the phase before `f(0)` returns: the caller waits for
    /// those only, not for a worker that is not scheduled yet.
    fn phase(&self, f: &(dyn Fn(usize) + Sync), gated: bool) {
        let n = self.handles.len();
        if n == 0 {
            return f(0);
        }
        let s = &*self.shared;
        // SAFETY: erases the lifetime of `f` only. Workers dereference the
        // pointer between entering this phase (every worker, or one that
        // passed the open gate) and counting themselves in `left`; this
        // function returns (or unwinds) only once `left` counts every
        // worker that entered, after closing the gate, so `f` outlives
        // every use.
        let f_ptr = unsafe {
            std::mem::transmute::<*const (dyn Fn(usize) + Sync + '_), *const (dyn Fn(usize) + Sync)>(
                f,
            )
        };
        {
            let mut st = s.lock();
            st.job = Some(Job { f: f_ptr, gated });
            st.panic = None;
            st.generation += 1;
            // Every worker of the last phase has left it: no one else
            // writes these until the generation below is published.
            s.left.store(0, Ordering::Relaxed);
            s.gate.store(tag(st.generation), Ordering::Relaxed);
            s.generation.store(st.generation, Ordering::Release);
            if st.sleepers > 0 {
                s.wake.notify_all();
            }
        }
        let own = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| f(0)));
        // The workers to wait for: every one, or those that entered.
        let want = if gated {
            (s.gate.fetch_or(CLOSED, Ordering::SeqCst) & (CLOSED - 1)) as usize
        } else {
            n
        };
        let mut spins = 0;
        while s.left.load(Ordering::SeqCst) != want && spins < SPIN {
            std::hint::spin_loop();
            spins += 1;
        }
        let panic = {
            let mut st = s.lock();
            while s.left.load(Ordering::SeqCst) != want {
                st.caller_waiting = true;
                st = s.done.wait(st).unwrap_or_else(PoisonError::into_inner);
            }
            st.caller_waiting = false;
            st.job = None;
            st.panic.take()
        };
        if let Err(p) = own {
            std::panic::resume_unwind(p);
        }
        if let Some(p) = panic {
            // A worker's panic is a bug of the core: pass it on.
            std::panic::resume_unwind(p);
        }
    }

    /// `f(r, item)` for every `Some` item, each once, on the calling
    /// thread (`r = 0`) and the workers (`r = 1..=workers()`) at once; the
    /// results at the items' places. The items (up to the last `Some`) are
    /// cut into `runs` runs of equal counts: thread `r` takes run `r` item
    /// by item, then claims what is left of the others' runs (`r + 1`,
    /// `r + 2`, … wrapping), one item at a time from a shared counter per
    /// run. A thread slowed for a while (its core shared with another
    /// process) thus holds up the phase by the item it holds, not by its
    /// whole run, and a worker that comes to the phase after the calling
    /// thread has claimed the last item not at all (it skips the phase),
    /// while on an even machine each thread keeps to its own run (its data
    /// stays in its core's cache). Each item's result is what `f` computes
    /// of it alone, whichever thread runs it (`r` only picks that thread's
    /// scratch).
    pub fn claim<T: Send, R: Send, const N: usize>(
        &self,
        runs: usize,
        items: [Option<T>; N],
        f: impl Fn(usize, T) -> R + Sync,
    ) -> [Option<R>; N] {
        let last = items.iter().rposition(Option::is_some).map_or(0, |i| i + 1);
        let runs = runs.clamp(1, last.max(1));
        let bound = |q: usize| last * q / runs;
        // `next[q]`: run q's next unclaimed item (past its end: none left).
        let next: [AtomicUsize; N] = std::array::from_fn(|q| AtomicUsize::new(bound(q.min(runs))));
        let slots: [Mutex<(Option<T>, Option<R>)>; N] = items.map(|t| Mutex::new((t, None)));
        let lock = |i: usize| slots[i].lock().unwrap_or_else(PoisonError::into_inner);
        // Claim and run one item of run `q` on thread `r`; false once
        // the run has none left. The counter makes each index one
        // thread's (the slot's lock only hands the item over).
        let take = |q: usize, r: usize| {
            let i = next[q].fetch_add(1, Ordering::Relaxed);
            if i >= bound(q + 1) {
                return false;
            }
            let item = lock(i).0.take();
            if let Some(t) = item {
                let out = f(r, t);
                lock(i).1 = Some(out);
            }
            true
        };
        // Gated: once the caller has claimed the last item, a worker that
        // has not come yet would find nothing, and is not waited for.
        let work = |r: usize| {
            for d in 0..runs {
                let q = (r + d) % runs;
                while take(q, r) {}
            }
        };
        self.phase(&work, true);
        slots.map(|m| m.into_inner().unwrap_or_else(PoisonError::into_inner).1)
    }
}

/// Worker `r`: run each phase's `f(r)` until the pool is dropped.
fn work(s: &Shared, r: usize) {
    s.lock().started += 1;
    s.done.notify_all();
    let mut seen = 0;
    loop {
        let mut spins = 0;
        while s.generation.load(Ordering::Acquire) == seen && spins < SPIN {
            std::hint::spin_loop();
            spins += 1;
        }
        let job = {
            let mut st = s.lock();
            loop {
                if st.shutdown {
                    return;
                }
                if st.generation != seen {
                    break;
                }
                st.sleepers += 1;
                st = s.wake.wait(st).unwrap_or_else(PoisonError::into_inner);
                st.sleepers -= 1;
            }
            seen = st.generation;
            st.job
        };
        let Some(Job { f, gated }) = job else {
            continue; // a gated phase over before this worker came
        };
        if gated && !enter(s, seen) {
            continue;
        }
        // SAFETY: `phase` keeps `*f` alive until `left` counts this
        // worker, which it does below.
        let f = unsafe { &*f };
        if let Err(p) = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| f(r))) {
            s.lock().panic.get_or_insert(p);
        }
        let left = s.left.fetch_add(1, Ordering::SeqCst) + 1;
        // The last the caller waits for? (SeqCst: either the caller's
        // count of `left` after closing sees this worker, or this worker
        // sees the gate closed.)
        let last = if gated {
            let g = s.gate.load(Ordering::SeqCst);
            g & CLOSED != 0 && (g & (CLOSED - 1)) as usize == left
        } else {
            left == s.workers.load(Ordering::Acquire)
        };
        if last {
            let st = s.lock();
            if st.caller_waiting {
                s.done.notify_one();
            }
        }
    }
}

/// A phase's generation as the gate holds it, the gate open and empty.
fn tag(generation: u64) -> u64 {
    (generation & 0xffff_ffff) << 32
}

/// Enter the gated phase `generation` unless the caller has closed it (or
/// it is over): whether this worker may run its job.
fn enter(s: &Shared, generation: u64) -> bool {
    let mut g = s.gate.load(Ordering::SeqCst);
    loop {
        if g & !(CLOSED | (CLOSED - 1)) != tag(generation) || g & CLOSED != 0 {
            return false;
        }
        match s
            .gate
            .compare_exchange_weak(g, g + 1, Ordering::SeqCst, Ordering::SeqCst)
        {
            Ok(_) => return true,
            Err(now) => g = now,
        }
    }
}

impl Drop for Pool {
    /// Stop and join every worker: a dropped simulation leaves no thread.
    fn drop(&mut self) {
        self.shared.lock().shutdown = true;
        self.shared.wake.notify_all();
        for h in self.handles.drain(..) {
            // Workers catch the jobs' panics: a join error cannot carry one.
            let _ = h.join();
        }
    }
}

/// A simulation's pool, started on the first step that splits its work
/// (never for one thread: an FMU instance or an agent's body starts none).
/// A clone starts its own (a pool's threads belong to one owner).
#[derive(Debug, Default)]
pub(crate) struct Workers(Option<(usize, Pool)>);

impl Clone for Workers {
    fn clone(&self) -> Self {
        Workers(None)
    }
}

impl Workers {
    /// The pool for `runs` runs at once (`runs - 1` workers).
    pub(crate) fn get(&mut self, runs: usize) -> &Pool {
        let want = runs.saturating_sub(1);
        if self.0.as_ref().is_some_and(|(w, _)| *w != want) {
            self.0 = None; // joined here: the thread count changed
        }
        &self.0.get_or_insert_with(|| (want, Pool::new(want))).1
    }

    /// Stop the workers (the simulation goes back to one thread).
    pub(crate) fn stop(&mut self) {
        self.0 = None;
    }
}
