//! Step a random pinhole tree (`visync_core::tree::random_tree`, seed 7:
//! the `visync bench` scaling trees) a few times and print its state
//! fingerprint: the target of the cache simulations in BENCHMARKS.md
//! (`valgrind --tool=callgrind --cache-sim=yes --collect-atstart=no
//! --toggle-collect='*Simulation::step*' target/release/examples/step_tree
//! N STEPS [THREADS]`; with `STEP_TREE_WAIT` set it waits for a line on
//! stdin once built, for `--instr-atstart=no`), with no scenario file (the 10⁵ tree's text exceeds
//! `visync run`'s file limit) and no recorder. Its second line, the wall
//! clock per edge-step of the steps, is an indication only.

fn main() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .map(|a| a.parse().expect("usage: step_tree BODIES STEPS [THREADS]"))
        .collect();
    let (n, steps) = (
        args.first().copied().unwrap_or(100),
        args.get(1).copied().unwrap_or(10),
    );
    let model = visync_core::tree::random_tree(n.max(2), "pinhole", 7);
    let mut sim = visync_core::sim::Simulation::new(model).expect("the tree builds");
    sim.set_threads(args.get(2).copied().unwrap_or(1));
    if std::env::var_os("STEP_TREE_WAIT").is_some() {
        // Built: a profiler started with `--instr-atstart=no` is switched
        // on now (`callgrind_control -i on`), then a line on stdin steps.
        println!("built");
        let _ = std::io::stdin().read_line(&mut String::new());
    }
    let t0 = std::time::Instant::now();
    for _ in 0..steps {
        if let Err(e) = sim.step() {
            println!("{e}");
            break;
        }
    }
    let ns = t0.elapsed().as_secs_f64() * 1e9;
    let f = sim.footprint();
    println!(
        "{n} bodies, {} steps, {:.1} bytes of arrays per body, digest {}",
        sim.step_index(),
        f.total() as f64 / n as f64,
        sim.fingerprint()
    );
    // Wall clock: an indication on a shared machine, not a measurement.
    let edge_steps = sim.step_index() as f64 * sim.model().edges.len() as f64;
    println!(
        "{:.0} ns per edge-step (wall clock)",
        ns / edge_steps.max(1.0)
    );
}
