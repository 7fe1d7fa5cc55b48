//! Synchronisation laws and the visual motion observers they drive.
//!
//! A [`Controller`] is everything one body computes. It is built from the
//! static network description and afterwards receives only [`Frame`]s
//! (measurements) and the time: there is no path from a controller to the
//! true poses, which live in [`crate::plant::Plant`]s owned by the simulator.

use crate::camera::CameraModel;
use crate::features::{FeaturePoints, Frame};
use crate::motion::MotionProfile;
use crate::reconstruction::{oracle_error, reconstruct};
use crate::se3::{
    ad_apply, ad_rotation_apply, ad_translation_apply, error_vector, exp_se3, rotation_from_sk,
    sk_vee, twist, Pose, Vec3, Vec6,
};

/// Controller gains of one body.
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gains {
    /// Control gain `k_c`.
    pub k_c: f64,
    /// Observer (estimation) gain `k_e`.
    pub k_e: f64,
}

/// Which synchronisation law the followers run.
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LawKind {
    /// Attitude synchronisation (3.1) with common linear velocity `v`.
    Attitude { v: Vec3 },
    /// Pose synchronisation (4.1)/(4.6) with target velocity `V_d`;
    /// `feedforward` adds `V_d` to the observer input (SPEC §4).
    Pose { v_d: Vec6, feedforward: bool },
}

impl LawKind {
    pub fn name(&self) -> &'static str {
        match self {
            LawKind::Attitude { .. } => "attitude",
            LawKind::Pose { .. } => "pose",
        }
    }

    pub fn is_attitude(&self) -> bool {
        matches!(self, LawKind::Attitude { .. })
    }
}

/// What drives a body.
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Debug, PartialEq)]
pub enum Role {
    /// The leader follows its own velocity profile `V_w1(t)`.
    Leader(MotionProfile),
    /// A follower runs the law with its gains.
    Follower { law: LawKind, gains: Gains },
}

/// Static description of one observed body: what the observer knows a priori.
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObserverEdge {
    /// Index (0-based) of the observed body j.
    pub target: usize,
    /// Its feature points `p_jk` (known to the observer).
    pub points: FeaturePoints,
    /// Desired bias `d_ij` of the pose law.
    pub bias: Vec3,
}

/// Signals of one edge at one step, for the metrics and the telemetry.
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct EdgeSignals {
    /// Reconstructed estimation error `e_e` (0 when the frame was invalid).
    pub e_e: Vec6,
    /// Control error: `[0; sk(R̄_ij)∨]` (attitude) or `e_c` (pose).
    pub e_c: Vec6,
    /// Observer right-velocity `u` (+ feed-forward).
    pub u: Vec6,
    /// Whether a valid measurement entered this step.
    pub measured: bool,
}

/// One body's controller: its observers' estimates and its law.
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Debug, PartialEq)]
pub struct Controller {
    role: Role,
    model: CameraModel,
    /// `g_is`: sensor frame in the body.
    sensor: Pose,
    planar: bool,
    edges: Vec<ObserverEdge>,
    /// Estimates `ḡ_sj`, one per edge.
    estimates: Vec<Pose>,
    signals: Vec<EdgeSignals>,
    /// Last commanded body velocity `V_wi` (held over the step).
    command: Vec6,
    /// Leader only: a velocity that replaces the profile (FMU input,
    /// campaign event "set the leader's velocity").
    velocity_override: Option<Vec6>,
}

/// Keep `(v_x, v_y, ω_z)`: the planar testbeds of the thesis' experiments.
pub fn project_planar(v: &Vec6) -> Vec6 {
    Vec6::new(v[0], v[1], 0.0, 0.0, 0.0, v[5])
}

impl Controller {
    pub fn new(
        role: Role,
        model: CameraModel,
        sensor: Pose,
        planar: bool,
        edges: Vec<ObserverEdge>,
        initial_estimates: Vec<Pose>,
    ) -> Self {
        let n = edges.len();
        Controller {
            role,
            model,
            sensor,
            planar,
            edges,
            estimates: initial_estimates,
            signals: vec![EdgeSignals::default(); n],
            command: Vec6::zeros(),
            velocity_override: None,
        }
    }

    pub fn role(&self) -> &Role {
        &self.role
    }

    pub fn edges(&self) -> &[ObserverEdge] {
        &self.edges
    }

    pub fn estimates(&self) -> &[Pose] {
        &self.estimates
    }

    pub fn set_estimates(&mut self, estimates: &[Pose]) {
        self.estimates.copy_from_slice(estimates);
    }

    pub fn signals(&self) -> &[EdgeSignals] {
        &self.signals
    }

    pub fn command(&self) -> Vec6 {
        self.command
    }

    /// Replace the leader's profile by a fixed body velocity (`None` = back
    /// to the profile). No effect on followers.
    pub fn set_velocity_override(&mut self, v: Option<Vec6>) {
        self.velocity_override = v;
    }

    pub fn velocity_override(&self) -> Option<Vec6> {
        self.velocity_override
    }

    pub fn sensor_pose(&self) -> &Pose {
        &self.sensor
    }

    /// SPEC §5 step 2: reconstruct `e_e` from this step's frames (one per
    /// edge, in edge order) and compute `V_wi(k)` and `u(k)` from the
    /// estimates at k. Returns the commanded body velocity.
    pub fn update(&mut self, t: f64, frames: &[Frame]) -> Vec6 {
        let v = match &self.role {
            Role::Leader(profile) => self.velocity_override.unwrap_or_else(|| profile.at(t)),
            Role::Follower { law, gains } => {
                let (law, gains) = (*law, *gains);
                self.follower_update(&law, &gains, frames)
            }
        };
        self.command = if self.planar { project_planar(&v) } else { v };
        self.command
    }

    fn reconstruct_edge(&self, e: usize, frame: Option<&Frame>) -> Option<Vec6> {
        let est = &self.estimates[e];
        match frame? {
            Frame::Image(img) => reconstruct(&self.model, est, &self.edges[e].points, img),
            Frame::RelativePose(g) => Some(oracle_error(est, g)),
            Frame::Invalid => None,
        }
    }

    fn follower_update(&mut self, law: &LawKind, gains: &Gains, frames: &[Frame]) -> Vec6 {
        let mut v_wi = Vec6::zeros();
        for e in 0..self.edges.len() {
            let e_e = self.reconstruct_edge(e, frames.get(e));
            let s = &mut self.signals[e];
            s.measured = e_e.is_some();
            s.e_e = e_e.unwrap_or_else(Vec6::zeros);
        }
        match *law {
            LawKind::Attitude { v } => {
                // (3.1a–b): ω_wi = k_c Σ sk(R̄_ij)∨ with R̄_ij the rotation of g_is ḡ.
                let mut w = Vec3::zeros();
                for e in 0..self.edges.len() {
                    let rbar = self.sensor.r * self.estimates[e].r;
                    let s = sk_vee(&rbar);
                    w += s * gains.k_c;
                    self.signals[e].e_c = twist(&Vec3::zeros(), &s);
                }
                v_wi = twist(&v, &w);
                // (3.1c): u = k_e (e_e − [0; sk(R̄_ij)∨]) + [R_e v; 0].
                for sig in self.signals.iter_mut() {
                    let r_e = rotation_from_sk(&Vec3::new(sig.e_e[3], sig.e_e[4], sig.e_e[5]));
                    sig.u = (sig.e_e - sig.e_c) * gains.k_e + twist(&(r_e * v), &Vec3::zeros());
                }
            }
            LawKind::Pose { v_d, feedforward } => {
                for e in 0..self.edges.len() {
                    // (4.1): g_c = g_dij⁻¹ g_is ḡ, e_c = e(g_c).
                    let d = self.edges[e].bias;
                    let g_c =
                        Pose::translation(d).inv_compose(&self.sensor.compose(&self.estimates[e]));
                    let e_c = error_vector(&g_c);
                    // (4.1a): V_wi = k_c Σ Ad(g_dij) e_c + Ad(g_dij) V_d.
                    v_wi += ad_translation_apply(&d, &e_c) * gains.k_c;
                    if e == 0 {
                        v_wi += ad_translation_apply(&d, &v_d);
                    }
                    // (4.6b): u = k_e (e_e − Ad_{R_cᵀ} e_c) (+ V_d).
                    let sig = &mut self.signals[e];
                    sig.e_c = e_c;
                    let mut u = (sig.e_e - ad_rotation_apply(&g_c.r.transpose(), &e_c)) * gains.k_e;
                    if feedforward {
                        u += v_d;
                    }
                    sig.u = u;
                }
            }
        }
        v_wi
    }

    /// SPEC §5 step 3: `ḡ(k+1) = exp(−h Ad(g_is⁻¹)V_wi)^ ḡ(k) exp(h u)^`,
    /// with the inputs computed by the last [`Controller::update`].
    pub fn advance_observers(&mut self, h: f64) {
        if self.estimates.is_empty() {
            return;
        }
        let left = exp_se3(&(ad_apply(&self.sensor.inverse(), &self.command) * -h));
        for (est, sig) in self.estimates.iter_mut().zip(&self.signals) {
            *est = left.compose(est).compose(&exp_se3(&(sig.u * h)));
        }
    }
}
