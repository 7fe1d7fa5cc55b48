//! `VisyncAgent`: one body's visual motion observer and synchronisation law
//! with one visible target (Assumptions 1/2, `|N_i| = 1`), over the core's
//! [`Controller`].
//!
//! Causal contract (docs/fmu.md): the master sets the target's image
//! `f(t_k)` and `measurement_valid` and calls `doStep(t_k, h)`. The step runs
//! design.md §5 steps 2–3: `V(k)` and `u(k)` from the estimate at `t_k` and the
//! image, then the observer to `t_{k+1}`. After the step, `V` is `V(k)`, the
//! body velocity the plant must hold over `[t_k, t_k + h]`; `norm_e_e`,
//! `norm_e_c` are the signals at `t_k`; `estimate.*` is `ḡ(t_{k+1})`.

use crate::instance::{Fail, Res};
use crate::model::{FmuModel, Kind, Opened};
use crate::vars::{twist_unit, Table, VarType};
use crate::xml::{self, Description};
use serde::{Deserialize, Serialize};
use visync_core::features::{Frame, Image};
use visync_core::law::Controller;
use visync_core::scenario::{
    BodySpec, CameraKind, CameraSpec, EdgeSpec, GainsSpec, LawName, LawSpec, MountSpec,
    ScenarioFile, SimulationSpec,
};
use visync_core::se3::{Pose, Vec3};
use visync_core::sim::build_controller;

pub const MODEL_NAME: &str = "VisyncAgent";
/// Feature points of the target an agent FMU takes at most.
pub const MAX_POINTS: usize = 8;

const TETRAHEDRON: [[f64; 3]; 4] = [
    [0.0, 0.0, 1.0],
    [0.9428, 0.0, -0.3333],
    [-0.4714, 0.8165, -0.3333],
    [-0.4714, -0.8165, -0.3333],
];

/// The registry entry: the agent's GUID is fixed (no resources).
pub const KIND: Kind = Kind {
    name: MODEL_NAME,
    open: |guid, _| {
        (guid == description().1).then(|| {
            let (table, layout) = table();
            Ok(Opened {
                table,
                model: Box::new(Agent::new(layout)),
            })
        })
    },
};

/// The agent FMU's description and GUID (the same for every agent).
pub fn description() -> (String, String) {
    let (t, _) = table();
    xml::model_description(&Description {
        model_name: MODEL_NAME,
        model_identifier: MODEL_NAME,
        description: "visync agent: one body's visual motion observer and synchronisation law (Ibuki 2013) with one visible target",
        table: &t,
        experiment: (0.0, None, 1e-3),
    })
}

/// Value references of the agent's variables.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Layout {
    pub law: u32,
    pub camera_model: u32,
    pub lambda: u32,
    pub a: u32,
    pub b: u32,
    pub mount_p: u32,
    pub mount_r: u32,
    pub n_points: u32,
    pub points: u32,
    pub k_c: u32,
    pub k_e: u32,
    pub d: u32,
    pub v_d: u32,
    pub v: u32,
    pub feedforward: u32,
    pub planar: u32,
    pub est0_p: u32,
    pub est0_r: u32,
    pub f: u32,
    pub valid: u32,
    pub out_v: u32,
    pub est_p: u32,
    pub est_r: u32,
    pub norm_e_e: u32,
    pub norm_e_c: u32,
}

/// The agent's variable table (the same for every agent FMU).
pub fn table() -> (Table, Layout) {
    use VarType::*;
    let mut t = Table::default();
    let law = t.param(
        "law",
        Integer,
        2.0,
        None,
        "Law: 1 = attitude synchronisation (3.1), 2 = pose synchronisation (4.1)/(4.6)",
    );
    t.range(Some(1.0), Some(2.0));
    let camera_model = t.param(
        "camera.model",
        Integer,
        2.0,
        None,
        "Camera model: 1 = pinhole (2.5), 2 = panoramic (2.8)",
    );
    t.range(Some(1.0), Some(2.0));
    let lambda = t.param("camera.lambda", Real, 400.0, None, "Focal length lambda");
    t.range(Some(0.0), None);
    let a = t.param(
        "camera.a",
        Real,
        0.0281,
        None,
        "Panoramic mirror parameter a",
    );
    t.range(Some(0.0), None);
    let b = t.param(
        "camera.b",
        Real,
        0.0234,
        None,
        "Panoramic mirror parameter b",
    );
    t.range(Some(0.0), None);
    let mount_p = t.param(
        "camera.mount.p[1]",
        Real,
        0.0,
        Some("m"),
        "Camera mounting position in the body, x",
    );
    t.param(
        "camera.mount.p[2]",
        Real,
        0.0,
        Some("m"),
        "Camera mounting position in the body, y",
    );
    t.param(
        "camera.mount.p[3]",
        Real,
        0.0,
        Some("m"),
        "Camera mounting position in the body, z",
    );
    let mount_r = t.param(
        "camera.mount.r[1]",
        Real,
        0.0,
        Some("rad"),
        "Camera mounting rotation vector, x",
    );
    t.param(
        "camera.mount.r[2]",
        Real,
        0.0,
        Some("rad"),
        "Camera mounting rotation vector, y",
    );
    t.param(
        "camera.mount.r[3]",
        Real,
        0.0,
        Some("rad"),
        "Camera mounting rotation vector, z",
    );
    let n_points = t.param(
        "n_points",
        Integer,
        4.0,
        None,
        "Number s of the target's feature points used (4..8)",
    );
    t.range(Some(4.0), Some(MAX_POINTS as f64));
    let mut points = 0;
    for k in 1..=MAX_POINTS {
        let start = TETRAHEDRON.get(k - 1).copied().unwrap_or([0.0; 3]);
        for (c, axis) in ["x", "y", "z"].iter().enumerate() {
            let vr = t.param(
                format!("point[{k}].{axis}"),
                Real,
                start[c],
                Some("m"),
                format!("Feature point {k} of the target in the target's frame, {axis}"),
            );
            if k == 1 && c == 0 {
                points = vr;
            }
        }
    }
    let k_c = t.param("k_c", Real, 15.0, None, "Control gain k_c");
    t.range(Some(0.0), None);
    let k_e = t.param("k_e", Real, 30.0, None, "Observer gain k_e");
    t.range(Some(0.0), None);
    let d = t.vector(3, |t, k| {
        t.param(
            format!("d[{k}]"),
            Real,
            0.0,
            Some("m"),
            format!("Desired bias d_ij (pose law), component {k}"),
        )
    });
    let v_d = t.vector(6, |t, k| {
        t.param(
            format!("V_d[{k}]"),
            Real,
            0.0,
            Some(twist_unit(k)),
            format!("Target body velocity V_d = [v; w] (pose law), component {k}"),
        )
    });
    let v = t.vector(3, |t, k| {
        t.param(
            format!("v[{k}]"),
            Real,
            0.0,
            Some("m/s"),
            format!("Common linear velocity v (attitude law), component {k}"),
        )
    });
    let feedforward = t.param(
        "feedforward",
        Boolean,
        1.0,
        None,
        "Pose law: add V_d to the observer input (false = (4.6b) as printed)",
    );
    let planar = t.param(
        "planar",
        Boolean,
        0.0,
        None,
        "Project the command on the plane: keep (v_x, v_y, w_z)",
    );
    let est0_p = t.param(
        "estimate0.p[1]",
        Real,
        0.0,
        Some("m"),
        "Initial estimate of the target in the sensor frame, position x",
    );
    t.param(
        "estimate0.p[2]",
        Real,
        0.0,
        Some("m"),
        "Initial estimate, position y",
    );
    t.param(
        "estimate0.p[3]",
        Real,
        0.0,
        Some("m"),
        "Initial estimate, position z",
    );
    let est0_r = t.param(
        "estimate0.r[1]",
        Real,
        0.0,
        Some("rad"),
        "Initial estimate, rotation vector x",
    );
    t.param(
        "estimate0.r[2]",
        Real,
        0.0,
        Some("rad"),
        "Initial estimate, rotation vector y",
    );
    t.param(
        "estimate0.r[3]",
        Real,
        0.0,
        Some("rad"),
        "Initial estimate, rotation vector z",
    );
    let f = t.vector(2 * MAX_POINTS, |t, k| {
        let axis = if k % 2 == 1 { "horizontal" } else { "vertical" };
        t.input(
            format!("f[{k}]"),
            Real,
            0.0,
            None,
            format!(
                "Image of the target at t_k: point {}, {axis} coordinate",
                k.div_ceil(2)
            ),
        )
    });
    let valid = t.input(
        "measurement_valid",
        Boolean,
        0.0,
        None,
        "The image f is valid (false: the observer coasts, e_e = 0)",
    );
    let out_v = t.vector(6, |t, k| {
        t.output(
            format!("V[{k}]"),
            Real,
            Some(twist_unit(k)),
            format!(
                "Commanded body velocity V(k) = [v; w] to hold over [t_k, t_k + h], component {k}"
            ),
        )
    });
    let est_p = t.output(
        "estimate.p[1]",
        Real,
        Some("m"),
        "Estimated relative pose of the target in the sensor frame, position x",
    );
    t.output(
        "estimate.p[2]",
        Real,
        Some("m"),
        "Estimated relative pose, position y",
    );
    t.output(
        "estimate.p[3]",
        Real,
        Some("m"),
        "Estimated relative pose, position z",
    );
    let est_r = t.output(
        "estimate.r[1]",
        Real,
        Some("rad"),
        "Estimated relative pose, rotation vector x",
    );
    t.output(
        "estimate.r[2]",
        Real,
        Some("rad"),
        "Estimated relative pose, rotation vector y",
    );
    t.output(
        "estimate.r[3]",
        Real,
        Some("rad"),
        "Estimated relative pose, rotation vector z",
    );
    let norm_e_e = t.output(
        "norm_e_e",
        Real,
        None,
        "Norm of the estimation error e_e at t_k",
    );
    let norm_e_c = t.output(
        "norm_e_c",
        Real,
        None,
        "Norm of the control error e_c at t_k",
    );
    (
        t,
        Layout {
            law,
            camera_model,
            lambda,
            a,
            b,
            mount_p,
            mount_r,
            n_points,
            points,
            k_c,
            k_e,
            d,
            v_d,
            v,
            feedforward,
            planar,
            est0_p,
            est0_r,
            f,
            valid,
            out_v,
            est_p,
            est_r,
            norm_e_e,
            norm_e_c,
        },
    )
}

fn arr3(vals: &[f64], vr: u32) -> [f64; 3] {
    let i = vr as usize;
    [vals[i], vals[i + 1], vals[i + 2]]
}

/// The agent's run-time state: the controller exists after initialisation.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Agent {
    layout: Layout,
    controller: Option<Controller>,
    points: usize,
}

/// Scenario field names → agent parameter names, for error messages.
fn rename_field(field: &str) -> String {
    field
        .replace("bodies[1].camera", "camera")
        .replace("bodies[0].camera", "camera")
        .replace("bodies[0].features", "point")
        .replace("bodies[1].features", "point")
        .replace("bodies[1].gains.", "")
        .replace("edges[0].d", "d")
        .replace("law.v_d", "V_d")
        .replace("law.v", "v")
}

impl Agent {
    pub fn new(layout: Layout) -> Self {
        Agent {
            layout,
            controller: None,
            points: 0,
        }
    }
}

impl FmuModel for Agent {
    /// `fmi2ExitInitializationMode`: validate the parameters as a two-body
    /// scenario (target = body 1, this agent = body 2) with the core's
    /// validation, and build the controller with the core's `build_controller`.
    fn initialize(&mut self, vals: &[f64]) -> Res {
        let l = &self.layout;
        let n = vals[l.n_points as usize] as usize;
        let points: Vec<[f64; 3]> = (0..n)
            .map(|k| arr3(vals, l.points + 3 * k as u32))
            .collect();
        let panoramic = vals[l.camera_model as usize] == 2.0;
        let camera = CameraSpec {
            model: if panoramic {
                CameraKind::Panoramic
            } else {
                CameraKind::Pinhole
            },
            lambda: Some(vals[l.lambda as usize]),
            a: panoramic.then(|| vals[l.a as usize]),
            b: panoramic.then(|| vals[l.b as usize]),
            fov_deg: None,
            mirror: None,
            rim_radius: None,
            mirror_cone: None,
            mount: MountSpec {
                position: arr3(vals, l.mount_p),
                rotation: arr3(vals, l.mount_r),
            },
        };
        let attitude = vals[l.law as usize] == 1.0;
        let mut v_d = [0.0; 6];
        v_d.copy_from_slice(&vals[l.v_d as usize..l.v_d as usize + 6]);
        let body = |id: u32, gains: Option<GainsSpec>| BodySpec {
            id,
            position: [0.0; 3],
            rotation: [0.0; 3],
            camera: Some(camera.clone()),
            features: Some(points.clone()),
            gains,
            dynamics: None,
        };
        let spec = ScenarioFile {
            name: MODEL_NAME.into(),
            description: String::new(),
            duration: 1.0,
            h: 1e-3,
            law: LawSpec {
                kind: if attitude {
                    LawName::Attitude
                } else {
                    LawName::Pose
                },
                v: attitude.then(|| arr3(vals, l.v)),
                v_d: (!attitude).then_some(v_d),
                feedforward: vals[l.feedforward as usize] != 0.0,
                k_v: None,
                frequencies: None,
                k: None,
                k_a: None,
                avoidance: None,
            },
            simulation: SimulationSpec {
                planar: vals[l.planar as usize] != 0.0,
                ..Default::default()
            },
            noise: Default::default(),
            metrics: Default::default(),
            defaults: Default::default(),
            bodies: vec![
                body(1, None),
                body(
                    2,
                    Some(GainsSpec {
                        k_c: vals[l.k_c as usize],
                        k_e: vals[l.k_e as usize],
                    }),
                ),
            ],
            edges: vec![EdgeSpec {
                observer: 2,
                target: 1,
                d: arr3(vals, l.d),
            }],
            leader: vec![],
        };
        let model = spec.validate(MODEL_NAME).map_err(|e| {
            Fail::Failed(format!(
                "invalid parameters: {} = {}: {}",
                rename_field(&e.field),
                e.value,
                e.reason
            ))
        })?;
        let p = arr3(vals, l.est0_p);
        let r = arr3(vals, l.est0_r);
        let est = Pose::from_position_rotvec(Vec3::from(p), Vec3::from(r));
        if !(est.is_finite() && est.rotvec().iter().all(|x| x.is_finite())) {
            return Err(Fail::Failed(format!(
                "invalid parameters: estimate0.r = {r:?}: not a usable rotation vector (its exponential is not finite)"
            )));
        }
        self.controller = Some(build_controller(&model, 1, vec![est]));
        self.points = n;
        Ok(())
    }

    /// Outputs from the current controller state (before the first step:
    /// the initial estimate, a zero command).
    fn outputs(&mut self, vals: &mut [f64]) {
        let l = &self.layout;
        let (est, v, e_e, e_c) = match &self.controller {
            Some(c) => {
                let s = c.signals()[0];
                (c.estimates()[0], c.command(), s.e_e.norm(), s.e_c.norm())
            }
            None => {
                let p = arr3(vals, l.est0_p);
                let r = arr3(vals, l.est0_r);
                (
                    Pose::from_position_rotvec(Vec3::from(p), Vec3::from(r)),
                    Default::default(),
                    0.0,
                    0.0,
                )
            }
        };
        let rv = est.rotvec();
        for k in 0..3 {
            vals[l.est_p as usize + k] = est.p[k];
            vals[l.est_r as usize + k] = rv[k];
        }
        for k in 0..6 {
            vals[l.out_v as usize + k] = v[k];
        }
        vals[l.norm_e_e as usize] = e_e;
        vals[l.norm_e_c as usize] = e_c;
    }

    /// One sampled-data step at `t` of size `h` (design.md §5 steps 2–3). A step
    /// that leaves a non-finite estimate or command (a huge `h` overflows
    /// the exponential of (2.30)) is discarded: the agent keeps its state.
    fn step(&mut self, vals: &[f64], t: f64, h: f64) -> Res {
        let l = &self.layout;
        let n = self.points;
        let Some(c) = self.controller.as_mut() else {
            return Err(Fail::Failed("the agent is not initialised".into()));
        };
        let frame = if vals[l.valid as usize] != 0.0 {
            let f = &vals[l.f as usize..l.f as usize + 2 * n];
            Frame::Image(Image::from_slice(f).ok_or_else(|| Fail::Failed("image size".into()))?)
        } else {
            Frame::Invalid
        };
        let before = c.clone();
        c.update(t, &[frame]);
        c.advance_observers(h);
        // Every output must stay finite (norms too: finite components can
        // overflow the norm).
        let finite = c.command().iter().all(|x| x.is_finite())
            && c.estimates()
                .iter()
                .all(|g| g.is_finite() && g.rotvec().norm().is_finite())
            && c.signals()
                .iter()
                .all(|s| s.e_e.norm().is_finite() && s.e_c.norm().is_finite());
        if !finite {
            *c = before;
            return Err(Fail::Discard(format!(
                "the step from t = {t} of size {h} gives a non-finite estimate, command or error; the agent keeps its state at t = {t}"
            )));
        }
        Ok(())
    }
}
