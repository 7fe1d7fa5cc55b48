//! `visync bench`: nanoseconds per edge-step (image reconstruction, 4
//! feature points, pinhole and panoramic) against an SVD-pseudo-inverse
//! baseline measured in the same run, the same edge-step with the
//! `pose_fit` reconstruction, and the scaling of one step with the number
//! of bodies on random leader-following trees.

use anyhow::Context as _;
use std::fmt::Write as _;
use std::hint::black_box;
use std::time::Instant;
use visync_core::camera::CameraModel;
use visync_core::reconstruction::{reconstruct, reconstruct_fit, reconstruct_svd};
use visync_core::scenario::Reconstruction;
use visync_core::se3::{Pose, Vec3};
use visync_core::{Model, Simulation};

mod one_core;
mod peers;
mod round_trip;
mod scaling;

/// The longest `--seconds` (an hour a case).
const MAX_SECONDS: f64 = 3600.0;

/// The most `--rounds`.
const MAX_ROUNDS: u32 = 1000;

/// Each of the round trip's five slices (the median is printed).
const ROUND_TRIP_SLICE: std::time::Duration = std::time::Duration::from_millis(20);

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Largest tree in the scaling run (10^2 … this, by factors of 10).
    #[arg(long, default_value_t = 100_000)]
    pub max_bodies: usize,
    /// Minimum measuring time per case (s).
    #[arg(long, default_value_t = 1.0)]
    pub seconds: f64,
    /// Run exactly this many steps per case instead of timing for `--seconds`
    /// (for instruction counting under `valgrind --tool=callgrind`).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Print the results as a Markdown table.
    #[arg(long)]
    pub markdown: bool,
    /// Threads of the scaling run's second measurement (speedup against
    /// one thread); default: every core.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Also run the Python peers (benches/peers/edge_step.py: numba and
    /// batched numpy) in this invocation and report the ratios.
    #[arg(long)]
    pub peers: bool,
    /// Python interpreter of the peers (default: `.venv/bin/python` if it
    /// exists, else `python3`).
    #[arg(long)]
    pub python: Option<std::path::PathBuf>,
    /// Run the whole measurement this many times and end with each
    /// figure's median and range over the rounds (on a shared machine a
    /// ratio can move by a quarter from one minute to the next).
    #[arg(long, default_value_t = 1)]
    pub rounds: u32,
}

/// One round of the bench: the rows it printed (`--markdown`) and the
/// figures its summary over rounds takes, in the order printed.
#[derive(Default)]
struct Round {
    rows: Vec<(String, String)>,
    figures: Vec<(String, f64)>,
}

impl Round {
    fn row(&mut self, case: String, line: String) {
        self.rows.push((case, line));
    }

    fn figure(&mut self, what: String, value: f64) {
        self.figures.push((what, value));
    }
}

use visync_core::tree::random_tree;

/// Steps per measurement until `seconds` have passed (or exactly `fixed`
/// steps); returns ns per step.
fn time_steps(sim: &mut Simulation, seconds: f64, fixed: Option<u64>) -> f64 {
    let (ns, steps) = timed_steps(sim, seconds, fixed);
    ns as f64 / steps.max(1) as f64
}

/// [`time_steps`]' steps, going on from `sim`'s state: (ns, steps).
fn timed_steps(sim: &mut Simulation, seconds: f64, fixed: Option<u64>) -> (u128, u64) {
    if let Some(n) = fixed {
        let t0 = Instant::now();
        for _ in 0..n {
            let _ = black_box(sim.step());
        }
        return (t0.elapsed().as_nanos(), n);
    }
    let mut steps = 0u64;
    let t0 = Instant::now();
    while t0.elapsed().as_secs_f64() < seconds {
        for _ in 0..10 {
            if sim.is_done() {
                break;
            }
            let _ = black_box(sim.step());
            steps += 1;
        }
        if sim.is_done() {
            break;
        }
    }
    (t0.elapsed().as_nanos(), steps)
}

fn fresh(model: &Model, steps: u64) -> Simulation {
    let mut m = model.clone();
    m.steps = steps;
    Simulation::new(m).expect("bench model starts")
}

/// ns per reconstruction (the image part of an edge-step): normal equations
/// vs SVD pseudo-inverse vs the pose fit, on the same estimate and image.
fn reconstruction_ns(model: &CameraModel, seconds: f64) -> (f64, f64, f64) {
    let pts = visync_core::features::FeaturePoints::new(&[
        Vec3::new(0.0, 0.0, 1.0),
        Vec3::new(0.9428, 0.0, -0.3333),
        Vec3::new(-0.4714, 0.8165, -0.3333),
        Vec3::new(-0.4714, -0.8165, -0.3333),
    ])
    .expect("4 points");
    let p = match model {
        CameraModel::Pinhole { .. } => Vec3::new(0.2, -0.1, 5.0),
        CameraModel::Panoramic { .. } => Vec3::new(0.2, 5.0, 0.3),
    };
    let truth = Pose::from_position_rotvec(p, Vec3::new(0.1, 0.2, -0.1));
    let est = Pose::from_position_rotvec(
        p + Vec3::new(0.05, 0.02, -0.03),
        Vec3::new(0.12, 0.18, -0.1),
    );
    let img = visync_core::reconstruction::predict(model, &truth, &pts).expect("visible");
    let measure = |f: &dyn Fn() -> Option<visync_core::se3::Vec6>| {
        let mut n = 0u64;
        let t0 = Instant::now();
        while t0.elapsed().as_secs_f64() < seconds / 4.0 {
            for _ in 0..1000 {
                black_box(f());
            }
            n += 1000;
        }
        t0.elapsed().as_nanos() as f64 / n as f64
    };
    let fast = measure(&|| reconstruct(black_box(model), black_box(&est), &pts, black_box(&img)));
    let svd =
        measure(&|| reconstruct_svd(black_box(model), black_box(&est), &pts, black_box(&img)));
    let fit =
        measure(&|| reconstruct_fit(black_box(model), black_box(&est), &pts, black_box(&img)).ok());
    (fast, svd, fit)
}

pub fn main(args: BenchArgs) -> anyhow::Result<std::process::ExitCode> {
    let limit = visync_core::scenario::MAX_BODIES;
    anyhow::ensure!(
        args.max_bodies <= limit,
        "--max-bodies {}: at most {limit} (the scenario limit, README \"Scenario files\")",
        args.max_bodies
    );
    // Each case runs for `--seconds`: not for ever, nor for nothing.
    anyhow::ensure!(
        args.seconds > 0.0 && args.seconds <= MAX_SECONDS,
        "--seconds {}: more than 0 and at most {MAX_SECONDS} (each case's measuring time)",
        args.seconds
    );
    anyhow::ensure!(
        (1..=MAX_ROUNDS).contains(&args.rounds),
        "--rounds {}: at least 1 and at most {MAX_ROUNDS}",
        args.rounds
    );
    println!("visync bench — {}", machine_line());
    let mut rounds = Vec::new();
    for i in 1..=args.rounds {
        if args.rounds > 1 {
            println!("  round {i} of {}:", args.rounds);
        }
        rounds.push(round(&args)?);
    }
    let rows = if rounds.len() == 1 {
        rounds.swap_remove(0).rows
    } else {
        summary(&rounds)
    };
    if args.markdown {
        println!("\n| case | result |\n|---|---|");
        for (k, v) in rows {
            println!("| {k} | {v} |");
        }
    }
    Ok(std::process::ExitCode::SUCCESS)
}

/// Each figure of the rounds: its median and range, printed and as rows.
fn summary(rounds: &[Round]) -> Vec<(String, String)> {
    // The figures in the first round's order (every round has the same).
    let mut names: Vec<&str> = vec![];
    for (what, _) in rounds.iter().flat_map(|r| &r.figures) {
        if !names.contains(&what.as_str()) {
            names.push(what);
        }
    }
    println!(
        "  over {} rounds, each figure's median [least – most]:",
        rounds.len()
    );
    let mut rows = vec![];
    for name in names {
        let mut v: Vec<f64> = rounds
            .iter()
            .flat_map(|r| &r.figures)
            .filter(|(w, _)| w == name)
            .map(|&(_, x)| x)
            .collect();
        let median = median(&mut v);
        let n = v.len();
        let line = format!(
            "{} [{} – {}] ({n} rounds)",
            fmt_figure(median),
            fmt_figure(v[0]),
            fmt_figure(v[n - 1])
        );
        println!("    {name}: {line}");
        rows.push((name.to_string(), line));
    }
    rows
}

/// The median of `v` (the mean of the middle two of an even count; NaN
/// if empty), leaving `v` sorted.
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => (v[n / 2 - 1] + v[n / 2]) / 2.0,
    }
}

/// A figure as the rounds print it: ns whole, ratios to two places.
fn fmt_figure(x: f64) -> String {
    if x.abs() >= 100.0 {
        format!("{x:.0}")
    } else {
        format!("{x:.2}")
    }
}

/// The bench once: every case, printed as measured.
fn round(args: &BenchArgs) -> anyhow::Result<Round> {
    let mut out = Round::default();
    for camera in ["pinhole", "panoramic"] {
        let model = random_tree(101, camera, 1);
        let edges = model.edges.len() as f64;
        let mut sim = fresh(&model, u64::MAX / 2);
        let per_step = time_steps(&mut sim, args.seconds, args.steps);
        let cm = model.bodies[1].camera.model;
        let (fast, svd, fit) = reconstruction_ns(&cm, args.seconds);
        let line = format!(
            "{:.0} ns per edge-step (full closed-loop step / edges, 100 edges); reconstruction alone {:.0} ns (normal equations) vs {:.0} ns (SVD pseudo-inverse baseline, {:.1}×)",
            per_step / edges,
            fast,
            svd,
            svd / fast
        );
        println!("  {camera:<9} {line}");
        out.row(
            format!("edge-step, {camera}, 4 features, image reconstruction"),
            line,
        );
        out.figure(format!("{camera} edge-step (ns)"), per_step / edges);
        // The same tree with the pose-fit reconstruction (warm-started
        // Gauss–Newton per edge-step), against the image row just measured.
        let mut fit_model = model.clone();
        fit_model.reconstruction = Reconstruction::PoseFit;
        let mut sim = fresh(&fit_model, u64::MAX / 2);
        let per_step_fit = time_steps(&mut sim, args.seconds, args.steps);
        let line = format!(
            "{:.0} ns per edge-step ({:.2}× image); fit alone {:.0} ns from a 6 cm / 1.6° estimate error ({:.1}× the first-order reconstruction)",
            per_step_fit / edges,
            per_step_fit / per_step,
            fit,
            fit / fast
        );
        println!("  {camera:<9} pose_fit: {line}");
        out.row(
            format!("edge-step, {camera}, 4 features, pose_fit reconstruction"),
            line,
        );
    }
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    println!(
        "  scaling, random leader-following trees (pinhole), steps 0..{} of each, 1 and {threads} threads, every case in turns:",
        scaling::WINDOW
    );
    let sizes: Vec<usize> = std::iter::successors(Some(100usize), |n| n.checked_mul(10))
        .take_while(|&n| n <= args.max_bodies)
        .collect();
    // Where the host runs the threads' cores, before and after the rows.
    let trip = || {
        (threads > 1)
            .then(|| round_trip::nanos(5, ROUND_TRIP_SLICE))
            .flatten()
    };
    let before = trip();
    let random = |n| fresh(&random_tree(n, "pinhole", 7), u64::MAX / 2);
    let measured = scaling::run(&sizes, threads, true, args.seconds, args.steps, random);
    let after = trip();
    let mut first: Option<f64> = None;
    for r in measured {
        let n = r.bodies;
        let per_edge = r.one / (n - 1) as f64;
        let base = *first.get_or_insert(per_edge);
        // The simulation's arrays, counted exactly (`Simulation::footprint`):
        // an RSS difference would undercount (the allocator reuses what
        // other trees freed) and count the model too.
        let mut line = format!(
            "{:>8} bodies: {:>10.3} ms per step, {:>6.0} ns per edge-step ({:.2}× the 10² tree), {:.2} kB of arrays per body",
            n,
            r.one / 1e6,
            per_edge,
            per_edge / base,
            r.bytes as f64 / n as f64 / 1e3
        );
        if n != sizes[0] {
            out.figure(
                format!("{n} bodies, per edge-step (× the 10² tree)"),
                per_edge / base,
            );
        }
        if let (Some(par), Some((ceiling, part_bodies))) = (r.par, r.ceiling) {
            let speedup = r.one / par;
            out.figure(format!("{n} bodies, {threads} threads (speedup)"), speedup);
            out.figure(
                format!("{n} bodies, {threads} trees at once (ceiling)"),
                ceiling,
            );
            let _ = write!(
                line,
                "; {threads} threads: {:.3} ms per step ({speedup:.2}× speedup); {threads} trees of {part_bodies} bodies at once, one a thread: {ceiling:.2}× one alone (the machine's ceiling; the split reaches {:.0}% of it)",
                par / 1e6,
                100.0 * speedup / ceiling
            );
            line.push_str(&placement_tally(&r));
        }
        println!("    {line}");
        out.row(format!("tree of {n} bodies"), line);
    }
    if threads > 1 {
        let line = round_trip::line(before, after);
        println!("  core-to-core round trip of two threads: {line}");
        out.row("core-to-core round trip".into(), line);
        // Where splitting a step starts to pay: the default of `visync run`.
        println!(
            "  small trees, 1 vs {threads} threads, steps 0..{} in turns (the `--threads` default's threshold):",
            scaling::WINDOW
        );
        let small = [10, 30, 100, 300, 1000];
        let small = scaling::run(
            &small,
            threads,
            false,
            args.seconds / 4.0,
            args.steps,
            random,
        );
        // `threads > 1`: every row has its split.
        for (n, one, par) in small.iter().filter_map(|r| Some((r.bodies, r.one, r.par?))) {
            let line = format!(
                "{:>8} bodies: {:.1} µs per step on 1 thread, {:.1} µs on {threads} ({:.2}×)",
                n,
                one / 1e3,
                par / 1e3,
                one / par
            );
            println!("    {line}");
            out.row(format!("tree of {n} bodies, {threads} threads"), line);
        }
    }
    if args.peers {
        let measured = peer_script(args.python.as_deref()).and_then(|(python, script)| {
            let tree = random_tree(peers::BODIES, "pinhole", 7);
            let sim = fresh(&tree, u64::MAX / 2);
            peers::run(&python, &script, sim, args.seconds, args.steps)
        });
        let (measured, core) = measured.context("the peers did not run")?;
        for m in measured {
            let line = format!(
                "{:.0} ns per edge-step; visync's pinhole edge-step of the same tree in the same turns ({:.0} ns) runs at {:.2}× its speed ({core})",
                m.peer_ns,
                m.visync_ns,
                m.peer_ns / m.visync_ns
            );
            println!("  peer {:<6} {line}", m.peer);
            out.row(
                format!("peer: {}, pinhole, {} edges", m.peer, peers::BODIES - 1),
                line,
            );
            out.figure(format!("peer {} (ns)", m.peer), m.peer_ns);
            out.figure(
                format!("visync against peer {} (× its speed)", m.peer),
                m.peer_ns / m.visync_ns,
            );
        }
    }
    Ok(out)
}

/// benches/peers/edge_step.py and the interpreter to run it with
/// (`--python`, else `.venv/bin/python` if it exists, else `python3`).
fn peer_script(
    python: Option<&std::path::Path>,
) -> anyhow::Result<(std::path::PathBuf, std::path::PathBuf)> {
    use anyhow::Context as _;
    let script = [
        "benches/peers/edge_step.py",
        concat!(env!("CARGO_MANIFEST_DIR"), "/../benches/peers/edge_step.py"),
    ]
    .into_iter()
    .map(std::path::PathBuf::from)
    .find(|p| p.exists())
    .context("benches/peers/edge_step.py not found (run from the repository)")?;
    let python = python.map(|p| p.to_path_buf()).unwrap_or_else(|| {
        let venv = std::path::PathBuf::from(".venv/bin/python");
        if venv.exists() {
            venv
        } else {
            "python3".into()
        }
    });
    Ok((python, script))
}

/// The CPU as Linux names it, with its family and model and the first
/// core's caches (a VM's name alone, "AMD EPYC", does not tell one host
/// generation from the next), and the cores.
fn machine_line() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let field = |name: &str| {
        info.lines()
            .find(|l| l.split(':').next().map(str::trim) == Some(name))
            .and_then(|l| l.split(':').nth(1))
            .map(|v| v.trim().to_string())
    };
    let mut cpu = field("model name").unwrap_or_else(|| "unknown CPU".into());
    if let (Some(family), Some(model)) = (field("cpu family"), field("model")) {
        let _ = write!(cpu, " (family {family}, model {model})");
    }
    let caches: Vec<String> = (0..8)
        .map_while(|i| {
            let dir = format!("/sys/devices/system/cpu/cpu0/cache/index{i}");
            let read = |f: &str| {
                Some(
                    std::fs::read_to_string(format!("{dir}/{f}"))
                        .ok()?
                        .trim()
                        .to_string(),
                )
            };
            let (level, kind, size) = (read("level")?, read("type")?, read("size")?);
            let kind = match kind.as_str() {
                "Data" => "d",
                "Instruction" => "i",
                _ => "",
            };
            Some(format!("L{level}{kind} {size}"))
        })
        .collect();
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    if caches.is_empty() {
        format!("{cpu}, {cores} cores")
    } else {
        format!(
            "{cpu}, {cores} cores (core 0's caches: {})",
            caches.join(", ")
        )
    }
}

/// A split row's ratios in the turns of each placement: "; by the
/// core-to-core reading around each turn: near: the split 1.84× in 6
/// turns, the ceiling 1.95× in 7 turns; distant: the split in no turn, …".
fn placement_tally(r: &scaling::Row) -> String {
    let part = |x: Option<(u32, f64)>| {
        x.map_or(" in no turn".into(), |(n, v)| {
            format!(" {v:.2}× in {n} turn{}", if n == 1 { "" } else { "s" })
        })
    };
    let each: Vec<String> = round_trip::Placement::ALL
        .iter()
        .map(|p| {
            let i = p.index();
            format!(
                "{}: the split{}, the ceiling{}",
                p.name(),
                part(r.split_by[i]),
                part(r.ceiling_by[i])
            )
        })
        .collect();
    format!(
        "; by the core-to-core reading around each turn: {}",
        each.join("; ")
    )
}
