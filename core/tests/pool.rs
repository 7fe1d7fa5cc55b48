//! The persistent workers of a simulation (design.md §5.1): every run of a
//! phase runs once, a worker's panic reaches the caller, and a dropped pool
//! or simulation leaves no thread behind. One test function: it counts the
//! process' threads, which parallel tests would disturb.

use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use visync_core::pool::{Pool, WORKER_NAME};
use visync_core::Simulation;

/// Threads of this process named as the pool's workers. A joined thread
/// may stay listed for a moment (the kernel reaps it after the join
/// returns): wait for `want`, at most 200 × 5 ms, then return what is seen.
fn workers_settling_to(want: usize) -> usize {
    let count = || {
        std::fs::read_dir("/proc/self/task")
            .unwrap()
            .filter_map(|t| std::fs::read_to_string(t.ok()?.path().join("comm")).ok())
            .filter(|c| c.trim_end() == WORKER_NAME)
            .count()
    };
    for _ in 0..200 {
        let n = count();
        if n == want {
            return n;
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    count()
}

/// Counts the threads whose thread-local probe was dropped: a thread's
/// locals are dropped as it exits, before its join returns.
static EXITED: AtomicUsize = AtomicUsize::new(0);
struct Probe(Cell<bool>);
impl Drop for Probe {
    fn drop(&mut self) {
        if self.0.get() {
            EXITED.fetch_add(1, Ordering::SeqCst);
        }
    }
}
thread_local! {
    static PROBE: Probe = const { Probe(Cell::new(false)) };
}

#[test]
fn workers_run_each_run_once_pass_panics_on_and_are_joined_on_drop() {
    assert_eq!(workers_settling_to(0), 0);

    // Every index once per phase, on distinct threads, phase after phase.
    let pool = Pool::new(3);
    assert_eq!(pool.workers(), 3);
    assert_eq!(workers_settling_to(3), 3);
    let hits: [AtomicUsize; 4] = Default::default();
    for _ in 0..1000 {
        pool.broadcast(&|r| {
            hits[r].fetch_add(1, Ordering::SeqCst);
        });
    }
    assert!(hits.iter().all(|h| h.load(Ordering::SeqCst) == 1000));
    // Every piece once, cut where the pieces end, the results folded;
    // never a piece to two threads nor dropped.
    let cut = |t: &mut std::ops::Range<usize>, at: usize| {
        assert!(
            t.start < at && at < t.end,
            "a cut inside the work: {t:?} at {at}"
        );
        let back = at..t.end;
        t.end = at;
        back
    };
    let caller = std::thread::current().id();
    for _ in 0..1000 {
        let hits: [AtomicUsize; 16] = Default::default();
        let total = pool.claim(
            4,
            16,
            0..16,
            cut,
            |r, t| {
                // `r` names the thread: 0 is the caller.
                assert!(r <= 3);
                assert_eq!(r == 0, std::thread::current().id() == caller);
                for p in t.clone() {
                    hits[p].fetch_add(1, Ordering::SeqCst);
                }
                t.len()
            },
            |a, b| a + b,
        );
        assert_eq!(total, Some(16));
        assert!(hits.iter().all(|h| h.load(Ordering::SeqCst) == 1));
    }
    assert_eq!(
        pool.claim(4, 0, 0..0, cut, |_, t| t.len(), |a, b| a + b),
        None
    );
    // More runs than pieces: a run a piece.
    let got = Mutex::new(Vec::new());
    let n = pool.claim(
        8,
        3,
        0..3,
        cut,
        |_, t| got.lock().unwrap().push(t),
        |(), ()| (),
    );
    assert_eq!(n, Some(()));
    let mut got = got.into_inner().unwrap();
    got.sort_by_key(|t| t.start);
    assert_eq!(got, [0..1, 1..2, 2..3]);
    // The claiming order, on the calling thread alone: its own run, then
    // the others' (whose owners did not come) from their fronts.
    let lone = Pool::new(0);
    let order = Mutex::new(Vec::new());
    lone.claim(
        4,
        36,
        0..36,
        cut,
        |r, t| order.lock().unwrap().push((r, t)),
        |(), ()| (),
    );
    let order: Vec<_> = order.into_inner().unwrap();
    assert!(order.iter().all(|(r, _)| *r == 0));
    let order: Vec<_> = order.into_iter().map(|(_, t)| t).collect();
    // Runs 0..9, 9..18, 18..27, 27..36, a piece at a time: no owner but
    // the caller's came, so every run from its front, in order.
    let want: Vec<_> = (0..36).map(|p| p..p + 1).collect();
    assert_eq!(order, want);
    // A held-up thread holds the phase up by its current piece only:
    // worker 1 keeps its first piece until every other piece is done, so
    // the rest of its run must be claimed by the caller (10 s stands for
    // waiting forever).
    let pair = Pool::new(1);
    let mut behind = 0;
    for _ in 0..100 {
        let done = AtomicUsize::new(0);
        let first_of_worker = AtomicUsize::new(usize::MAX);
        let taken = Mutex::new(Vec::new());
        let total = pair.claim(
            2,
            16,
            0..16,
            cut,
            |r, t| {
                if r == 1
                    && first_of_worker
                        .compare_exchange(usize::MAX, t.start, Ordering::SeqCst, Ordering::SeqCst)
                        .is_ok()
                {
                    let others = 16 - t.len();
                    let t0 = std::time::Instant::now();
                    while done.load(Ordering::SeqCst) < others {
                        assert!(
                            t0.elapsed().as_secs() < 10,
                            "the held-up worker's run was not taken over"
                        );
                        std::thread::yield_now();
                    }
                }
                if r == 0 && t.start == 0 {
                    // The caller's first piece waits (up to 1 s) for the
                    // worker to begin its run.
                    let t0 = std::time::Instant::now();
                    while first_of_worker.load(Ordering::SeqCst) == usize::MAX
                        && t0.elapsed().as_secs() < 1
                    {
                        std::thread::yield_now();
                    }
                }
                if r == 0 && t.start >= 8 {
                    taken.lock().unwrap().push(t.start);
                }
                done.fetch_add(t.len(), Ordering::SeqCst);
                t.len()
            },
            |a, b| a + b,
        );
        assert_eq!(total, Some(16));
        // Once the worker has begun its run (8..16) with its first piece,
        // the caller takes the rest from the back: 15, 14, …, 9.
        if first_of_worker.load(Ordering::SeqCst) == 8 {
            assert_eq!(
                taken.into_inner().unwrap(),
                (9..16).rev().collect::<Vec<_>>()
            );
            behind += 1;
        }
    }
    // The worker begins its run within the caller's wait on all but a
    // starved machine's phases.
    assert!(behind > 50, "the worker began its run in {behind} of 100");
    drop((pair, lone));
    // With no workers, the calling thread runs every piece.
    let alone = Pool::new(0);
    let out = alone.claim(
        4,
        8,
        0..8,
        cut,
        |r, t| vec![(t, r)],
        |mut a, b| {
            a.extend(b);
            a
        },
    );
    let mut out = out.expect("eight pieces");
    out.sort_by_key(|(t, _)| t.start);
    assert!(out.iter().all(|(_, r)| *r == 0));
    assert_eq!(out.iter().map(|(t, _)| t.len()).sum::<usize>(), 8);
    drop(alone);

    // A worker's panic reaches the caller after the phase, and the pool goes on.
    let after = AtomicUsize::new(0);
    let caught = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        pool.broadcast(&|r| {
            if r == 2 {
                panic!("worker two fails");
            }
            after.fetch_add(1, Ordering::SeqCst);
        })
    }));
    let payload = caught.expect_err("the worker's panic is passed on");
    assert_eq!(payload.downcast_ref::<&str>(), Some(&"worker two fails"));
    assert_eq!(after.load(Ordering::SeqCst), 3, "the other runs finished");
    let caught = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        pool.broadcast(&|r| assert!(r != 0, "the caller's own run fails"))
    }));
    assert!(caught.is_err());
    assert_eq!(
        pool.claim(4, 2, 0..2, cut, |_, t| t.len(), |a, b| a + b),
        Some(2)
    );

    // Dropping joins: every worker has exited when drop returns.
    pool.broadcast(&|r| {
        if r > 0 {
            PROBE.with(|p| p.0.set(true));
        }
    });
    assert_eq!(EXITED.load(Ordering::SeqCst), 0);
    drop(pool);
    assert_eq!(EXITED.load(Ordering::SeqCst), 3);
    assert_eq!(workers_settling_to(0), 0);

    // A simulation: no worker on one thread; one on two (started by the
    // first step, kept across steps); none once dropped or set back to one.
    let tree = visync_core::tree::random_tree(1000, "pinhole", 7);
    let mut one = Simulation::new(tree.clone()).unwrap();
    for _ in 0..3 {
        one.step().unwrap();
    }
    assert_eq!(workers_settling_to(0), 0);
    let mut two = Simulation::new(tree).unwrap();
    two.set_threads(2);
    assert_eq!(workers_settling_to(0), 0, "started by the first step only");
    for _ in 0..3 {
        two.step().unwrap();
        assert_eq!(workers_settling_to(1), 1);
    }
    assert_eq!(one.fingerprint(), two.fingerprint());
    // A clone starts its own workers and joins them when dropped.
    let preview = two.evaluate_current_step();
    assert_eq!(preview.len(), 1000);
    assert_eq!(workers_settling_to(1), 1);
    drop(two);
    assert_eq!(workers_settling_to(0), 0);
    one.set_threads(4);
    one.step().unwrap();
    assert_eq!(workers_settling_to(3), 3);
    one.set_threads(1);
    assert_eq!(workers_settling_to(0), 0);
    one.step().unwrap();
    assert_eq!(workers_settling_to(0), 0);
}
