//! No allocation per step: a counting global allocator around
//! `Simulation::step` on every shipped model and on random trees, on one
//! thread and on several, in many claimed pieces (the pool's workers are
//! started by the first step, design.md §5.1; waking them and claiming
//! pieces allocates nothing).
//!
//! `harness = false` (core/Cargo.toml): the allocator counts every thread,
//! and libtest's own thread allocates while it reports a running test.

mod common;
use common::{load, models_dir};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

struct Counting;
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations during `steps` steps on `threads` threads, after two
/// warm-up steps.
fn allocations(model: visync_core::Model, steps: u64, threads: usize) -> u64 {
    let mut sim = visync_core::Simulation::new(model).unwrap();
    sim.set_threads(threads);
    for _ in 0..2 {
        sim.step().unwrap();
    }
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    for _ in 0..steps {
        if sim.is_done() {
            break;
        }
        sim.step().unwrap();
    }
    ALLOCATIONS.load(Ordering::Relaxed) - before
}

// One check in a binary of its own: the counter is global.
fn main() {
    a_step_allocates_nothing();
    println!(
        "alloc: a step allocates nothing (every model, 300-body trees, 1 to 3 threads; \
         3000-body trees, 2 and 7)"
    );
}

fn a_step_allocates_nothing() {
    // The counter does count: building a simulation allocates.
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    let sim = visync_core::Simulation::new(load("ch4_pose.toml")).unwrap();
    assert!(ALLOCATIONS.load(Ordering::Relaxed) > before);
    drop(sim);
    let mut files: Vec<_> = std::fs::read_dir(models_dir())
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.ends_with(".toml"))
        .collect();
    files.sort();
    for threads in [1, 2, 3] {
        for name in &files {
            let n = allocations(load(name), 200, threads);
            assert_eq!(n, 0, "{name}, {threads} threads");
        }
        for camera in ["pinhole", "panoramic"] {
            let tree = visync_core::tree::random_tree(300, camera, 5);
            let n = allocations(tree, 20, threads);
            assert_eq!(n, 0, "300-body {camera} tree, {threads} threads");
        }
    }
    // Many claimed pieces (≈ 256 edges each, design.md §5.1), on the fused
    // step and the unfused one (the dynamic law: sense, then advance).
    let pose = visync_core::tree::random_tree_toml(3000, "pinhole", 5, 1.0);
    let dynamic = pose
        .replace("kind = \"pose\"", "kind = \"dynamic_pose\"\nk_a = 6.0")
        .replace(
            "[defaults]\n",
            "[defaults]\ndynamics = { mass = 2.0, inertia = [0.1, 0.12, 0.15] }\n",
        );
    for (law, text) in [("pose", &pose), ("dynamic_pose", &dynamic)] {
        let model = visync_core::Model::from_toml(text, "<tree>").unwrap();
        for threads in [2, 7] {
            let n = allocations(model.clone(), 10, threads);
            assert_eq!(n, 0, "3000-body {law} tree, {threads} threads");
        }
    }
    // The counter sees the workers: spawning them allocates (the first
    // step of a two-thread run, not counted above).
    let tree = visync_core::tree::random_tree(300, "pinhole", 5);
    let mut sim = visync_core::Simulation::new(tree).unwrap();
    sim.set_threads(2);
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    sim.step().unwrap();
    assert!(ALLOCATIONS.load(Ordering::Relaxed) > before);
}
