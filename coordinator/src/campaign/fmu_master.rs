//! The `fmu` backend: the case's network FMU (what `visync fmu network`
//! writes) driven through the FMI 2.0 C ABI as a co-simulation master
//! would, one `fmi2DoStep` of the scenario's h per step (design.md §5).
//!
//! Per step k: the events of step k become FMU inputs, the outputs at
//! `t_k` (state at k and what step k computes from it) become one
//! `Telemetry` record per body, folded by the core's `Aggregator` into
//! the same metrics and fingerprint as `visync run`; then `fmi2DoStep(t_k, h)`.
//!
//! Like any importer it takes the GUID, the `modelIdentifier` and every
//! value reference from the FMU's `modelDescription.xml`, by the variable
//! names docs/fmu.md documents (`body<i>.p[c]`, `edge[e].estimate.R[a,b]`…).

use super::events::{Action, Event};
use super::master::{interrupted, Fold};
use super::plan::Case;
use anyhow::{bail, Context};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use visync_agents::protocol::{EdgeTelemetry, Telemetry, WirePose};
use visync_core::law::EdgeSignals;
use visync_core::se3::{Pose, Vec6};
use visync_core::{Model, Summary};
use visync_fmu::import::{self, ModelDescription, Slave, VarKind};
use visync_fmu::network;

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

/// Values per edge: the estimate `p[1..3]`, `R[a,b]`.
const ESTIMATE_LEN: usize = 12;
/// Signals per edge: `e_e[1..6]`, `e_c[1..6]`, `u[1..6]`.
const SIGNALS_LEN: usize = 18;

/// `<prefix>p[1..3]` then `<prefix>R[a,b]` row-major: a [`WirePose`].
pub fn pose_names(prefix: &str) -> Vec<String> {
    let mut n: Vec<String> = (1..=3).map(|c| format!("{prefix}p[{c}]")).collect();
    for a in 1..=3 {
        n.extend((1..=3).map(|b| format!("{prefix}R[{a},{b}]")));
    }
    n
}

/// `<prefix><what>[1..6]`.
pub fn vec6_names(prefix: &str, what: &str) -> Vec<String> {
    (1..=6).map(|c| format!("{prefix}{what}[{c}]")).collect()
}

/// The network FMU's inputs, by name.
struct Inputs {
    leader_v: Vec<u32>,
    leader_override: u32,
    /// `edge[e].dropped`, in `model.edges` order.
    edge_dropped: Vec<u32>,
    pixel_std: u32,
}

impl Inputs {
    fn new(model: &Model, md: &ModelDescription) -> import::Result<Inputs> {
        Ok(Inputs {
            leader_v: md.vrs(vec6_names("leader.", "V"), VarKind::Real)?,
            leader_override: md.vr("leader.override", VarKind::Boolean)?,
            edge_dropped: md.vrs(
                (1..=model.edges.len()).map(|e| format!("edge[{e}].dropped")),
                VarKind::Boolean,
            )?,
            pixel_std: md.vr("noise.pixel_std", VarKind::Real)?,
        })
    }
}

impl Outputs {
    /// Edges are numbered `edge[1..]` in `model.edges` order (sorted by
    /// observer, docs/fmu.md).
    fn new(model: &Model, md: &ModelDescription) -> import::Result<Outputs> {
        let mut names = vec![];
        for b in &model.bodies {
            let p = format!("body{}.", b.id);
            names.extend(pose_names(&p));
            names.extend(vec6_names(&p, "V"));
        }
        for e in 1..=model.edges.len() {
            let p = format!("edge[{e}].");
            names.extend(pose_names(&format!("{p}estimate.")));
            for s in ["e_e", "e_c", "u"] {
                names.extend(vec6_names(&p, s));
            }
        }
        let reals = md.vrs(names, VarKind::Real)?;
        // `measured` of every edge, then `fit_fallback` of every edge.
        let n = model.edges.len();
        let booleans = md.vrs(
            (1..=n)
                .map(|e| format!("edge[{e}].measured"))
                .chain((1..=n).map(|e| format!("edge[{e}].fit_fallback"))),
            VarKind::Boolean,
        )?;
        Ok(Outputs {
            real_vals: vec![0.0; reals.len()],
            bool_vals: vec![false; booleans.len()],
            reals,
            booleans,
        })
    }

    fn read(&mut self, fmu: &mut Slave) -> anyhow::Result<()> {
        fmu.get_real(&self.reals, &mut self.real_vals)?;
        Ok(fmu.get_boolean(&self.booleans, &mut self.bool_vals)?)
    }

    /// The values read as the telemetry each body would publish at step k.
    fn telemetry(&self, model: &Model) -> Vec<Telemetry> {
        let edge_base = BODY_REALS * model.bodies.len();
        let arr = |from: usize| Vec6::from_column_slice(&self.real_vals[from..from + 6]);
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
                        let signals = EdgeSignals {
                            e_e: arr(s),
                            e_c: arr(s + 6),
                            u: arr(s + 12),
                            measured: self.bool_vals[e],
                            fit_fallback: self.bool_vals[model.edges.len() + e],
                        };
                        let target = model.bodies[ed.target].id;
                        EdgeTelemetry::new(target, &Pose::from_array(&estimate), &signals)
                    })
                    .collect();
                let pose = Pose::from_array(&pose);
                Telemetry::new(model.bodies[i].id, &pose, &arr(b + 12), edges)
            })
            .collect()
    }
}

/// Set the FMU inputs of one event (they act on the next `fmi2DoStep`).
fn apply(fmu: &mut Slave, l: &Inputs, ev: &Event) -> anyhow::Result<()> {
    match &ev.action {
        Action::LeaderVelocity(Some(v)) => {
            fmu.set_real(&l.leader_v, v.as_slice())?;
            fmu.set_boolean(&[l.leader_override], &[true])?;
        }
        Action::LeaderVelocity(None) => fmu.set_boolean(&[l.leader_override], &[false])?,
        Action::EdgeDropped { edge, dropped } => {
            fmu.set_boolean(&[l.edge_dropped[*edge]], &[*dropped])?;
        }
        Action::PixelStd(s) => fmu.set_real(&[l.pixel_std], &[*s])?,
        // An FMU is reached through its inputs only: the other events are
        // rejected when the campaign is planned (`events::resolve`).
        other => bail!("the fmu backend has no input for `{}` events", other.name()),
    }
    Ok(())
}

/// Write, unzip, instantiate and run the case's network FMU into `out`.
pub fn run(case: &Case, out: &Path, stop: &AtomicBool) -> anyhow::Result<Summary> {
    let model = &case.model;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let id = network::model_identifier(model);
    let fmu_file = out.join(format!("{id}.fmu"));
    let guid = crate::fmu::write_network(model, case.scenario_toml.as_bytes(), None, &fmu_file)?;
    let dir = out.join("fmu");
    // A master takes the GUID and the value references from the
    // description it ships with.
    let md = import::unpack(&fmu_file, &dir)?;
    if md.guid != guid {
        bail!(
            "{}: modelDescription.xml carries GUID {}, the exporter wrote {guid}",
            fmu_file.display(),
            md.guid
        );
    }
    let inputs = Inputs::new(model, &md)?;
    let mut outputs = Outputs::new(model, &md)?;

    let mut fold = Fold::new(case, out, "fmu")?;
    let mut fmu = Slave::open(&dir, &md, &case.name)?;
    fmu.setup_experiment(0.0, Some(model.time(model.steps)))?;
    fmu.enter_initialization_mode()?;
    fmu.exit_initialization_mode()?;

    let mut aborted = None;
    let mut next = 0;
    let result = (|| -> anyhow::Result<()> {
        for k in 0..=model.steps {
            if stop.load(Ordering::Relaxed) {
                aborted = Some(interrupted(case, k));
                break;
            }
            // An event at step k acts before step k: set before the outputs
            // at t_k (which preview step k) and before its doStep.
            while next < case.events.len() && case.events[next].step <= k {
                apply(&mut fmu, &inputs, &case.events[next])?;
                next += 1;
            }
            outputs.read(&mut fmu)?;
            // The end, or a divergence at k (the FMU would refuse the step).
            if fold.push(case, k, outputs.telemetry(model))? {
                break;
            }
            fmu.do_step(model.time(k), model.h)?;
        }
        Ok(fmu.terminate()?)
    })();
    fold.finish(case, out, aborted, result)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("visync-import-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(d.join("binaries").join(visync_fmu::package::platform())).unwrap();
        d
    }

    fn err(r: import::Result<Slave>) -> String {
        r.err().expect("an error").to_string()
    }

    #[test]
    #[cfg(all(target_os = "linux", target_arch = "x86_64"))] // borrows the system libm
    fn a_missing_or_foreign_library_names_the_fmu_and_the_fix() {
        let d = tmp("foreign");
        let fmu = Path::new("/cases/x/net.fmu");
        let e = err(Slave::instantiate(&d, "net", "{g}", "i", fmu));
        assert!(e.contains("/cases/x/net.fmu: no binary"), "{e}");
        // A real shared library without the FMI entry points.
        let so = d
            .join("binaries")
            .join(visync_fmu::package::platform())
            .join("net.so");
        std::fs::copy("/lib/x86_64-linux-gnu/libm.so.6", &so).unwrap();
        let e = err(Slave::instantiate(&d, "net", "{g}", "i", fmu));
        assert!(
            e.contains("/cases/x/net.fmu: the FMU library has no fmi2Instantiate"),
            "{e}"
        );
        assert!(e.contains("cargo build --release -p visync-fmu"), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn non_ok_statuses_name_the_function_and_carry_the_fmu_log() {
        let lib = std::env::current_exe()
            .unwrap()
            .parent()
            .and_then(Path::parent)
            .unwrap()
            .join("libvisync_fmu.so");
        assert!(
            lib.is_file(),
            "{}: run `cargo build --release -p visync-fmu`",
            lib.display()
        );
        let text = include_str!("../../../models/ch4_pose.toml");
        let model = Model::from_toml(text, "ch4_pose.toml").unwrap();
        let d = tmp("status");
        let fmu = d.join("ch4_pose.fmu");
        let guid = crate::fmu::write_network(&model, text.as_bytes(), Some(lib), &fmu).unwrap();
        let dir = d.join("unzipped");
        let md = import::unpack(&fmu, &dir).unwrap();
        assert_eq!(md.guid, guid);
        assert_eq!(md.model_identifier, "ch4_pose");
        // Every name the master reads is in the description.
        Outputs::new(&model, &md).unwrap();
        Inputs::new(&model, &md).unwrap();
        let e = err(Slave::instantiate(&dir, "ch4_pose", "{0-1-2}", "i", &fmu));
        assert!(e.contains("ch4_pose.fmu: fmi2Instantiate failed"), "{e}");
        assert!(e.contains("GUID mismatch"), "{e}");
        let mut s = Slave::open(&dir, &md, "i").unwrap();
        s.setup_experiment(0.0, None).unwrap();
        s.enter_initialization_mode().unwrap();
        s.exit_initialization_mode().unwrap();
        let e = s.do_step(1.0, 1e-3).unwrap_err().to_string();
        assert!(
            e.contains("ch4_pose.fmu: fmi2DoStep(t = 1, h = 0.001) returned fmi2Error"),
            "{e}"
        );
        assert!(e.contains("the FMU is at t = 0"), "{e}");
        s.do_step(0.0, 1e-3).unwrap();
        drop(s);
        let _ = std::fs::remove_dir_all(&d);
    }
}
