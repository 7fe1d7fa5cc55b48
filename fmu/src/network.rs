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

use crate::vars::{twist_unit, Table, VarType};
use serde::{Deserialize, Serialize};
use visync_core::se3::Vec6;
use visync_core::{Model, Simulation};

/// File name of the embedded scenario inside `resources/`.
pub const SCENARIO_RESOURCE: &str = "scenario.toml";

/// Value references of a network FMU's variables.
#[derive(Clone, Debug)]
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
    pub sim: Simulation,
}

impl Network {
    pub fn new(model: Model) -> Result<Self, String> {
        Ok(Network {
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

    /// `n` simulation steps with the inputs held (outputs are read lazily).
    pub fn step(&mut self, l: &Layout, vals: &[f64], n: u64) -> Result<(), String> {
        self.apply_inputs(l, vals);
        let mut result = Ok(());
        for _ in 0..n {
            if let Err(e) = self.sim.step() {
                result = Err(e.to_string());
                break;
            }
        }
        result
    }
}
