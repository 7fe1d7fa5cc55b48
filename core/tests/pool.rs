//! The persistent workers of a simulation (design.md §5.1): every run of a
//! phase runs once, a worker's panic reaches the caller, and a dropped pool
//! or simulation leaves no thread behind. One test function: it counts the
//! process' threads, which parallel tests would disturb.

use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};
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
    // Each item once, the results in place, on the thread that claimed it;
    // `claim` never hands an item to two threads nor drops one.
    let runs = AtomicUsize::new(0);
    for _ in 0..1000 {
        let items: [_; 16] = std::array::from_fn(Some);
        let ids = pool.claim(4, items, |r, x| {
            runs.fetch_add(1, Ordering::SeqCst);
            (x, r, std::thread::current().id())
        });
        for (i, id) in ids.iter().enumerate() {
            assert_eq!(id.map(|(x, _, _)| x), Some(i));
        }
        // `r` names the thread: 0 is the caller.
        for (_, r, id) in ids.iter().flatten() {
            assert!(*r <= 3);
            assert_eq!(*r == 0, *id == std::thread::current().id());
        }
    }
    assert_eq!(runs.load(Ordering::SeqCst), 16_000);
    // Fewer items than runs, and holes: the results in place.
    let squares = pool.claim(4, std::array::from_fn::<_, 3, _>(Some), |_, x: usize| x * x);
    assert_eq!(squares, [Some(0), Some(1), Some(4)]);
    let holes = pool.claim(2, [Some(2), None, Some(5)], |_, x: i32| x + 1);
    assert_eq!(holes, [Some(3), None, Some(6)]);
    // A held-up thread holds the phase up by its current item only: worker
    // 1 keeps the first item it claims until every other item is done, so
    // the rest of its run must be claimed by the others (a static split
    // would wait forever; 10 s stands for that).
    let two = Pool::new(1);
    for _ in 0..100 {
        let done = AtomicUsize::new(0);
        let items: [_; 8] = std::array::from_fn(Some);
        let out = two.claim(2, items, |r, x: usize| {
            if r == 1 && done.load(Ordering::SeqCst) < 7 {
                let t0 = std::time::Instant::now();
                while done.load(Ordering::SeqCst) < 7 {
                    assert!(
                        t0.elapsed().as_secs() < 10,
                        "the held-up worker's run was not taken over"
                    );
                    std::thread::yield_now();
                }
            }
            done.fetch_add(1, Ordering::SeqCst);
            (x, r)
        });
        assert_eq!(out.map(|o| o.map(|(x, _)| x)), std::array::from_fn(Some));
    }
    // With no workers, the calling thread runs every run.
    let alone = Pool::new(0);
    let out = alone.claim(4, std::array::from_fn::<_, 8, _>(Some), |r, x: usize| {
        (x, r)
    });
    assert_eq!(out, std::array::from_fn(|x| Some((x, 0))));
    drop((two, alone));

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
        pool.claim(4, [Some(1), Some(2)], |_, x: i32| -x),
        [Some(-1), Some(-2)]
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
