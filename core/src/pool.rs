//! The persistent workers of a [`crate::Simulation`] (design.md §5.1):
//! started once, parked between the phases of a step, joined on drop.
//!
//! Spawning scoped threads twice per step cost a fixed ≈100 µs a step and
//! allocated; waking parked workers costs a few µs and allocates nothing.
//! A phase's work is cut into more pieces than threads ([`Pool::claim`]):
//! thread `r` works through run `r` of them, so on an even machine each
//! run's data stays in one core's cache from phase to phase and step to
//! step, then claims the pieces the others have not begun, from the backs
//! of their runs, so a thread slowed holds up the phase by the piece it
//! holds, not by its run, and one not scheduled yet not at all: the
//! caller, once it has claimed the last piece, closes the phase to workers
//! that have not entered it (rayon's pool would move every piece between
//! threads, and its broadcast allocates per call). Which thread computes
//! a piece changes no bit: a piece's work is the same serial code on the
//! same data.

use std::any::Any;
use std::sync::atomic::{AtomicU64, AtomicU8, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How long a thread polls for what it waits for (a worker: the next
/// phase; the caller: the workers' end of a phase) before it parks, while
/// its waits are short: a wait that ends within this costs no futex
/// wake-up and no context switch. On the idle 2-core VM the 10³-body tree
/// went from 1.3–1.4× to 1.6–1.8× on two threads (BENCHMARKS.md session
/// 14); the waits there are a piece's work (≈ 60 µs at most) and the
/// serial end of a step (a few µs).
const SPIN_LONG: Duration = Duration::from_micros(100);

/// Polls before a thread parks after a long wait ([`Spin`]): a few µs.
/// A thread that polls for long holds a core that the thread it waits
/// for may need when the machine is loaded: 4 096 polls a wait cost
/// ≈ 0.6 ms a step of the 10-body tree at load 8–10 (BENCHMARKS.md).
const SPIN_SHORT: u32 = 256;

/// Waits a thread keeps to [`SPIN_SHORT`] the first time its long polls
/// were not enough ([`Spin`]).
const SHORT_AFTER_LONG: u8 = 8;

/// Long polls in a row that are not enough before a thread polls short
/// ([`Spin`]). One alone is a gap of the caller's (the bench's reset of a
/// copy, a recorded step), not a load: after it the next waits are short
/// again, and parking through them cost a futex wake-up each, 25–65 µs a
/// phase of the 10⁴-body tree on 2 threads, 2.8% of its step
/// (BENCHMARKS.md session 19).
const SHORT_AFTER_FAILS: u8 = 2;

/// The most waits a thread keeps to [`SPIN_SHORT`] after long polls that
/// were not enough ([`Spin`]).
const SHORT_AT_MOST: u8 = 128;

/// One thread's polling before it parks. Long ([`SPIN_LONG`]) while its
/// waits end within that. After [`SHORT_AFTER_FAILS`] long polls in a row
/// that were not enough, short ([`SPIN_SHORT`] polls) for a count of
/// waits: 8, doubled (up to 128) each time long polls again fall short,
/// halved each time one is enough; a long wait while polling short starts
/// the count again. So a loaded machine (the awaited thread queued behind
/// another process, every wait long) polls short until the load is gone,
/// an idle one long, also when its caller now and then pauses for long.
/// Timing only: no bit of a step depends on it. (Atomics so that the
/// caller's, in [`Pool`], needs no `&mut`; only the thread that owns one
/// touches it.)
#[derive(Default)]
struct Spin {
    /// Waits left to poll short.
    short_for: AtomicU8,
    /// The count the last long polls that were not enough started (0:
    /// none since the last ones that were enough).
    count: AtomicU8,
    /// Long polls in a row that were not enough.
    fails: AtomicU8,
}

/// A wait as [`Spin::poll`] began it.
struct Wait {
    t0: Instant,
    /// Polled long.
    long: bool,
}

impl Spin {
    /// Poll `ready` for this thread's budget; the wait, for
    /// [`Spin::waited`] once it (polled or parked) is over.
    fn poll(&self, ready: impl Fn() -> bool) -> Wait {
        let t0 = Instant::now();
        if self.short_for.load(Ordering::Relaxed) > 0 {
            for _ in 0..SPIN_SHORT {
                if ready() {
                    break;
                }
                std::hint::spin_loop();
            }
            return Wait { t0, long: false };
        }
        let wait = Wait { t0, long: true };
        loop {
            // The clock every 64 polls: a read costs ≈ 20 ns.
            for _ in 0..64 {
                if ready() {
                    return wait;
                }
                std::hint::spin_loop();
            }
            if t0.elapsed() >= SPIN_LONG {
                return wait;
            }
        }
    }

    /// `w` is over: the next waits' budget.
    fn waited(&self, w: Wait) {
        let (left, count, fails) = (
            self.short_for.load(Ordering::Relaxed),
            self.count.load(Ordering::Relaxed),
            self.fails.load(Ordering::Relaxed),
        );
        let (left, count, fails) = match (w.t0.elapsed() > SPIN_LONG, w.long) {
            (true, true) if fails + 1 < SHORT_AFTER_FAILS => (0, count, fails + 1),
            (true, true) => {
                let c = match count {
                    0 => SHORT_AFTER_LONG,
                    c => c.saturating_mul(2).min(SHORT_AT_MOST),
                };
                (c, c, SHORT_AFTER_FAILS)
            }
            (true, false) => (count.max(SHORT_AFTER_LONG), count, fails),
            (false, true) => (
                0,
                if count > SHORT_AFTER_LONG {
                    count / 2
                } else {
                    0
                },
                0,
            ),
            // A short wait that a long poll would have ended: not loaded.
            (false, false) => (left.saturating_sub(1), count, 0),
        };
        self.short_for.store(left, Ordering::Relaxed);
        self.count.store(count, Ordering::Relaxed);
        self.fails.store(fails, Ordering::Relaxed);
    }
}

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
    /// The calling thread's polling for the workers' end of a phase.
    spin: Spin,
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
        Pool {
            shared,
            handles,
            spin: Spin::default(),
        }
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
        let wait = self.spin.poll(|| s.left.load(Ordering::SeqCst) == want);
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
        self.spin.waited(wait);
        if let Err(p) = own {
            std::panic::resume_unwind(p);
        }
        if let Some(p) = panic {
            // A worker's panic is a bug of the core: pass it on.
            std::panic::resume_unwind(p);
        }
    }

    /// `f(r, piece)` for every piece of `whole`, the phase's work, cut at
    /// its pieces' boundaries (`split(t, p)`: cut `t` before piece `p`,
    /// `t` keeping the pieces before, the rest returned, as `Vec::split_off`
    /// does), on the calling thread (`r = 0`) and the workers at once; the
    /// results folded (`fold`, which must be commutative and associative
    /// for the result not to depend on which thread ran which piece;
    /// `None`: no pieces). The `pieces` pieces are cut into `runs` runs of
    /// equal counts: thread `r` claims run `r`'s pieces one at a time from
    /// its front, then the others' remaining pieces one at a time from
    /// their backs (`r + 1`, `r + 2`, … wrapping; from the front while a
    /// run's owner has not begun it), so that on an even machine each
    /// thread keeps to its own run (its data stays in its core's cache),
    /// an owner's next piece still follows its last, and a run stepped by
    /// another thread alone goes in order as its owner's would; a
    /// thread slowed for a while holds the phase up by the piece it holds,
    /// not by its run, and a worker that comes to the phase after the
    /// others have claimed every piece not at all. A claim cuts the work
    /// under its run's lock, on the run's own cache lines ([`Padded`]).
    /// (Claiming the front half of what is left at a time, stepped as one
    /// span, was ≤ 1% faster on the idle machine and 5–8% slower with the
    /// worker's core held by another process, where a preempted worker
    /// held a span: BENCHMARKS.md session 18.)
    pub fn claim<T: Send, R: Send>(
        &self,
        runs: usize,
        pieces: usize,
        whole: T,
        split: impl Fn(&mut T, usize) -> T + Sync,
        f: impl Fn(usize, T) -> R + Sync,
        fold: impl Fn(R, R) -> R + Sync,
    ) -> Option<R> {
        if pieces == 0 {
            return None;
        }
        let runs = runs.clamp(1, pieces.min(MAX_RUNS));
        let bound = |q: usize| pieces * q / runs;
        // Run q's pieces lo..hi not claimed yet, and their work (cut here,
        // on the calling thread: each run's state is its own lines).
        let mut rest = Some(whole);
        let mut cut = |q: usize| {
            let (lo, hi) = (bound(q), bound(q + 1));
            let t = rest.take().map(|mut t| {
                if hi < pieces {
                    rest = Some(split(&mut t, hi));
                }
                t
            });
            Left::new(lo..hi, t)
        };
        let state: [Padded<Mutex<Left<T>>>; MAX_RUNS] = std::array::from_fn(|q| {
            Padded(Mutex::new(if q < runs {
                cut(q)
            } else {
                Left::new(0..0, None)
            }))
        });
        let lock = |q: usize| state[q].0.lock().unwrap_or_else(PoisonError::into_inner);
        // The next piece of run q for thread r: its first (r's own run) or
        // its last (another's, once its owner has begun it).
        let take = |q: usize, own: bool| {
            let mut guard = lock(q);
            let Left {
                lo,
                hi,
                begun,
                work,
            } = &mut *guard;
            if *lo >= *hi {
                return None;
            }
            *begun |= own;
            if *hi - *lo == 1 {
                *lo = *hi;
                return work.take();
            }
            let t = work.as_mut()?;
            // Another's run whose owner has not begun it is taken from the
            // front too, each piece after the last, as the owner would.
            if own || !*begun {
                *lo += 1;
                let back = split(t, *lo);
                Some(std::mem::replace(t, back))
            } else {
                *hi -= 1;
                Some(split(t, *hi))
            }
        };
        let out: [Padded<Mutex<Option<R>>>; MAX_RUNS] =
            std::array::from_fn(|_| Padded(Mutex::new(None)));
        // Gated: once the others have claimed every piece, a worker that
        // has not come yet would find nothing, and is not waited for.
        let work = |r: usize| {
            let mut acc = None;
            for d in 0..runs {
                while let Some(t) = take((r + d) % runs, d == 0) {
                    let y = f(r, t);
                    acc = Some(match acc {
                        Some(a) => fold(a, y),
                        None => y,
                    });
                }
            }
            if let Some(a) = acc {
                // Thread r's slot (shared only by threads past MAX_RUNS).
                let mut o = out[r % MAX_RUNS]
                    .0
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner);
                *o = Some(match o.take() {
                    Some(b) => fold(b, a),
                    None => a,
                });
            }
        };
        self.phase(&work, true);
        out.into_iter()
            .filter_map(|m| m.0.into_inner().unwrap_or_else(PoisonError::into_inner))
            .reduce(fold)
    }
}

/// The most runs of a phase of [`Pool::claim`] (its arrays, on the stack,
/// have this length).
pub const MAX_RUNS: usize = 64;

/// What is left of one run of [`Pool::claim`]: pieces `lo..hi`, `work`.
struct Left<T> {
    lo: usize,
    hi: usize,
    /// Its owner has claimed a piece of it.
    begun: bool,
    work: Option<T>,
}

impl<T> Left<T> {
    /// Pieces `p`, not begun, and their work.
    fn new(p: std::ops::Range<usize>, work: Option<T>) -> Self {
        Left {
            lo: p.start,
            hi: p.end,
            begun: false,
            work,
        }
    }
}

/// A value on cache lines of its own (two: the adjacent-line prefetcher
/// fetches lines in pairs), so that threads writing neighbouring values
/// do not take each other's lines: a run's claims, a thread's lock on its
/// scratch (the scratch itself: `sim::shares`).
#[repr(align(128))]
pub(crate) struct Padded<T>(pub(crate) T);

/// Worker `r`: run each phase's `f(r)` until the pool is dropped.
fn work(s: &Shared, r: usize) {
    s.lock().started += 1;
    s.done.notify_all();
    let mut seen = 0;
    let spin = Spin::default();
    loop {
        let wait = spin.poll(|| s.generation.load(Ordering::Acquire) != seen);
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
        spin.waited(wait);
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A wait that began `us` µs ago, polled long or short.
    fn wait(us: u64, long: bool) -> Wait {
        let t0 = Instant::now()
            .checked_sub(Duration::from_micros(us))
            .expect("the clock is past its start");
        Wait { t0, long }
    }

    fn polls_long(s: &Spin) -> bool {
        s.short_for.load(Ordering::Relaxed) == 0
    }

    #[test]
    fn a_thread_polls_long_while_its_waits_are_short_and_short_while_they_are_long() {
        let s = Spin::default();
        // Idle: every wait ends within the long poll.
        for _ in 0..1000 {
            assert!(polls_long(&s));
            s.waited(wait(5, true));
        }
        // A long wait now and then (the caller's pause between steps)
        // between short ones: still long polls.
        for _ in 0..100 {
            s.waited(wait(1000, true));
            for _ in 0..3 {
                assert!(polls_long(&s));
                s.waited(wait(5, true));
            }
        }
        // Short waits after two long polls in a row that were not enough:
        // 8, then doubled up to 128.
        for want in [8, 16, 32, 64, 128, 128] {
            s.waited(wait(1000, true));
            assert!(polls_long(&s));
            s.waited(wait(1000, true));
            for _ in 0..want {
                assert!(!polls_long(&s));
                s.waited(wait(5, false));
            }
        }
        // Loaded, every wait long: no long poll at all.
        assert!(polls_long(&s));
        s.waited(wait(1000, true));
        s.waited(wait(1000, true));
        for _ in 0..1000 {
            assert!(!polls_long(&s));
            s.waited(wait(1000, false));
        }
        // The load gone: long again after the count, which each long poll
        // that is enough halves (128 → 64: the next shortfall doubles it
        // back).
        for _ in 0..SHORT_AT_MOST {
            s.waited(wait(5, false));
        }
        assert!(polls_long(&s));
        s.waited(wait(5, true));
        assert_eq!(s.count.load(Ordering::Relaxed), 64);
        for _ in 0..3 {
            s.waited(wait(5, true));
        }
        // 64 → 32 → 16 → 8 → none: the next shortfall (two in a row)
        // starts at 8.
        s.waited(wait(5, true));
        assert_eq!(s.count.load(Ordering::Relaxed), 0);
        s.waited(wait(1000, true));
        assert!(polls_long(&s));
        s.waited(wait(1000, true));
        assert_eq!(s.short_for.load(Ordering::Relaxed), SHORT_AFTER_LONG);
    }
}
