//! An FMU instance embeds the core in the master's process: it steps on
//! the master's thread (one thread: no pool of workers, design.md §5.1),
//! so instantiating, stepping, saving a state and `fmi2FreeInstance`
//! neither start nor leave a thread. One test function: it counts the
//! process' threads, which parallel tests would change.

mod common;

use common::*;
use visync_fmu::api::*;

fn threads() -> usize {
    std::fs::read_dir("/proc/self/task").unwrap().count()
}

#[test]
fn instances_start_no_thread_and_free_leaves_none() {
    let h = visync_core::Model::from_toml(&ch4_text(), "ch4_pose.toml")
        .expect("valid")
        .h;
    let before = threads();
    for round in 0..3 {
        let (c, _dir) = network(&format!("threads_net{round}"));
        initialise(c, None);
        let a = agent(&format!("threads_agent{round}"));
        initialise(a, None);
        let mut state: fmi_sys::fmi2::fmi2FMUstate = std::ptr::null_mut();
        unsafe {
            for k in 0..20 {
                assert_eq!(fmi2DoStep(c, k as f64 * h, h, 1), OK);
                assert_eq!(threads(), before, "a network step started a thread");
            }
            // Outputs at a communication point evaluate a copy of the simulation.
            assert_eq!(get_reals(c, &[0, 1, 2]).0, OK);
            assert_eq!(fmi2GetFMUstate(c, &mut state), OK);
            assert_eq!(fmi2SetFMUstate(c, state), OK);
            // Unconnected, the agent may refuse the step: it starts no thread either way.
            let _ = fmi2DoStep(a, 0.0, h, 1);
            assert_eq!(threads(), before, "instances started a thread");
            assert_eq!(fmi2FreeFMUstate(c, &mut state), OK);
            fmi2FreeInstance(c);
            fmi2FreeInstance(a);
        }
        assert_eq!(threads(), before, "fmi2FreeInstance left a thread");
    }
}
