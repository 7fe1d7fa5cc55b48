//! Network FMUs: the whole closed loop of one scenario (embedded as
//! `resources/scenario.toml`), run by the core's [`Simulation`]. One
//! `doStep` of size `n h` is exactly `n` calls of `Simulation::step()`.
//!
//! Fault inputs (leader velocity, dropped edges, pixel noise) act from the
//! `doStep` after they are set, like a campaign event at that step. The
//! outputs at a communication point `t_k` are the state at k (true poses,
//! estimates) and what step k computes from it with the inputs set now
//! (signals, commands: [`Simulation::evaluate_current_step`]), so a master
//! reading them every step has everything `visync run` folds into its
//! metrics and fingerprint.

use crate::instance::{Fail, Res};
use crate::model::{read_scenario, rejected, FmuModel, Kind, Opened};
use crate::vars::{twist_unit, Table, VarType};
use crate::xml::{self, Description};
use serde::{Deserialize, Serialize};
use sha2::Digest;
use visync_core::se3::Vec6;
use visync_core::{Model, Simulation};

/// File name of the embedded scenario inside `resources/`.
pub const SCENARIO_RESOURCE: &str = "scenario.toml";

/// At most this many scenario steps in one `fmi2DoStep`: a call returns
/// within a bounded time (about a second for a few bodies) whatever size a
/// master asks for.
pub const MAX_STEPS_PER_CALL: u64 = 100_000;

/// The registry entry: any GUID with a scenario in the resources (and no
/// `body.txt`, see [`crate::body`]); the GUID must be the scenario's.
pub const KIND: Kind = Kind {
    name: "network",
    open: |guid, res| {
        let dir = res?;
        if !dir.join(SCENARIO_RESOURCE).is_file() {
            return None;
        }
        Some((|| {
            let model = read_scenario(dir)?;
            let (_, want) = description(&model);
            if want != guid {
                return Err(format!(
                    "GUID mismatch: the instance was asked for {guid}, the FMU's scenario '{}' has {want}",
                    model.name
                ));
            }
            let (table, layout) = table(&model);
            Ok(Opened {
                table,
                model: Box::new(Network::new(model, layout)?),
            })
        })())
    },
};

/// A digest of the validated scenario for descriptions: any change of the
/// embedded scenario changes the GUID, not only a change of the interface.
/// Its postcard encoding (f64 as their bytes), not a type's `Debug` text.
pub fn model_digest(model: &Model) -> String {
    let bytes = postcard::to_stdvec(model).unwrap_or_default();
    let digest = sha2::Sha256::digest(&bytes);
    visync_core::summary::hex(&digest[..8])
}

/// A network FMU's description and GUID for a validated scenario.
pub fn description(model: &Model) -> (String, String) {
    let (t, _) = table(model);
    let id = model_identifier(model);
    let desc = format!(
        "visync network {}: the closed loop of scenario '{}' ({} law, {} bodies, h = {} s; model digest {})",
        id,
        model.name,
        model.law.name(),
        model.bodies.len(),
        model.h,
        model_digest(model)
    );
    xml::model_description(&Description {
        model_name: &model.name,
        model_identifier: &id,
        description: &desc,
        table: &t,
        experiment: (0.0, Some(model.time(model.steps)), model.h),
    })
}

/// Value references of a network FMU's variables.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Layout {
    pub leader_v: u32,
    pub leader_override: u32,
    /// `body<i>.p[1]`; each body has `p[1..3]` then `r[1..3]`.
    pub bodies: u32,
    pub x_norm: u32,
    /// `edge[e].theta` then `edge[e].position_error`, per edge.
    pub edges: u32,
    pub step: u32,
    /// `edge[e].dropped` Boolean inputs, one per edge.
    pub edge_dropped: u32,
    /// `noise.pixel_std` Real input.
    pub pixel_std: u32,
    /// `body<i>.R[a,b]`: 9 per body, row-major.
    pub rotations: u32,
    /// `body<i>.V[1..6]`: the command `V_wi(k)`, 6 per body.
    pub commands: u32,
    /// `edge[e].estimate.p[1..3]`, `edge[e].estimate.R[a,b]`: `ḡ(k)` as
    /// `Pose::to_array` (p then R row-major), 12 per edge.
    pub estimates: u32,
    /// `edge[e].e_e[1..6]`, `edge[e].e_c[1..6]`, `edge[e].u[1..6]`: 18 per edge.
    pub signals: u32,
    /// `edge[e].measured` Boolean outputs, one per edge.
    pub measured: u32,
    /// `edge[e].fit_fallback` Boolean outputs, one per edge.
    pub fit_fallback: u32,
}

/// Values per edge in [`Layout::estimates`] and [`Layout::signals`].
pub const ESTIMATE_LEN: usize = 12;
pub const SIGNALS_LEN: usize = 18;

/// `modelIdentifier` of a scenario: its name as a C identifier.
pub fn model_identifier(model: &Model) -> String {
    let mut s: String = model
        .name
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    if !s.starts_with(|c: char| c.is_ascii_alphabetic()) {
        s.insert_str(0, "visync_");
    }
    s
}

pub fn table(model: &Model) -> (Table, Layout) {
    use VarType::*;
    let mut t = Table::default();
    let leader_v = t.vector(6, |t, k| {
        t.input(
            format!("leader.V[{k}]"),
            Real,
            0.0,
            Some(twist_unit(k)),
            format!("Leader body velocity [v; w] used when leader.override is true, component {k}"),
        )
    });
    let leader_override = t.input(
        "leader.override",
        Boolean,
        0.0,
        None,
        "Replace the leader's velocity profile by leader.V",
    );
    let mut bodies = 0;
    for b in &model.bodies {
        let role = if b.gains.is_none() {
            "leader"
        } else {
            "follower"
        };
        for (c, axis) in ["x", "y", "z"].iter().enumerate() {
            let vr = t.output(
                format!("body{}.p[{}]", b.id, c + 1),
                Real,
                Some("m"),
                format!(
                    "True position of body {} ({role}) in the world, {axis}",
                    b.id
                ),
            );
            if bodies == 0 && c == 0 {
                bodies = vr;
            }
        }
        for (c, axis) in ["x", "y", "z"].iter().enumerate() {
            t.output(
                format!("body{}.r[{}]", b.id, c + 1),
                Real,
                Some("rad"),
                format!(
                    "True attitude of body {} as a rotation vector, {axis}",
                    b.id
                ),
            );
        }
    }
    let x_norm = t.output(
        "x_norm",
        Real,
        None,
        "Norm of the stacked error x (x_a or x_p, design.md §6) of the last evaluated step",
    );
    let mut edges = x_norm + 1;
    for (e, ed) in model.edges.iter().enumerate() {
        let (i, j) = (model.bodies[ed.observer].id, model.bodies[ed.target].id);
        let vr = t.output(
            format!("edge[{}].theta", e + 1),
            Real,
            Some("rad"),
            format!("Body {i} sees body {j}: true rotation error, angle of R_{i}{j}"),
        );
        if e == 0 {
            edges = vr;
        }
        t.output(
            format!("edge[{}].position_error", e + 1),
            Real,
            Some("m"),
            format!("Body {i} sees body {j}: true position error |p_{i}{j} - d_{i}{j}|"),
        );
    }
    let step = t.output(
        "step",
        Integer,
        None,
        "Steps k taken (the state is at t = k h)",
    );
    // Appended after the first interface so its value references stay.
    let edge_name = |e: usize| {
        let ed = &model.edges[e];
        (model.bodies[ed.observer].id, model.bodies[ed.target].id)
    };
    let n_edges = model.edges.len();
    let edge_dropped = t.vector(n_edges, |t, e| {
        let (i, j) = edge_name(e - 1);
        t.input(
            format!("edge[{e}].dropped"),
            Boolean,
            0.0,
            None,
            format!("Body {i} sees body {j}: deliver its frames invalid (the observer coasts)"),
        )
    });
    let pixel_std = t.input(
        "noise.pixel_std",
        Real,
        model.noise.pixel_std,
        None,
        "Standard deviation of the pixel noise added to every image (image units)",
    );
    t.range(Some(0.0), None);
    let rotations = t.vector(model.bodies.len(), |t, n| {
        let id = model.bodies[n - 1].id;
        t.vector(9, |t, c| {
            let (a, b) = ((c - 1) / 3 + 1, (c - 1) % 3 + 1);
            t.output(
                format!("body{id}.R[{a},{b}]"),
                Real,
                None,
                format!("True attitude of body {id}: rotation matrix R_w{id}, row {a}, column {b}"),
            )
        })
    });
    let commands = t.vector(model.bodies.len(), |t, n| {
        let id = model.bodies[n - 1].id;
        t.vector(6, |t, c| {
            t.output(
                format!("body{id}.V[{c}]"),
                Real,
                Some(twist_unit(c)),
                format!("Body velocity [v; w] of body {id} commanded for this step, component {c}"),
            )
        })
    });
    let estimates = t.vector(n_edges, |t, e| {
        let (i, j) = edge_name(e - 1);
        let first = t.vector(3, |t, c| {
            t.output(
                format!("edge[{e}].estimate.p[{c}]"),
                Real,
                Some("m"),
                format!("Body {i}'s estimate of body {j} (sensor frame): position, component {c}"),
            )
        });
        t.vector(9, |t, c| {
            let (a, b) = ((c - 1) / 3 + 1, (c - 1) % 3 + 1);
            t.output(
                format!("edge[{e}].estimate.R[{a},{b}]"),
                Real,
                None,
                format!(
                    "Body {i}'s estimate of body {j} (sensor frame): rotation, row {a}, column {b}"
                ),
            )
        });
        first
    });
    let signals = t.vector(n_edges, |t, e| {
        let (i, j) = edge_name(e - 1);
        let first = t.vector(6, |t, c| {
            t.output(
                format!("edge[{e}].e_e[{c}]"),
                Real,
                None,
                format!("Body {i} sees body {j}: reconstructed estimation error e_e of this step, component {c}"),
            )
        });
        t.vector(6, |t, c| {
            t.output(
                format!("edge[{e}].e_c[{c}]"),
                Real,
                None,
                format!("Body {i} sees body {j}: control error e_c of this step, component {c}"),
            )
        });
        t.vector(6, |t, c| {
            t.output(
                format!("edge[{e}].u[{c}]"),
                Real,
                None,
                format!("Body {i} sees body {j}: observer input u of this step, component {c}"),
            )
        });
        first
    });
    let measured = t.vector(n_edges, |t, e| {
        let (i, j) = edge_name(e - 1);
        t.output(
            format!("edge[{e}].measured"),
            Boolean,
            None,
            format!("Body {i} sees body {j}: a valid frame enters this step"),
        )
    });
    let fit_fallback = t.vector(n_edges, |t, e| {
        let (i, j) = edge_name(e - 1);
        t.output(
            format!("edge[{e}].fit_fallback"),
            Boolean,
            None,
            format!(
                "Body {i} sees body {j}: the pose_fit reconstruction falls back to first order this step"
            ),
        )
    });
    (
        t,
        Layout {
            leader_v,
            leader_override,
            bodies,
            x_norm,
            edges,
            step,
            edge_dropped,
            pixel_std,
            rotations,
            commands,
            estimates,
            signals,
            measured,
            fit_fallback,
        },
    )
}

/// The run-time state: the simulator itself.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Network {
    layout: Layout,
    pub sim: Simulation,
}

impl Network {
    pub fn new(model: Model, layout: Layout) -> Result<Self, String> {
        Ok(Network {
            layout,
            sim: Simulation::new(model).map_err(|e| e.to_string())?,
        })
    }

    /// Hand the fault inputs to the simulation: they act on the coming
    /// step (and on the outputs that preview it).
    pub fn apply_inputs(&mut self, l: &Layout, vals: &[f64]) {
        let v = if vals[l.leader_override as usize] != 0.0 {
            let i = l.leader_v as usize;
            Some(Vec6::from_column_slice(&vals[i..i + 6]))
        } else {
            None
        };
        self.sim.set_leader_velocity(v);
        for e in 0..self.sim.model().edges.len() {
            self.sim
                .set_edge_dropped(e, vals[l.edge_dropped as usize + e] != 0.0);
        }
        self.sim.set_pixel_std(vals[l.pixel_std as usize]);
    }

    /// Outputs at the current communication point (call after
    /// [`Network::apply_inputs`], so the preview sees the inputs).
    pub fn outputs(&self, l: &Layout, vals: &mut [f64]) {
        let mut i = l.bodies as usize;
        let mut rot = l.rotations as usize;
        for g in self.sim.poses() {
            let r = g.rotvec();
            vals[i..i + 3].copy_from_slice(g.p.as_slice());
            vals[i + 3..i + 6].copy_from_slice(r.as_slice());
            i += 6;
            // `to_array` is p then R row-major: the fingerprint's order.
            vals[rot..rot + 9].copy_from_slice(&g.to_array()[3..]);
            rot += 9;
        }
        let controllers = self.sim.evaluate_current_step();
        let (mut cmd, mut est, mut sig, mut meas) = (
            l.commands as usize,
            l.estimates as usize,
            l.signals as usize,
            l.measured as usize,
        );
        let mut fallback = l.fit_fallback as usize;
        for c in &controllers {
            vals[cmd..cmd + 6].copy_from_slice(c.command().as_slice());
            cmd += 6;
            for (g, s) in c.estimates().iter().zip(c.signals()) {
                vals[est..est + ESTIMATE_LEN].copy_from_slice(&g.to_array());
                est += ESTIMATE_LEN;
                vals[sig..sig + 6].copy_from_slice(s.e_e.as_slice());
                vals[sig + 6..sig + 12].copy_from_slice(s.e_c.as_slice());
                vals[sig + 12..sig + 18].copy_from_slice(s.u.as_slice());
                sig += SIGNALS_LEN;
                vals[meas] = if s.measured { 1.0 } else { 0.0 };
                meas += 1;
                vals[fallback] = if s.fit_fallback { 1.0 } else { 0.0 };
                fallback += 1;
            }
        }
        vals[l.x_norm as usize] = self.sim.metrics().final_error_norm();
        for (e, err) in self.sim.edge_errors().iter().enumerate() {
            vals[l.edges as usize + 2 * e] = err.rotation;
            vals[l.edges as usize + 2 * e + 1] = err.position;
        }
        vals[l.step as usize] = self.sim.step_index() as f64;
    }
}

impl FmuModel for Network {
    fn setup(&mut self, start: f64) -> Res {
        if start != 0.0 {
            return rejected(format!(
                "startTime = {start}: a network FMU runs its scenario from t = 0"
            ));
        }
        Ok(())
    }

    fn outputs(&mut self, vals: &mut [f64]) {
        // Outputs preview the coming step, which sees the inputs.
        let l = self.layout.clone();
        self.apply_inputs(&l, vals);
        Network::outputs(self, &l, vals)
    }

    /// `h / h_scenario` simulation steps with the inputs held.
    fn step(&mut self, vals: &[f64], _t: f64, h: f64) -> Res {
        let hs = self.sim.model().h;
        let steps = (h / hs).round();
        if steps > MAX_STEPS_PER_CALL as f64 {
            return rejected(format!(
                "communicationStepSize = {h} is {steps:e} steps of h = {hs}: at most {MAX_STEPS_PER_CALL} per fmi2DoStep"
            ));
        }
        if steps < 1.0 || (steps * hs - h).abs() > 1e-6 * hs {
            return rejected(format!(
                "communicationStepSize = {h} is not a positive integer multiple of the scenario's h = {hs}"
            ));
        }
        let l = self.layout.clone();
        self.apply_inputs(&l, vals);
        for _ in 0..steps as u64 {
            if let Err(e) = self.sim.step() {
                return Err(Fail::Stopped(format!("the simulation stopped: {e}")));
            }
        }
        Ok(())
    }

    fn time(&self) -> Option<f64> {
        Some(self.sim.time())
    }
}
