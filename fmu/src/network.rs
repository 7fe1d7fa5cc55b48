//! Network FMUs: the whole closed loop of one scenario (embedded as
//! `resources/scenario.toml`), run by the core's [`Simulation`]. One
//! `doStep` of size `n h` is exactly `n` calls of `Simulation::step()`.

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
}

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
        "Norm of the stacked error x (x_a or x_p, SPEC §6) of the last evaluated step",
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
    (
        t,
        Layout {
            leader_v,
            leader_override,
            bodies,
            x_norm,
            edges,
            step,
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

    pub fn outputs(&self, l: &Layout, vals: &mut [f64]) {
        let mut i = l.bodies as usize;
        for g in self.sim.poses() {
            let r = g.rotvec();
            vals[i..i + 3].copy_from_slice(g.p.as_slice());
            vals[i + 3..i + 6].copy_from_slice(r.as_slice());
            i += 6;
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
        let v = if vals[l.leader_override as usize] != 0.0 {
            let i = l.leader_v as usize;
            Some(Vec6::from_column_slice(&vals[i..i + 6]))
        } else {
            None
        };
        self.sim.set_leader_velocity(v);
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
