//! Body FMUs: one body of a scenario, exactly what one agent runs — its
//! plant (the truth), the renders of the bodies it sees into its camera(s),
//! its observers and its law — wired to the others by the visibility graph.
//!
//! The scenario is embedded (`resources/scenario.toml`) with the body's id
//! (`resources/body.txt`), so the FMU knows every body's feature points and
//! initial pose; at run time it only needs the true poses of the bodies it
//! sees, as inputs. Causal contract (docs/fmu.md): no direct feed-through.
//! The outputs at `t_k` are the state at `t_k` (true pose `g_wi(k)`,
//! estimates `ḡ(k)`) and what the step that ended at `t_k` computed (`V`,
//! errors); `doStep(t_k, h)` renders the targets from the inputs (their
//! poses at `t_k`) with the same noise key as `visync run`, updates the
//! controller and advances observers and plant over `[t_k, t_k + h]`.
//! So a Jacobi master (every FMU steps from the outputs of `t_k`, then all
//! exchange) computes the lockstep of `visync run` bit for bit.

use crate::instance::{Fail, Res};
use crate::model::{read_scenario, rejected, FmuModel, Kind, Opened};
use crate::network::{model_digest, model_identifier, SCENARIO_RESOURCE};
use crate::vars::{twist_unit, Table, VarType};
use crate::xml::{self, Description};
use serde::{Deserialize, Serialize};
use visync_core::features::Frame;
use visync_core::law::Controller;
use visync_core::plant::Plant;
use visync_core::se3::Pose;
use visync_core::sim::{build_controller, build_plant, capture, initial_estimates};
use visync_core::Model;

/// The body's id (decimal) inside `resources/`, beside the scenario.
pub const BODY_RESOURCE: &str = "body.txt";

/// The registry entry: resources holding a scenario and `body.txt`.
pub const KIND: Kind = Kind {
    name: "body",
    open: |guid, res| {
        let dir = res?;
        let id_path = dir.join(BODY_RESOURCE);
        if !id_path.is_file() || !dir.join(SCENARIO_RESOURCE).is_file() {
            return None;
        }
        Some((|| {
            let text = visync_files::read_text(&id_path).map_err(|e| e.to_string())?;
            let id: u32 = text.trim().parse().map_err(|_| {
                format!(
                    "{}: '{}' is not a body id",
                    id_path.display(),
                    text.trim().chars().take(80).collect::<String>()
                )
            })?;
            let model = read_scenario(dir)?;
            let i = body_index(&model, id)?;
            let (_, want) = description(&model, i);
            if want != guid {
                return Err(format!(
                    "GUID mismatch: the instance was asked for {guid}, body {id} of scenario '{}' has {want}",
                    model.name
                ));
            }
            let (table, layout) = table(&model, i);
            Ok(Opened {
                table,
                model: Box::new(Body::new(model, i, layout)?),
            })
        })())
    },
};

/// 0-based index of the body with scenario id `id`.
pub fn body_index(model: &Model, id: u32) -> Result<usize, String> {
    model.body_index(id).ok_or_else(|| {
        format!(
            "scenario '{}' has no body {id} (ids: {})",
            model.name,
            model
                .bodies
                .iter()
                .map(|b| b.id.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        )
    })
}

/// `modelIdentifier` of body `i`: `<scenario>_body<id>`.
pub fn body_identifier(model: &Model, i: usize) -> String {
    format!("{}_body{}", model_identifier(model), model.bodies[i].id)
}

/// Body `i`'s FMU description and GUID.
pub fn description(model: &Model, i: usize) -> (String, String) {
    let (t, _) = table(model, i);
    let id = body_identifier(model, i);
    let desc = format!(
        "visync body {} of scenario '{}' ({} law, h = {} s; model digest {}): its plant, cameras, observers and law",
        model.bodies[i].id,
        model.name,
        model.law.name(),
        model.h,
        model_digest(model)
    );
    xml::model_description(&Description {
        model_name: &id,
        model_identifier: &id,
        description: &desc,
        table: &t,
        experiment: (0.0, Some(model.time(model.steps)), model.h),
    })
}

/// Values per seen body in [`Layout::targets`] and [`Layout::estimates`]:
/// a pose as `Pose::to_array` (p then R row-major).
pub const POSE_LEN: usize = 12;
/// Values per seen body in [`Layout::signals`]: `e_e`, `e_c`, `u`.
pub const SIGNALS_LEN: usize = 18;

/// Value references of a body FMU's variables.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Layout {
    /// `target[j].p[1..3]`, `target[j].R[a,b]` inputs, 12 per seen body.
    pub targets: u32,
    /// `target[j].dropped` Boolean inputs, one per seen body.
    pub dropped: u32,
    /// `p[1..3]`, `R[a,b]` outputs (12), then `r[1..3]`.
    pub pose: u32,
    pub rotvec: u32,
    /// `V[1..6]`.
    pub command: u32,
    /// `target[j].estimate.p[1..3]`, `.R[a,b]`: 12 per seen body.
    pub estimates: u32,
    /// `target[j].e_e[1..6]`, `target[j].e_c[1..6]`, `target[j].u[1..6]`:
    /// [`SIGNALS_LEN`] per seen body.
    pub signals: u32,
    /// `target[j].measured` Boolean outputs.
    pub measured: u32,
    /// `target[j].fit_fallback` Boolean outputs.
    pub fit_fallback: u32,
    /// `step` Integer output.
    pub step: u32,
}

fn pose_vars(t: &mut Table, prefix: &str, input: Option<&Pose>, what: &str) -> u32 {
    let start = input.map(|g| g.to_array());
    let first = t.vector(3, |t, c| {
        let name = format!("{prefix}p[{c}]");
        let d = format!("{what}: position, component {c}");
        match start {
            Some(s) => t.input(name, VarType::Real, s[c - 1], Some("m"), d),
            None => t.output(name, VarType::Real, Some("m"), d),
        }
    });
    t.vector(9, |t, c| {
        let (a, b) = ((c - 1) / 3 + 1, (c - 1) % 3 + 1);
        let name = format!("{prefix}R[{a},{b}]");
        let d = format!("{what}: rotation matrix, row {a}, column {b}");
        match start {
            Some(s) => t.input(name, VarType::Real, s[2 + c], None, d),
            None => t.output(name, VarType::Real, None, d),
        }
    });
    first
}

/// Body `i`'s variable table. Inputs start at the seen bodies' initial
/// poses, so a master that steps before its first exchange still computes
/// step 0 right.
pub fn table(model: &Model, i: usize) -> (Table, Layout) {
    use VarType::*;
    let mut t = Table::default();
    let me = model.bodies[i].id;
    let seen: Vec<usize> = model.edges_of(i).map(|(_, e)| e.target).collect();
    let id = |j: usize| model.bodies[j].id;
    let targets = t.vector(seen.len(), |t, n| {
        let j = seen[n - 1];
        pose_vars(
            t,
            &format!("target[{}].", id(j)),
            Some(&model.bodies[j].initial),
            &format!(
                "True pose g_w{} of body {} (seen by body {me}) at t_k",
                id(j),
                id(j)
            ),
        )
    });
    let dropped = t.vector(seen.len(), |t, n| {
        let j = id(seen[n - 1]);
        t.input(
            format!("target[{j}].dropped"),
            Boolean,
            0.0,
            None,
            format!("Deliver body {j}'s frames invalid (the observer coasts)"),
        )
    });
    let pose = pose_vars(
        &mut t,
        "",
        None,
        &format!("True pose g_w{me} of body {me} at t_k"),
    );
    let rotvec = t.vector(3, |t, c| {
        t.output(
            format!("r[{c}]"),
            Real,
            Some("rad"),
            format!("True attitude of body {me} as a rotation vector, component {c}"),
        )
    });
    let command = t.vector(6, |t, c| {
        t.output(
            format!("V[{c}]"),
            Real,
            Some(twist_unit(c)),
            format!("Body velocity [v; w] of body {me} held over the step that ended at t_k, component {c}"),
        )
    });
    let estimates = t.vector(seen.len(), |t, n| {
        let j = id(seen[n - 1]);
        pose_vars(
            t,
            &format!("target[{j}].estimate."),
            None,
            &format!("Body {me}'s estimate of body {j} (sensor frame) at t_k"),
        )
    });
    let signals = t.vector(seen.len(), |t, n| {
        let j = id(seen[n - 1]);
        t.vector(6, |t, c| {
            t.output(
                format!("target[{j}].e_e[{c}]"),
                Real,
                None,
                format!("Body {me} sees body {j}: reconstructed estimation error e_e of the step that ended at t_k, component {c}"),
            )
        });
        t.vector(6, |t, c| {
            t.output(
                format!("target[{j}].e_c[{c}]"),
                Real,
                None,
                format!("Body {me} sees body {j}: control error e_c of the step that ended at t_k, component {c}"),
            )
        });
        t.vector(6, |t, c| {
            t.output(
                format!("target[{j}].u[{c}]"),
                Real,
                None,
                format!("Body {me} sees body {j}: observer input u of the step that ended at t_k, component {c}"),
            )
        })
    });
    let measured = t.vector(seen.len(), |t, n| {
        let j = id(seen[n - 1]);
        t.output(
            format!("target[{j}].measured"),
            Boolean,
            None,
            format!("Body {me} sees body {j}: a valid frame entered the step that ended at t_k"),
        )
    });
    let fit_fallback = t.vector(seen.len(), |t, n| {
        let j = id(seen[n - 1]);
        t.output(
            format!("target[{j}].fit_fallback"),
            Boolean,
            None,
            format!("Body {me} sees body {j}: the pose_fit reconstruction of the step that ended at t_k fell back to first order"),
        )
    });
    let step = t.output(
        "step",
        Integer,
        None,
        "Steps k taken (the state is at t = k h)",
    );
    (
        t,
        Layout {
            targets,
            dropped,
            pose,
            rotvec,
            command,
            estimates,
            signals,
            measured,
            fit_fallback,
            step,
        },
    )
}

/// The run-time state of one body.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Body {
    layout: Layout,
    model: Model,
    i: usize,
    plant: Plant,
    controller: Controller,
    k: u64,
    /// `V(k-1)`: what the plant held over the step that ended at `t_k`.
    last_command: visync_core::se3::Vec6,
}

impl Body {
    /// Body `i` at step 0, as `Simulation::new` builds it: the step-0
    /// frames from the scenario's initial poses (for the pose-fit start),
    /// the initial estimates, the controller.
    pub fn new(model: Model, i: usize, layout: Layout) -> Result<Self, String> {
        let initial: Vec<Pose> = model.bodies.iter().map(|b| b.initial).collect();
        let first: Vec<Frame> = model
            .edges_of(i)
            .map(|(e, ed)| capture(&model, e, &initial[i], &initial[ed.target], 0))
            .collect();
        let est = initial_estimates(&model, i, &initial, &first).map_err(|e| e.to_string())?;
        let mut controller = build_controller(&model, i, est);
        let plant = build_plant(&model, i);
        // As `Simulation::new`: the step-0 update once before step 0 (the
        // laws with memory, e.g. the V_d derivative of (5.16), see it twice).
        if let Some(v) = plant.velocity() {
            controller.measure_own_velocity(v);
        }
        controller.update(model.time(0), &first);
        Ok(Body {
            layout,
            plant,
            controller,
            model,
            i,
            k: 0,
            last_command: Default::default(),
        })
    }

    /// This step's frames: each seen body rendered into my camera from its
    /// input pose (or invalid when dropped), noise keyed like `visync run`.
    fn frames(&self, vals: &[f64]) -> Result<Vec<Frame>, String> {
        let l = &self.layout;
        let me = self.plant.pose();
        let mut out = vec![];
        for (n, (e, ed)) in self.model.edges_of(self.i).enumerate() {
            if vals[l.dropped as usize + n] != 0.0 {
                out.push(Frame::Invalid);
                continue;
            }
            // Step 0 is at the scenario's initial poses, which every body
            // FMU embeds: no exchange is needed (and masters such as fmpy's
            // simulate_ssp step once before their first exchange).
            let g = if self.k == 0 {
                self.model.bodies[ed.target].initial
            } else {
                let at = l.targets as usize + POSE_LEN * n;
                let mut a = [0.0; POSE_LEN];
                a.copy_from_slice(&vals[at..at + POSE_LEN]);
                Pose::from_array(&a)
            };
            if !g.is_finite() {
                return Err(format!(
                    "target[{}] pose is not finite",
                    self.model.bodies[ed.target].id
                ));
            }
            out.push(capture(&self.model, e, me, &g, self.k));
        }
        Ok(out)
    }
}

impl FmuModel for Body {
    fn setup(&mut self, start: f64) -> Res {
        if start != 0.0 {
            return rejected(format!(
                "startTime = {start}: a body FMU runs its scenario from t = 0"
            ));
        }
        Ok(())
    }

    fn outputs(&mut self, vals: &mut [f64]) {
        let l = &self.layout;
        let g = self.plant.pose();
        let p = l.pose as usize;
        vals[p..p + POSE_LEN].copy_from_slice(&g.to_array());
        vals[l.rotvec as usize..l.rotvec as usize + 3].copy_from_slice(g.rotvec().as_slice());
        vals[l.command as usize..l.command as usize + 6]
            .copy_from_slice(self.last_command.as_slice());
        let c = &self.controller;
        for (n, (g, s)) in c.estimates().iter().zip(c.signals()).enumerate() {
            let e = l.estimates as usize + POSE_LEN * n;
            vals[e..e + POSE_LEN].copy_from_slice(&g.to_array());
            let q = l.signals as usize + SIGNALS_LEN * n;
            vals[q..q + 6].copy_from_slice(s.e_e.as_slice());
            vals[q + 6..q + 12].copy_from_slice(s.e_c.as_slice());
            vals[q + 12..q + 18].copy_from_slice(s.u.as_slice());
            let after_a_step = |b: bool| if b && self.k > 0 { 1.0 } else { 0.0 };
            vals[l.measured as usize + n] = after_a_step(s.measured);
            vals[l.fit_fallback as usize + n] = after_a_step(s.fit_fallback);
        }
        vals[l.step as usize] = self.k as f64;
    }

    /// design.md §5 for one body: frames at `t_k` from the inputs, `update`
    /// (the law's `V(k)`, the observers' `u(k)`), then observers and plant
    /// over the step. A non-finite result is discarded, the state kept.
    fn step(&mut self, vals: &[f64], _t: f64, h: f64) -> Res {
        let hs = self.model.h;
        if (h - hs).abs() > 1e-9 * hs {
            return rejected(format!(
                "communicationStepSize = {h}: a body FMU steps exactly the scenario's h = {hs} (the bodies exchange poses every step)"
            ));
        }
        let frames = self.frames(vals).map_err(Fail::Rejected)?;
        let (plant, controller) = (self.plant.clone(), self.controller.clone());
        let t = self.model.time(self.k);
        let c = &mut self.controller;
        // Dynamic plants: the body's own velocity is a proprioceptive measurement.
        if let Some(v) = self.plant.velocity() {
            c.measure_own_velocity(v);
        }
        c.update(t, &frames);
        c.advance_observers(hs);
        let v = c.command();
        self.plant.advance(&v, hs);
        let finite = v.iter().all(|x| x.is_finite())
            && self.plant.pose().is_finite()
            && self.plant.pose().rotvec().iter().all(|x| x.is_finite())
            && c.estimates().iter().all(|g| g.is_finite())
            && c.signals()
                .iter()
                .all(|s| s.e_e.iter().chain(s.e_c.iter()).all(|x| x.is_finite()));
        if !finite {
            self.plant = plant;
            self.controller = controller;
            return Err(Fail::Discard(format!(
                "step {} gives a non-finite pose, estimate or command; body {} keeps its state at t = {t}",
                self.k, self.model.bodies[self.i].id
            )));
        }
        self.last_command = v;
        self.k += 1;
        Ok(())
    }

    fn time(&self) -> Option<f64> {
        Some(self.model.time(self.k))
    }
}
