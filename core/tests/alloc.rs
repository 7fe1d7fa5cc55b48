//! No allocation per step: a counting global allocator around
//! `Simulation::step` on every shipped model and on a random tree
//! (one thread: the calling thread does all the work).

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

/// Allocations during `steps` steps, after two warm-up steps.
fn allocations(model: visync_core::Model, steps: u64) -> u64 {
    let mut sim = visync_core::Simulation::new(model).unwrap();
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

// One test function: the counter is global, and tests run on parallel threads.
#[test]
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
    for name in files {
        assert_eq!(allocations(load(&name), 200), 0, "{name}");
    }
    for camera in ["pinhole", "panoramic"] {
        let tree = visync_core::tree::random_tree(300, camera, 5);
        assert_eq!(allocations(tree, 20), 0, "300-body {camera} tree");
    }
}
