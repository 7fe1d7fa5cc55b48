//! Step a random pinhole tree (`visync_core::tree::random_tree`, seed 7:
//! the `visync bench` scaling trees) a few times and print its state
//! fingerprint: the target of the cache simulations in BENCHMARKS.md
//! (`valgrind --tool=callgrind --cache-sim=yes --collect-atstart=no
//! --toggle-collect='*Simulation::step*' target/release/examples/step_tree
//! N STEPS [THREADS]`; with `STEP_TREE_WAIT` set it waits for a line on
//! stdin once built, for `--instr-atstart=no`), with no scenario file (the 10⁵ tree's text exceeds
//! `visync run`'s file limit) and no recorder. Its second line, the wall
//! clock per edge-step of the steps, is an indication only.
//!
//! With `STEP_TREE_PIN` set (Linux, `taskset` and `renice` installed), a
//! first, untimed step starts the workers, then the calling thread is
//! pinned to CPU 0 and worker `r` to CPU `r` (modulo the CPUs), and with
//! `STEP_TREE_PIN=starve` the workers get nice 19 as well: a worker whose
//! core another process holds (BENCHMARKS.md, session 12's claimed pieces,
//! with a busy loop pinned to CPU 1).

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
    let pin = std::env::var("STEP_TREE_PIN").ok();
    if let Some(how) = &pin {
        if let Err(e) = sim.step() {
            println!("{e}");
        }
        pin_threads(how == "starve");
    }
    let k0 = sim.step_index();
    let t0 = std::time::Instant::now();
    for _ in k0..steps as u64 {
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
    let edge_steps = (sim.step_index() - k0) as f64 * sim.model().edges.len() as f64;
    println!(
        "{:.0} ns per edge-step (wall clock)",
        ns / edge_steps.max(1.0)
    );
}

/// Pin this process' threads: the calling thread to CPU 0, worker `r` to
/// CPU `r` modulo the CPUs; `starve`: the workers at nice 19.
fn pin_threads(starve: bool) {
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let run = |cmd: &str, args: &[&str]| {
        let ok = std::process::Command::new(cmd)
            .args(args)
            .stdout(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        assert!(ok, "{cmd} {args:?} failed");
    };
    let me = std::process::id().to_string();
    let mut tasks: Vec<(u32, String)> = std::fs::read_dir("/proc/self/task")
        .expect("Linux: /proc/self/task")
        .filter_map(|t| {
            let t = t.ok()?;
            let comm = std::fs::read_to_string(t.path().join("comm")).ok()?;
            Some((
                t.file_name().to_str()?.parse().ok()?,
                comm.trim_end().to_owned(),
            ))
        })
        .collect();
    tasks.sort();
    run("taskset", &["-p", "-c", "0", &me]);
    let workers = tasks
        .iter()
        .filter(|(_, comm)| comm == visync_core::pool::WORKER_NAME);
    for (r, (tid, _)) in workers.enumerate() {
        let (cpu, tid) = (((r + 1) % cpus).to_string(), tid.to_string());
        run("taskset", &["-p", "-c", &cpu, &tid]);
        if starve {
            run("renice", &["-n", "19", "-p", &tid]);
        }
    }
}
