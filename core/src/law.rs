//! Synchronisation laws and the visual motion observers they drive.
//!
//! A [`Controller`] is everything one body computes. It is built from the
//! static network description and afterwards receives only [`Frame`]s
//! (measurements) and the time: there is no path from a controller to the
//! true poses, which live in [`crate::plant::Plant`]s owned by the simulator.

use crate::camera::CameraModel;
use crate::dynamics::Dynamics;
use crate::features::{FeaturePoints, Frame};
use crate::motion::MotionProfile;
use crate::potentials::{avoidance_gradient, Avoidance};
use crate::reconstruction::{oracle_error, reconstruct, reconstruct_fit};
use crate::se3::{
    ad_apply, ad_rotation_apply, ad_translation_apply, error_vector, exp_se3, rotation_from_sk,
    sk_vee, twist, Pose, Vec3, Vec6,
};
use crate::velocity_observer::{Frequencies, VelocityObserver};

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
    /// `feedforward` adds `V_d` to the observer input (design.md §4).
    Pose { v_d: Vec6, feedforward: bool },
    /// Attitude synchronisation with a linear velocity observer (5.3): the
    /// followers estimate the leader's linear velocity, modelled by (5.1)
    /// with the known frequencies `freqs`, with gain `k_v`.
    VelocityObserver { k_v: f64, freqs: Frequencies },
    /// Leaderless attitude synchronisation under ring visibility (5.11),
    /// common linear velocity `v`; the common gain `k` is every body's
    /// `k_c = k_e`.
    RingAttitude { v: Vec3 },
    /// Dynamic pose synchronisation (5.12)–(5.17): Newton–Euler followers,
    /// force/torque input; `V_d` of (4.6a) as the desired velocity, `k_a`
    /// the velocity-error gain of (5.16).
    DynamicPose {
        v_d: Vec6,
        feedforward: bool,
        k_a: f64,
    },
}

impl LawKind {
    pub fn name(&self) -> &'static str {
        match self {
            LawKind::Attitude { .. } => "attitude",
            LawKind::Pose { .. } => "pose",
            LawKind::VelocityObserver { .. } => "velocity_observer",
            LawKind::RingAttitude { .. } => "ring_attitude",
            LawKind::DynamicPose { .. } => "dynamic_pose",
        }
    }

    /// Attitude-type laws: error `[sk(R̄_ij)∨; e_e]`, no position goal.
    pub fn is_attitude(&self) -> bool {
        matches!(
            self,
            LawKind::Attitude { .. }
                | LawKind::VelocityObserver { .. }
                | LawKind::RingAttitude { .. }
        )
    }

    /// Laws whose plant is the Newton–Euler model (the command is a wrench).
    pub fn is_dynamic(&self) -> bool {
        matches!(self, LawKind::DynamicPose { .. })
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
    /// `pose_fit` reconstruction only: the fit failed this step and `e_e`
    /// is the first-order one.
    #[serde(default)]
    pub fit_fallback: bool,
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
    /// `V_wi` in the observer's prediction (3.1c)/(4.1b): the command for
    /// kinematic laws, the measured own velocity for the dynamic law.
    observer_velocity: Vec6,
    /// (5.3c–d): `x̄_v` and the input `u_v = k_v p_e` held over the step.
    velocity_observer: Option<VelocityObserver>,
    u_v: Vec3,
    /// Dynamic law: own mass/inertia (known to the body) and own velocity
    /// (proprioceptive measurement, never a pose).
    dynamics: Option<Dynamics>,
    own_velocity: Vec6,
    /// `(t, V_d)` of the last update, for the backward difference `V̇_d`.
    last_v_d: Option<(f64, Vec6)>,
    /// `r_i = V_wi − V_di` (5.15) of the last update.
    velocity_error: Vec6,
    /// (5.20)–(5.22) potentials added to the pose laws.
    avoidance: Option<Avoidance>,
    /// `e_e` from a pose fit of the image instead of the first-order (2.5)/(2.8) inversion.
    #[serde(default)]
    pose_fit: bool,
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
        let velocity_observer = match role {
            Role::Follower {
                law: LawKind::VelocityObserver { freqs, .. },
                ..
            } => Some(VelocityObserver::new(freqs)),
            _ => None,
        };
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
            observer_velocity: Vec6::zeros(),
            velocity_observer,
            u_v: Vec3::zeros(),
            dynamics: None,
            own_velocity: Vec6::zeros(),
            last_v_d: None,
            velocity_error: Vec6::zeros(),
            avoidance: None,
            pose_fit: false,
        }
    }

    /// Reconstruct `e_e` by the pose fit (`simulation.reconstruction = "pose_fit"`).
    pub fn set_pose_fit(&mut self, on: bool) {
        self.pose_fit = on;
    }

    /// The body's own mass and inertia (dynamic law).
    pub fn set_dynamics(&mut self, d: Option<Dynamics>) {
        self.dynamics = d;
    }

    /// Collision avoidance / visibility maintenance (5.22) on the pose laws.
    pub fn set_avoidance(&mut self, a: Option<Avoidance>) {
        self.avoidance = a;
    }

    /// Proprioceptive measurement of the body's own velocity `V_wi(k)`,
    /// given before [`Controller::update`] (dynamic law only; ignored otherwise).
    pub fn measure_own_velocity(&mut self, v: Vec6) {
        self.own_velocity = v;
    }

    /// Linear velocity estimate `v̄_i` of (5.3c), if this body runs the observer.
    pub fn velocity_estimate(&self) -> Option<Vec3> {
        self.velocity_observer.as_ref().map(|o| o.estimate())
    }

    /// Velocity error `r_i = V_wi − V_di` of the dynamic law at the last update.
    pub fn velocity_error(&self) -> Option<Vec6> {
        self.dynamics.map(|_| self.velocity_error)
    }

    /// `V_wi` the observers use in their prediction (design.md §5 step 3).
    pub fn observer_velocity(&self) -> Vec6 {
        self.observer_velocity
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

    /// Replace the observers' estimates (campaign `estimate_error` events).
    pub(crate) fn set_estimates(&mut self, estimates: &[Pose]) {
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

    /// design.md §5 step 2: reconstruct `e_e` from this step's frames (one per
    /// edge, in edge order) and compute `V_wi(k)` and `u(k)` from the
    /// estimates at k. Returns the commanded body velocity.
    pub fn update(&mut self, t: f64, frames: &[Frame]) -> Vec6 {
        let v = match &self.role {
            Role::Leader(profile) => self.velocity_override.unwrap_or_else(|| profile.at(t)),
            Role::Follower { law, gains } => {
                let (law, gains) = (*law, *gains);
                self.follower_update(t, &law, &gains, frames)
            }
        };
        self.command = if self.planar { project_planar(&v) } else { v };
        let dynamic = matches!(
            self.role,
            Role::Follower {
                law: LawKind::DynamicPose { .. },
                ..
            }
        );
        self.observer_velocity = if dynamic {
            self.own_velocity
        } else {
            self.command
        };
        self.command
    }

    /// `e_e` of edge `e` and whether the pose fit fell back to first order.
    fn reconstruct_edge(&self, e: usize, frame: Option<&Frame>) -> (Option<Vec6>, bool) {
        let est = &self.estimates[e];
        let points = &self.edges[e].points;
        match frame {
            Some(Frame::Image(img)) if self.pose_fit => {
                match reconstruct_fit(&self.model, est, points, img) {
                    Ok(e_e) => (Some(e_e), false),
                    // No first-order e_e either: unmeasured, not a fallback.
                    Err(first) => (first, first.is_some()),
                }
            }
            Some(Frame::Image(img)) => (reconstruct(&self.model, est, points, img), false),
            Some(Frame::RelativePose(g)) => (Some(oracle_error(est, g)), false),
            Some(Frame::Invalid) | None => (None, false),
        }
    }

    /// `ω = k_c Σ sk(R̄_ij)∨` with `R̄_ij` the rotation of `g_is ḡ` (3.1b,
    /// 5.3b, 5.11b); stores `e_c = [0; sk(R̄_ij)∨]` per edge.
    fn attitude_control_error(&mut self, k_c: f64) -> Vec3 {
        let mut w = Vec3::zeros();
        for e in 0..self.edges.len() {
            let s = sk_vee(&(self.sensor.r * self.estimates[e].r));
            w += s * k_c;
            self.signals[e].e_c = twist(&Vec3::zeros(), &s);
        }
        w
    }

    fn follower_update(&mut self, t: f64, law: &LawKind, gains: &Gains, frames: &[Frame]) -> Vec6 {
        let v_wi: Vec6;
        for e in 0..self.edges.len() {
            let (e_e, fallback) = self.reconstruct_edge(e, frames.get(e));
            let s = &mut self.signals[e];
            s.measured = e_e.is_some();
            s.fit_fallback = fallback;
            s.e_e = e_e.unwrap_or_else(Vec6::zeros);
        }
        match *law {
            LawKind::Attitude { v } => {
                // (3.1a–b): ω_wi = k_c Σ sk(R̄_ij)∨ with R̄_ij the rotation of g_is ḡ.
                let w = self.attitude_control_error(gains.k_c);
                v_wi = twist(&v, &w);
                // (3.1c): u = k_e (e_e − [0; sk(R̄_ij)∨]) + [R_e v; 0].
                for sig in self.signals.iter_mut() {
                    let r_e = rotation_from_sk(&Vec3::new(sig.e_e[3], sig.e_e[4], sig.e_e[5]));
                    sig.u = (sig.e_e - sig.e_c) * gains.k_e + twist(&(r_e * v), &Vec3::zeros());
                }
            }
            LawKind::Pose { v_d, feedforward } => {
                v_wi = self.pose_velocity(&v_d, feedforward, gains);
            }
            LawKind::VelocityObserver { k_v, .. } => {
                // (5.3a–b): v_wi = v̄_i, ω_wi = k_c Σ sk(R̄_ij)∨.
                let vbar = self.velocity_estimate().unwrap_or_else(Vec3::zeros);
                let w = self.attitude_control_error(gains.k_c);
                let mut p_e = Vec3::zeros();
                for sig in &self.signals {
                    p_e += Vec3::new(sig.e_e[0], sig.e_e[1], sig.e_e[2]);
                }
                v_wi = twist(&vbar, &w);
                // (5.3e–f): observer input k_e (e_e − [0; sk(R̄_ij)∨]) plus the
                // target-motion term [v̄; 0]; (5.3d): u_v = k_v p_e.
                for sig in self.signals.iter_mut() {
                    sig.u = (sig.e_e - sig.e_c) * gains.k_e + twist(&vbar, &Vec3::zeros());
                }
                self.u_v = p_e * k_v;
            }
            LawKind::RingAttitude { v } => {
                // (5.11a–b): ω_wi = k Σ sk(R̄_ij)∨ (k = k_c).
                let w = self.attitude_control_error(gains.k_c);
                v_wi = twist(&v, &w);
                // (5.11d): u = k e_e + [R_e v; 0] (k = k_e), no −sk(R̄) term.
                for sig in self.signals.iter_mut() {
                    let r_e = rotation_from_sk(&Vec3::new(sig.e_e[3], sig.e_e[4], sig.e_e[5]));
                    sig.u = sig.e_e * gains.k_e + twist(&(r_e * v), &Vec3::zeros());
                }
            }
            LawKind::DynamicPose {
                v_d,
                feedforward,
                k_a,
            } => {
                v_wi = self.dynamic_wrench(t, &v_d, feedforward, k_a, gains);
            }
        }
        v_wi
    }

    /// (4.1a)/(4.6): `V_wi = k_c Σ Ad(g_dij) e_c + Ad(g_dij) V_d`, the observer
    /// inputs, and the (5.22) potential terms when configured.
    fn pose_velocity(&mut self, v_d: &Vec6, feedforward: bool, gains: &Gains) -> Vec6 {
        let v_d = *v_d;
        let mut v_wi = Vec6::zeros();
        for e in 0..self.edges.len() {
            // (4.1): g_c = g_dij⁻¹ g_is ḡ, e_c = e(g_c).
            let d = self.edges[e].bias;
            let g_c = Pose::translation(d).inv_compose(&self.sensor.compose(&self.estimates[e]));
            let e_c = error_vector(&g_c);
            // (5.22) folds the potentials' gradient G into the control error:
            // V_wi = k_c Ad(g_d)(e_c − Ad(g_d⁻¹) G) and the observer's
            // cross term uses the same corrected error, so the observer is
            // not biased at the potentials' equilibrium (docs/gains.md).
            let e_u = match self.avoidance {
                None => e_c,
                Some(a) => {
                    let grad = avoidance_gradient(&a, &self.sensor, &self.estimates[e]);
                    e_c - ad_translation_apply(&(-d), &grad)
                }
            };
            // (4.1a): V_wi = k_c Σ Ad(g_dij) e_c + Ad(g_dij) V_d.
            v_wi += ad_translation_apply(&d, &e_u) * gains.k_c;
            if e == 0 {
                v_wi += ad_translation_apply(&d, &v_d);
            }
            // (4.6b): u = k_e (e_e − Ad_{R_cᵀ} e_c) (+ V_d).
            let sig = &mut self.signals[e];
            sig.e_c = e_c;
            let mut u = (sig.e_e - ad_rotation_apply(&g_c.r.transpose(), &e_u)) * gains.k_e;
            if feedforward {
                u += v_d;
            }
            sig.u = u;
        }
        v_wi
    }

    /// (5.17a): `F = M V̇_d + C(ω) V_d + Σ Ad(g_dij⁻¹)ᵀ e_c − k_a (V − V_d)`.
    /// `V̇_d` is a backward difference (as the thesis does); the coupling
    /// `Ad(g_d⁻¹)ᵀ e_c` is what cancels the cross term of `U_dij` (5.19)
    /// (it is `e_c` for `d = 0`; docs/gains.md).
    fn dynamic_wrench(
        &mut self,
        t: f64,
        v_d: &Vec6,
        feedforward: bool,
        k_a: f64,
        gains: &Gains,
    ) -> Vec6 {
        let vd = self.pose_velocity(v_d, feedforward, gains);
        let vd_dot = match self.last_v_d {
            Some((t0, v0)) if t > t0 => (vd - v0) / (t - t0),
            _ => Vec6::zeros(),
        };
        self.last_v_d = Some((t, vd));
        let Some(dyn_) = self.dynamics else {
            return Vec6::zeros();
        };
        let v = self.own_velocity;
        let r = v - vd;
        self.velocity_error = r;
        let mut f = dyn_.m_apply(&vd_dot) + dyn_.c_apply(&v, &vd) - r * k_a;
        for (edge, sig) in self.edges.iter().zip(&self.signals) {
            let d = edge.bias;
            let ep = Vec3::new(sig.e_c[0], sig.e_c[1], sig.e_c[2]);
            let er = Vec3::new(sig.e_c[3], sig.e_c[4], sig.e_c[5]);
            f += twist(&ep, &(d.cross(&ep) + er));
        }
        f
    }

    /// design.md §5 step 3: `ḡ(k+1) = exp(−h Ad(g_is⁻¹)V_wi)^ ḡ(k) exp(h u)^`,
    /// with the inputs computed by the last [`Controller::update`].
    pub fn advance_observers(&mut self, h: f64) {
        if self.estimates.is_empty() {
            return;
        }
        if let Some(o) = &mut self.velocity_observer {
            o.advance(&self.u_v, h);
        }
        let left = exp_se3(&(ad_apply(&self.sensor.inverse(), &self.observer_velocity) * -h));
        for (est, sig) in self.estimates.iter_mut().zip(&self.signals) {
            *est = left.compose(est).compose(&exp_se3(&(sig.u * h)));
        }
    }
}
