//! `visync run`: the in-process simulator front end (the embedded default).

use crate::plots::{self, Series};
use crate::record::{RecordOptions, Recorder, Snapshot};
use anyhow::Context;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use visync_core::se3::Pose;
use visync_core::{Model, Simulation, Summary};

#[derive(clap::Args)]
pub struct RunArgs {
    /// Scenario file (TOML).
    pub scenario: PathBuf,
    /// Output directory (default `out/<scenario name>/`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Skip the PNG figures.
    #[arg(long)]
    pub no_plots: bool,
    /// Samples kept for the recording and figures (evenly spaced steps).
    #[arg(long, default_value_t = 1000)]
    pub samples: usize,
    /// Threads that share each step's per-body work (bit-identical results
    /// for every count). Default: every core for networks of at least
    /// `AUTO_THREADS_MIN_EDGES` edges, 1 below.
    #[arg(long)]
    pub threads: Option<usize>,
    #[command(flatten)]
    pub live: crate::record::LiveArgs,
}

/// Smallest network (edges) that `visync run` splits over every core by
/// default: below it, waking the simulation's workers twice a step costs
/// more than they save (measured with `visync bench --threads`,
/// BENCHMARKS.md "Persistent workers": not re-measured on a loaded machine).
pub const AUTO_THREADS_MIN_EDGES: usize = 1000;

/// The default thread count of a run (see [`RunArgs::threads`]).
pub fn default_threads(edges: usize) -> usize {
    if edges >= AUTO_THREADS_MIN_EDGES {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        1
    }
}

/// Read and validate a scenario file.
pub fn load_model(path: &Path) -> anyhow::Result<Model> {
    load_model_text(path).map(|(m, _)| m)
}

/// Read and validate a scenario file; the model and the text it came from.
pub fn load_model_text(path: &Path) -> anyhow::Result<(Model, String)> {
    let text = crate::input::read_text(path)?;
    let model = Model::from_toml(&text, &path.display().to_string())?;
    Ok((model, text))
}

pub struct RunOptions {
    pub progress: bool,
    pub plots: bool,
    pub samples: usize,
    /// Threads per step (`None`: [`default_threads`]).
    pub threads: Option<usize>,
    pub record: RecordOptions,
}

/// Run a model to its end (or divergence, or `stop`), writing `run.mcap`,
/// figures and `summary.json` into `out`. `before_step` runs before every
/// step (campaign events). The recording is closed on every path.
pub fn simulate(
    model: Model,
    out: &Path,
    opts: &RunOptions,
    stop: &AtomicBool,
    before_step: &mut dyn FnMut(&mut Simulation) -> anyhow::Result<()>,
) -> anyhow::Result<Summary> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let t0 = std::time::Instant::now();
    let threads = opts
        .threads
        .unwrap_or_else(|| default_threads(model.edges.len()));
    let mut sim = Simulation::new(model)?;
    sim.set_threads(threads);
    let mut recorder = Recorder::create(&out.join("run.mcap"), sim.model(), &opts.record)?;
    let mut series = Series::new(sim.model());
    let steps = sim.model().steps;
    let stride = sample_stride(steps, opts.samples);
    let bar = progress_bar(
        steps,
        opts.progress,
        "{spinner} [{elapsed_precise}] {wide_bar} {pos}/{len} steps ({eta})",
    );

    let mut aborted = None;
    let loop_result = (|| -> anyhow::Result<()> {
        sample(&sim, &mut recorder, &mut series)?;
        while !sim.is_done() {
            if stop.load(Ordering::Relaxed) {
                aborted = Some(format!(
                    "interrupted at step {} (t = {:.3} s)",
                    sim.step_index(),
                    sim.time()
                ));
                break;
            }
            before_step(&mut sim)?;
            if sim.step().is_err() {
                break; // divergence: recorded in the simulation and the summary
            }
            let k = sim.step_index();
            if k.is_multiple_of(stride) || k == steps {
                sample(&sim, &mut recorder, &mut series)?;
            }
            if k.is_multiple_of(1024) {
                bar.set_position(k);
            }
        }
        Ok(())
    })();
    bar.finish_and_clear();
    if sim.divergence().is_some() {
        // Keep the state the run diverged in.
        let _ = sample(&sim, &mut recorder, &mut series);
    }
    let finished = recorder.finish();
    if let Err(e) = &loop_result {
        aborted = Some(format!("{e:#}"));
    }
    let mut summary = Summary::of(&sim, "inproc", t0.elapsed().as_secs_f64());
    summary.aborted = aborted;
    std::fs::write(
        out.join("summary.json"),
        serde_json::to_string_pretty(&summary)?,
    )
    .with_context(|| format!("cannot write {}", out.join("summary.json").display()))?;
    loop_result?;
    finished.context("closing run.mcap")?;
    // An interrupted run ends now: the recording and summary are written.
    if opts.plots && !stop.load(Ordering::Relaxed) {
        if let Err(e) = plots::write_all(out, sim.model(), &series) {
            eprintln!("warning: figures not written: {e:#}");
        }
    }
    Ok(summary)
}

/// Steps between two recorded samples of a `steps`-step run that keeps
/// about `samples` (every front records steps 0, each multiple of it, and
/// the last).
pub fn sample_stride(steps: u64, samples: usize) -> u64 {
    (steps / samples.max(1) as u64).max(1)
}

fn sample(sim: &Simulation, recorder: &mut Recorder, series: &mut Series) -> anyhow::Result<()> {
    let poses: Vec<Pose> = sim.poses().copied().collect();
    let edges = Snapshot::edge_samples(sim);
    let snap = Snapshot {
        step: sim.step_index(),
        time: sim.time(),
        poses: &poses,
        edges: &edges,
        x_norm: visync_core::metrics::x_norm_squared_of(sim.edge_signals().iter()).sqrt(),
    };
    series.push(&snap);
    recorder.record(&snap)
}

/// The progress bar of every command: `len` units drawn on stderr with
/// `template` (indicatif's), hidden when disabled or stderr is no terminal.
pub fn progress_bar(len: u64, enabled: bool, template: &str) -> ProgressBar {
    if !enabled || !std::io::stderr().is_terminal() {
        return ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::hidden());
    }
    let bar = ProgressBar::new(len);
    bar.set_style(ProgressStyle::with_template(template).expect("valid template"));
    bar
}

/// The table printed at the end of a run.
pub fn summary_table(s: &Summary) -> String {
    let mut t = format!(
        "{} ({} law, {} steps of h = {} s, {:.3} s wall)\n",
        s.scenario, s.law, s.steps, s.h, s.wall_time_s
    );
    t.push_str(
        "  edge      final θ [deg]   final ‖p−d‖ [m]   θ settle [s]   p settle [s]   coasted\n",
    );
    for e in &s.edges {
        let fmt_opt = |v: Option<f64>, f: &dyn Fn(f64) -> String| v.map_or("—".to_string(), f);
        t.push_str(&format!(
            "  {:>2} → {:<3}  {:>13.3e}   {:>15}   {:>12.3}   {:>12}   {:>7}\n",
            e.observer,
            e.target,
            e.final_rotation_error_rad.to_degrees(),
            fmt_opt(e.final_position_error_m, &|v| format!("{v:.3e}")),
            e.rotation_settle_s,
            fmt_opt(e.position_settle_s, &|v| format!("{v:.3}")),
            e.unmeasured_steps
        ));
    }
    if s.edges.iter().any(|e| e.fit_fallbacks > 0) {
        let f: Vec<String> = s
            .edges
            .iter()
            .map(|e| format!("{}→{}: {}", e.observer, e.target, e.fit_fallbacks))
            .collect();
        t.push_str(&format!(
            "  pose-fit fallbacks to first order: {}\n",
            f.join(", ")
        ));
    }
    t.push_str(&format!(
        "  ‖x‖_L2 = {:.6}   final ‖x‖ = {:.3e}   diverged: {}\n  final_state_sha256 = {}\n",
        s.l2_error_norm, s.final_error_norm, s.diverged, s.final_state_sha256
    ));
    t.push_str(&format!(
        "  idealised: {}\n",
        if s.idealised.is_empty() {
            "none".to_string()
        } else {
            s.idealised.join(", ")
        }
    ));
    if let Some(d) = &s.divergence {
        t.push_str(&format!("  divergence: {d}\n"));
    }
    if let Some(a) = &s.aborted {
        t.push_str(&format!("  aborted: {a}\n"));
    }
    t
}

/// Bytes of `run.mcap` per edge and recorded step, about: 470 for the
/// pinhole trees of `visync bench` (a 200-step run of 10⁴ bodies, every
/// step recorded: 892 MB).
const RECORDED_BYTES_PER_EDGE: f64 = 470.0;

/// Recordings above this many bytes (about) get a warning first.
const LARGE_RECORDING_BYTES: f64 = 1e9;

/// The warning for a recording of about a gigabyte or more: for a large
/// network the recording, not the step, sets the pace (recording a step of
/// 10⁴ bodies costs 5–10 steps; BENCHMARKS.md, session 15), so `--samples`
/// is the knob, and `--threads` shows only with few samples.
pub fn large_recording(model: &Model, samples: usize) -> Option<String> {
    let stride = sample_stride(model.steps, samples);
    // Step 0, each multiple of the stride, and the last.
    let recorded = model.steps / stride + 1 + u64::from(!model.steps.is_multiple_of(stride));
    let bytes = recorded as f64 * model.edges.len() as f64 * RECORDED_BYTES_PER_EDGE;
    (bytes >= LARGE_RECORDING_BYTES).then(|| {
        format!(
            "warning: recording {recorded} steps of {} edges: run.mcap of about {:.1} GB, \
             and recording them takes longer than the steps; `--samples N` records fewer",
            model.edges.len(),
            bytes / 1e9
        )
    })
}

pub fn main(args: RunArgs) -> anyhow::Result<ExitCode> {
    let model = load_model(&args.scenario)?;
    let out = args
        .out
        .unwrap_or_else(|| PathBuf::from("out").join(&model.name));
    if let Some(w) = large_recording(&model, args.samples) {
        eprintln!("{w}");
    }
    let stop = crate::cancel::on_ctrl_c();
    let opts = RunOptions {
        progress: true,
        plots: !args.no_plots,
        samples: args.samples,
        threads: args.threads,
        record: args.live.options(),
    };
    let summary = simulate(model, &out, &opts, &stop, &mut |_| Ok(()))?;
    print!("{}", summary_table(&summary));
    println!("  output: {}", out.display());
    Ok(if summary.aborted.is_some() {
        ExitCode::from(crate::cancel::INTERRUPTED)
    } else if summary.diverged {
        eprintln!(
            "error: {}",
            summary.divergence.as_deref().unwrap_or("diverged")
        );
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_recording_of_a_gigabyte_or_more_is_announced_with_its_size_and_knob() {
        // 3 000 bodies, 1 000 steps: every step recorded is ≈ 1.4 GB.
        let tree = visync_core::tree::random_tree(3000, "pinhole", 7);
        let w = large_recording(&tree, 1000).expect("a warning");
        assert!(
            w.contains("1001 steps of 2999 edges")
                && w.contains("1.4 GB")
                && w.contains("--samples"),
            "{w}"
        );
        // A tenth of the samples: ≈ 0.14 GB.
        assert_eq!(large_recording(&tree, 100), None);
        let text = std::fs::read_to_string("../models/ch4_pose.toml").unwrap();
        let ch4 = Model::from_toml(&text, "ch4_pose.toml").unwrap();
        assert_eq!(large_recording(&ch4, 1000), None);
        assert_eq!(large_recording(&ch4, usize::MAX), None);
    }
}
