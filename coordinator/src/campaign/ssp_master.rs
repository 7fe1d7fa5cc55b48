//! The `ssp` backend: the case exported as an SSP (`visync fmu ssp`: one
//! body FMU per body, wired by the visibility graph), unpacked and run by
//! a Jacobi master through the FMI 2.0 C ABI, as any SSP tool would.
//!
//! The master knows the archive only through the standard's metadata: the
//! components and connections of `SystemStructure.ssd`, and each FMU's
//! GUID, `modelIdentifier` and value references from its
//! `modelDescription.xml`, by the names docs/fmu.md documents.
//!
//! Per step k (design.md §5 lockstep): read every body's outputs at t_k
//! (pose, estimates), copy every connected output to its input, set the
//! inputs of step k's events, then `fmi2DoStep(t_k, h)` on every body
//! (Jacobi: all from the values of t_k); after the step each body's
//! outputs carry step k's signals (`V(k)`, `e_e`, `e_c`, `measured`), which
//! complete step k's telemetry for the core's `Aggregator`. The last
//! state K is evaluated by one more step (its signals give x(K), as
//! `visync run`'s final evaluation does), so the experiment has no stop time.

use super::events::{Action, Event};
use super::fmu_master::{pose_names, vec6_names};
use super::master::{interrupted, Fold};
use super::plan::Case;
use anyhow::{bail, Context};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use visync_agents::protocol::{EdgeTelemetry, Telemetry, WirePose};
use visync_core::law::EdgeSignals;
use visync_core::se3::{Pose, Vec6};
use visync_core::{Model, Summary};
use visync_fmu::import::{self, Ssd, VarKind};

/// One body FMU of the SSP and the value references the master uses.
struct Body {
    name: String,
    fmu: import::Slave,
    /// `p[1..3]`, `R[a,b]`, then per seen body j `target[j].estimate.*`.
    state_vrs: Vec<u32>,
    state: Vec<f64>,
    /// `V[1..6]`, then per seen body `target[j].e_e[1..6]`, `.e_c`, `.u`.
    signal_vrs: Vec<u32>,
    signals: Vec<f64>,
    /// `target[j].measured` of every seen body, then `target[j].fit_fallback`.
    measured_vrs: Vec<u32>,
    measured: Vec<bool>,
    /// `target[j].dropped`, per seen body (drop_edge/restore_edge events).
    dropped_vrs: Vec<u32>,
    /// Connected outputs read at t_k (any the SSD names as a start).
    out_vrs: Vec<u32>,
    outs: Vec<f64>,
    /// Connected inputs: (input vr, source body, index in its `outs`).
    ins: Vec<(u32, usize, usize)>,
    in_vals: Vec<f64>,
}

/// Why an event cannot reach the body FMUs, or `None` when it can.
fn unsupported(a: &Action) -> Option<&'static str> {
    match a {
        Action::EdgeDropped { .. } => None,
        Action::LeaderVelocity(_) => {
            Some("leader_velocity/leader_profile: a body FMU has no leader velocity input")
        }
        Action::PixelStd(_) => {
            Some("pixel_noise: a body FMU has no pixel noise input (the scenario's is embedded)")
        }
        Action::KillAgent { .. }
        | Action::RestartAgent { .. }
        | Action::PauseAgent { .. }
        | Action::ResumeAgent { .. } => Some("agent process events need `backend = \"agents\"`"),
        Action::EstimateError { .. } => Some("estimate_error needs `backend = \"inproc\"`"),
    }
}

/// Refuse, before anything runs, the events the body FMUs do not expose
/// as inputs (only `target[j].dropped` is one).
pub fn check_events(case: &Case) -> anyhow::Result<()> {
    for (n, ev) in case.events.iter().enumerate() {
        if let Some(why) = unsupported(&ev.action) {
            bail!(
                "case {}: event {} (step {}, t = {} s) cannot run on the `ssp` backend: {why}; \
                 the ssp backend takes drop_edge and restore_edge only",
                case.name,
                n + 1,
                ev.step,
                case.model.time(ev.step)
            );
        }
    }
    Ok(())
}

/// Write the case's SSP into `out`, unpack it and instantiate its FMUs.
fn open(case: &Case, out: &Path) -> anyhow::Result<Vec<Body>> {
    let model = &case.model;
    let ssp_file = out.join(format!("{}.ssp", model.name));
    let (_, library) = crate::fmu::library(None)?;
    visync_fmu::ssp::write_ssp(&ssp_file, model, case.scenario_toml.as_bytes(), &library)
        .with_context(|| format!("cannot write {}", ssp_file.display()))?;
    let dir = out.join("ssp");
    import::unzip(&ssp_file, &dir)?;
    let ssd_path = dir.join("SystemStructure.ssd");
    let text = std::fs::read_to_string(&ssd_path)
        .with_context(|| format!("{}: no SystemStructure.ssd", ssp_file.display()))?;
    let ssd = Ssd::parse(
        &text,
        &format!("{}: SystemStructure.ssd", ssp_file.display()),
    )?;

    // Component `body<id>` is body id (docs/fmu.md); in body order.
    let mut bodies = vec![];
    for b in &model.bodies {
        let name = format!("body{}", b.id);
        let Some((_, source)) = ssd.components.iter().find(|(n, _)| *n == name) else {
            bail!(
                "{}: SystemStructure.ssd has no component {name}",
                ssp_file.display()
            );
        };
        let fmu_file = dir.join(source);
        let md = import::unpack(&fmu_file, &dir.join(&name))?;
        let seen: Vec<u32> = model
            .edges_of(
                model
                    .bodies
                    .iter()
                    .position(|x| x.id == b.id)
                    .expect("own body"),
            )
            .map(|(_, e)| model.bodies[e.target].id)
            .collect();
        let mut state = pose_names("");
        let mut signal = vec6_names("", "V");
        for j in &seen {
            let t = format!("target[{j}].");
            state.extend(pose_names(&format!("{t}estimate.")));
            signal.extend(vec6_names(&t, "e_e"));
            signal.extend(vec6_names(&t, "e_c"));
            signal.extend(vec6_names(&t, "u"));
        }
        let state_vrs = md.vrs(state, VarKind::Real)?;
        let signal_vrs = md.vrs(signal, VarKind::Real)?;
        let measured_vrs = md.vrs(
            seen.iter()
                .map(|j| format!("target[{j}].measured"))
                .chain(seen.iter().map(|j| format!("target[{j}].fit_fallback"))),
            VarKind::Boolean,
        )?;
        let dropped_vrs = md.vrs(
            seen.iter().map(|j| format!("target[{j}].dropped")),
            VarKind::Boolean,
        )?;
        let fmu = import::Slave::open(&dir.join(&name), &md, &name)?;
        bodies.push((
            md,
            Body {
                name,
                fmu,
                state: vec![0.0; state_vrs.len()],
                state_vrs,
                signals: vec![0.0; signal_vrs.len()],
                signal_vrs,
                measured: vec![false; measured_vrs.len()],
                measured_vrs,
                dropped_vrs,
                out_vrs: vec![],
                outs: vec![],
                ins: vec![],
                in_vals: vec![],
            },
        ));
    }
    // The wiring is the SSD's connections.
    let names: Vec<String> = bodies.iter().map(|(_, b)| b.name.clone()).collect();
    let index = |n: &str| names.iter().position(|b| b == n);
    for c in &ssd.connections {
        let (Some(s), Some(d)) = (index(&c.start_element), index(&c.end_element)) else {
            bail!(
                "{}: connection {}.{} -> {}.{} names an unknown component",
                ssp_file.display(),
                c.start_element,
                c.start_connector,
                c.end_element,
                c.end_connector
            );
        };
        let out_vr = bodies[s].0.vr(&c.start_connector, VarKind::Real)?;
        let in_vr = bodies[d].0.vr(&c.end_connector, VarKind::Real)?;
        let src = &mut bodies[s].1;
        let slot = match src.out_vrs.iter().position(|&v| v == out_vr) {
            Some(p) => p,
            None => {
                src.out_vrs.push(out_vr);
                src.outs.push(0.0);
                src.out_vrs.len() - 1
            }
        };
        let dst = &mut bodies[d].1;
        dst.ins.push((in_vr, s, slot));
        dst.in_vals.push(0.0);
    }
    let mut bodies: Vec<Body> = bodies.into_iter().map(|(_, b)| b).collect();
    for b in &mut bodies {
        // No stop time: the final state's evaluation is one step past it.
        b.fmu.setup_experiment(0.0, None)?;
        b.fmu.enter_initialization_mode()?;
        b.fmu.exit_initialization_mode()?;
    }
    Ok(bodies)
}

/// Step k's telemetry of every body: state read at t_k, signals after
/// `fmi2DoStep(t_k, h)`.
fn telemetry(model: &Model, bodies: &[Body]) -> Vec<Telemetry> {
    let six = |v: &[f64]| Vec6::from_column_slice(&v[..6]);
    bodies
        .iter()
        .enumerate()
        .map(|(i, b)| {
            let mut pose: WirePose = [0.0; 12];
            pose.copy_from_slice(&b.state[..12]);
            let edges = model
                .edges_of(i)
                .enumerate()
                .map(|(n, (_, ed))| {
                    let mut estimate: WirePose = [0.0; 12];
                    estimate.copy_from_slice(&b.state[12 * (n + 1)..12 * (n + 2)]);
                    let s = 6 + 18 * n;
                    let seen = b.measured.len() / 2;
                    let signals = EdgeSignals {
                        e_e: six(&b.signals[s..]),
                        e_c: six(&b.signals[s + 6..]),
                        u: six(&b.signals[s + 12..]),
                        measured: b.measured[n],
                        fit_fallback: b.measured[seen + n],
                    };
                    let target = model.bodies[ed.target].id;
                    EdgeTelemetry::new(target, &Pose::from_array(&estimate), &signals)
                })
                .collect();
            let pose = Pose::from_array(&pose);
            Telemetry::new(model.bodies[i].id, &pose, &six(&b.signals), edges)
        })
        .collect()
}

/// Set the inputs of one event on the observer's FMU (before its step).
fn apply(model: &Model, bodies: &mut [Body], ev: &Event) -> anyhow::Result<()> {
    if let Action::EdgeDropped { edge, dropped } = ev.action {
        let ed = &model.edges[edge];
        let n = model
            .edges_of(ed.observer)
            .position(|(e, _)| e == edge)
            .context("edge of its observer")?;
        let b = &mut bodies[ed.observer];
        b.fmu.set_boolean(&[b.dropped_vrs[n]], &[dropped])?;
    }
    Ok(())
}

/// One Jacobi step: outputs at t_k, exchange, every body steps.
fn step(bodies: &mut [Body], t: f64, h: f64) -> anyhow::Result<()> {
    for b in bodies.iter_mut() {
        b.fmu.get_real(&b.out_vrs, &mut b.outs)?;
    }
    for d in 0..bodies.len() {
        for (n, &(_, s, slot)) in bodies[d].ins.iter().enumerate() {
            let v = bodies[s].outs[slot];
            bodies[d].in_vals[n] = v;
        }
        let b = &mut bodies[d];
        let vrs: Vec<u32> = b.ins.iter().map(|i| i.0).collect();
        b.fmu.set_real(&vrs, &b.in_vals)?;
    }
    for b in bodies.iter_mut() {
        b.fmu.do_step(t, h)?;
        b.fmu.get_real(&b.signal_vrs, &mut b.signals)?;
        b.fmu.get_boolean(&b.measured_vrs, &mut b.measured)?;
    }
    Ok(())
}

/// Write, unpack and run the case's SSP into `out`.
pub fn run(case: &Case, out: &Path, stop: &AtomicBool) -> anyhow::Result<Summary> {
    let model = &case.model;
    check_events(case)?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut bodies = open(case, out)?;
    // As `fmu_master`: the run, not the export and unzip.
    let mut fold = Fold::new(case, out, "ssp")?;
    let mut aborted = None;
    let mut next = 0;
    let result = (|| -> anyhow::Result<()> {
        for k in 0..=model.steps {
            if stop.load(Ordering::Relaxed) {
                aborted = Some(interrupted(case, k));
                break;
            }
            for b in bodies.iter_mut() {
                b.fmu.get_real(&b.state_vrs, &mut b.state)?;
            }
            while next < case.events.len() && case.events[next].step <= k {
                apply(model, &mut bodies, &case.events[next])?;
                next += 1;
            }
            step(&mut bodies, model.time(k), model.h)?;
            if fold.push(case, k, telemetry(model, &bodies))? {
                break;
            }
        }
        for b in bodies.iter_mut() {
            b.fmu.terminate()?;
        }
        Ok(())
    })();
    fold.finish(case, out, aborted, result)
}
