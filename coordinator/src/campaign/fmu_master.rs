//! The `fmu` backend: the case's network FMU (what `visync fmu network`
//! writes) driven through the FMI 2.0 C ABI as a co-simulation master
//! would, one `fmi2DoStep` of the scenario's h per step (design.md §5).
//!
//! Per step k: the events of step k become FMU inputs, the outputs at
//! `t_k` (state at k and what step k computes from it) become one
//! `Telemetry` record per body, folded by the agents' `Aggregator` into
//! the same metrics and fingerprint as `visync run`; then `fmi2DoStep(t_k, h)`.

use super::events::{Action, Event};
use super::fmi2::Slave;
use super::plan::Case;
use crate::plots::{self, Series};
use crate::record::{RecordOptions, Recorder, TelemetryFeed};
use anyhow::{bail, Context};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use visync_agents::aggregate::Aggregator;
use visync_agents::protocol::{EdgeTelemetry, Telemetry, WirePose};
use visync_core::{Model, Summary};
use visync_fmu::network::{self, Layout, ESTIMATE_LEN, SIGNALS_LEN};

/// Value references read at every communication point, in the order
/// [`Outputs::telemetry`] takes them apart.
struct Outputs {
    reals: Vec<u32>,
    booleans: Vec<u32>,
    real_vals: Vec<f64>,
    bool_vals: Vec<bool>,
}

/// Reals per body: `p[1..3]`, `R[a,b]` (a [`WirePose`]) then `V[1..6]`.
const BODY_REALS: usize = 12 + 6;
/// Reals per edge: the estimate then `e_e`, `e_c`, `u`.
const EDGE_REALS: usize = ESTIMATE_LEN + SIGNALS_LEN;

impl Outputs {
    fn new(model: &Model, l: &Layout) -> Outputs {
        let mut reals = vec![];
        for i in 0..model.bodies.len() as u32 {
            reals.extend((0..3).map(|c| l.bodies + 6 * i + c));
            reals.extend((0..9).map(|c| l.rotations + 9 * i + c));
            reals.extend((0..6).map(|c| l.commands + 6 * i + c));
        }
        for e in 0..model.edges.len() as u32 {
            reals.extend(
                (0..ESTIMATE_LEN as u32).map(|c| l.estimates + ESTIMATE_LEN as u32 * e + c),
            );
            reals.extend((0..SIGNALS_LEN as u32).map(|c| l.signals + SIGNALS_LEN as u32 * e + c));
        }
        // `measured` of every edge, then `fit_fallback` of every edge.
        let n = model.edges.len() as u32;
        let booleans: Vec<u32> = (0..n)
            .map(|e| l.measured + e)
            .chain((0..n).map(|e| l.fit_fallback + e))
            .collect();
        Outputs {
            real_vals: vec![0.0; reals.len()],
            bool_vals: vec![false; booleans.len()],
            reals,
            booleans,
        }
    }

    fn read(&mut self, fmu: &mut Slave) -> anyhow::Result<()> {
        fmu.get_real(&self.reals, &mut self.real_vals)?;
        fmu.get_boolean(&self.booleans, &mut self.bool_vals)
    }

    /// The values read as the telemetry each body would publish at step k.
    fn telemetry(&self, model: &Model, k: u64) -> Vec<Telemetry> {
        let edge_base = BODY_REALS * model.bodies.len();
        let arr = |from: usize| -> [f64; 6] {
            let mut a = [0.0; 6];
            a.copy_from_slice(&self.real_vals[from..from + 6]);
            a
        };
        (0..model.bodies.len())
            .map(|i| {
                let b = BODY_REALS * i;
                let mut pose: WirePose = [0.0; 12];
                pose.copy_from_slice(&self.real_vals[b..b + 12]);
                let edges = model
                    .edges_of(i)
                    .map(|(e, ed)| {
                        let x = edge_base + EDGE_REALS * e;
                        let mut estimate: WirePose = [0.0; 12];
                        estimate.copy_from_slice(&self.real_vals[x..x + ESTIMATE_LEN]);
                        let s = x + ESTIMATE_LEN;
                        EdgeTelemetry {
                            target: model.bodies[ed.target].id,
                            estimate,
                            e_e: arr(s),
                            e_c: arr(s + 6),
                            u: arr(s + 12),
                            measured: self.bool_vals[e],
                            fit_fallback: self.bool_vals[model.edges.len() + e],
                        }
                    })
                    .collect();
                Telemetry {
                    body: model.bodies[i].id,
                    time: model.time(k),
                    pose,
                    command: arr(b + 12),
                    edges,
                }
            })
            .collect()
    }
}

/// Set the FMU inputs of one event (they act on the next `fmi2DoStep`).
fn apply(fmu: &mut Slave, l: &Layout, ev: &Event) -> anyhow::Result<()> {
    match &ev.action {
        Action::LeaderVelocity(Some(v)) => {
            let vrs: Vec<u32> = (0..6).map(|c| l.leader_v + c).collect();
            fmu.set_real(&vrs, v.as_slice())?;
            fmu.set_boolean(&[l.leader_override], &[true])
        }
        Action::LeaderVelocity(None) => fmu.set_boolean(&[l.leader_override], &[false]),
        Action::EdgeDropped { edge, dropped } => {
            fmu.set_boolean(&[l.edge_dropped + *edge as u32], &[*dropped])
        }
        Action::PixelStd(s) => fmu.set_real(&[l.pixel_std], &[*s]),
        // Rejected when the campaign is planned (`events::resolve`).
        Action::Agent { .. } => bail!("agent process events need the `agents` backend"),
        Action::EstimateError { .. } => bail!("estimate_error events need the `inproc` backend"),
    }
}

/// Write, unzip, instantiate and run the case's network FMU into `out`.
pub fn run(case: &Case, out: &Path, stop: &AtomicBool) -> anyhow::Result<Summary> {
    let model = &case.model;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let id = network::model_identifier(model);
    let fmu_file = out.join(format!("{id}.fmu"));
    let guid = crate::fmu::write_network(model, case.scenario_toml.as_bytes(), None, &fmu_file)?;
    let dir = out.join("fmu");
    let _ = std::fs::remove_dir_all(&dir);
    let archive = std::fs::File::open(&fmu_file)
        .with_context(|| format!("cannot open {}", fmu_file.display()))?;
    zip::ZipArchive::new(archive)
        .and_then(|mut z| z.extract(&dir))
        .with_context(|| format!("cannot unzip {} into {}", fmu_file.display(), dir.display()))?;
    // A master takes the GUID from the description it ships with.
    let md = std::fs::read_to_string(dir.join("modelDescription.xml"))
        .with_context(|| format!("{}: no modelDescription.xml", fmu_file.display()))?;
    if !md.contains(&format!("guid=\"{guid}\"")) {
        bail!(
            "{}: modelDescription.xml does not carry GUID {guid}",
            fmu_file.display()
        );
    }
    let (_, layout) = network::table(model);

    let t0 = std::time::Instant::now();
    let mut fmu = Slave::instantiate(&dir, &id, &guid, &case.name, &fmu_file)?;
    fmu.setup_experiment(0.0, Some(model.time(model.steps)))?;
    fmu.enter_initialization_mode()?;
    fmu.exit_initialization_mode()?;

    let mut recorder = Recorder::create(&out.join("run.mcap"), model, &RecordOptions::default())?;
    let mut series = Series::new(model);
    let stride = (model.steps / case.samples.max(1) as u64).max(1);
    let mut outputs = Outputs::new(model, &layout);
    let mut agg = Aggregator::new(model.clone());
    let mut aborted = None;
    let mut next = 0;
    let mut feed = TelemetryFeed::default();
    let result = (|| -> anyhow::Result<()> {
        for k in 0..=model.steps {
            if stop.load(Ordering::Relaxed) {
                aborted = Some(format!(
                    "interrupted at step {k} (t = {:.3} s)",
                    model.time(k)
                ));
                break;
            }
            // An event at step k acts before step k: set before the outputs
            // at t_k (which preview step k) and before its doStep.
            while next < case.events.len() && case.events[next].step <= k {
                apply(&mut fmu, &layout, &case.events[next])?;
                next += 1;
            }
            outputs.read(&mut fmu)?;
            let ts = outputs.telemetry(model, k);
            let mut done = vec![];
            for t in ts {
                done.extend(agg.push(k, t));
            }
            let Ok([rec]) = <[_; 1]>::try_from(done) else {
                bail!("step {k}: the FMU outputs did not complete one step record");
            };
            let last = agg.is_finished();
            let keep = k.is_multiple_of(stride) || k == model.steps || last;
            feed.push(model, rec, last, keep, |snap| {
                series.push(snap);
                recorder.record(snap)
            })?;
            // The end, or a divergence at k (the FMU would refuse the step).
            if agg.is_finished() {
                break;
            }
            fmu.do_step(model.time(k), model.h)?;
        }
        fmu.terminate()
    })();
    let finished = recorder.finish();
    if let Err(e) = &result {
        aborted = Some(format!("{e:#}"));
    }
    let mut summary = agg.summary(t0.elapsed().as_secs_f64(), aborted);
    summary.front = "fmu".into();
    let path = out.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(&summary)?)
        .with_context(|| format!("cannot write {}", path.display()))?;
    result?;
    finished.context("closing run.mcap")?;
    if case.figures {
        if let Err(e) = plots::write_all(out, model, &series) {
            eprintln!("warning: figures not written: {e:#}");
        }
    }
    Ok(summary)
}
