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
    sk_vee, twist, Mat3, Pose, Vec3, Vec6,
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
#[repr(C)] // what a step reads first, the unused point capacity last
pub struct ObserverEdge {
    /// Index (0-based) of the observed body j, as the controller was built
    /// ([`ObserverEdge::new`]). A [`crate::Simulation`] renumbers it to its
    /// own slots ([`crate::numbering::Numbering`]), so it is not readable
    /// outside the core: the model's `edges_of(i)` names body `i`'s targets,
    /// in the order of its controller's edges.
    pub(crate) target: usize,
    /// Desired bias `d_ij` of the pose law.
    pub bias: Vec3,
    /// Its feature points `p_jk` (known to the observer).
    pub points: FeaturePoints,
}

impl ObserverEdge {
    /// The edge to body `target` (its index in the model). Outside the
    /// core an edge is built and its bias and points read, its target not:
    ///
    /// ```
    /// use visync_core::{features::FeaturePoints, law::ObserverEdge, se3::Vec3};
    /// let points = FeaturePoints::new(&[Vec3::x(), Vec3::y(), Vec3::z()]).unwrap();
    /// let e = ObserverEdge::new(1, Vec3::zeros(), points);
    /// assert_eq!((e.bias, e.points.len()), (Vec3::zeros(), 3));
    /// ```
    ///
    /// ```compile_fail
    /// use visync_core::{features::FeaturePoints, law::ObserverEdge, se3::Vec3};
    /// let points = FeaturePoints::new(&[Vec3::x(), Vec3::y(), Vec3::z()]).unwrap();
    /// let e = ObserverEdge::new(1, Vec3::zeros(), points);
    /// assert_eq!(e.target, 1);
    /// ```
    pub fn new(target: usize, bias: Vec3, points: FeaturePoints) -> Self {
        ObserverEdge {
            target,
            bias,
            points,
        }
    }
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

/// A per-law setting given to a body whose law has no use for it (e.g.
/// dynamics to an attitude follower): refused, nothing changes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NotThisLaw {
    /// The setting (`dynamics`, `avoidance`).
    pub setting: &'static str,
    /// The body's law ([`LawKind::name`], or `leader`).
    pub law: &'static str,
}

impl std::fmt::Display for NotThisLaw {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} does not apply to a body running the {} law",
            self.setting, self.law
        )
    }
}

impl std::error::Error for NotThisLaw {}

/// The pose law (4.1)/(4.6), alone or as the desired velocity of (5.16).
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Debug, PartialEq)]
struct PoseLaw {
    v_d: Vec6,
    feedforward: bool,
    gains: Gains,
    /// (5.20)–(5.22) potentials added to the pose laws, boxed: read by
    /// few models, 40 bytes every pose-law controller would carry in the
    /// line a step streams (BENCHMARKS.md, session 10 second round).
    avoidance: Option<Box<Avoidance>>,
}

/// The dynamic pose law (5.12)–(5.17) and its memory.
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Debug, PartialEq)]
struct DynamicPoseLaw {
    /// `V_d,i` of (5.16) is the pose law (4.6a).
    pose: PoseLaw,
    k_a: f64,
    /// Own mass/inertia (known to the body).
    dynamics: Option<Dynamics>,
    /// Own velocity `V_wi(k)` (proprioceptive measurement, never a pose).
    own_velocity: Vec6,
    /// `V_wi` of the observers' prediction: `own_velocity` at the last
    /// update (the kinematic laws' is their command, not stored).
    observer_velocity: Vec6,
    /// `(t, V_d)` of the last update, for the backward difference `V̇_d`.
    last_v_d: Option<(f64, Vec6)>,
    /// `r_i = V_wi − V_di` (5.15) of the last update.
    velocity_error: Vec6,
}

/// What one body's law needs, one variant per law: its parameters and the
/// memory it carries between steps, nothing of the other laws'.
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Debug, PartialEq)]
enum LawState {
    /// The leader's profile `V_w1(t)` and the velocity that replaces it
    /// (FMU input, campaign event "set the leader's velocity").
    Leader {
        profile: MotionProfile,
        velocity_override: Option<Vec6>,
    },
    /// (3.1) with common linear velocity `v`.
    Attitude { v: Vec3, gains: Gains },
    /// (4.1)/(4.6).
    Pose(PoseLaw),
    /// (5.3): `x̄_v` and the input `u_v = k_v p_e` held over the step.
    VelocityObserver {
        k_v: f64,
        gains: Gains,
        /// Boxed (like the dynamic law): a law's state outside the
        /// controller keeps every body's controller as small as the
        /// common laws need (BENCHMARKS.md, session 8).
        observer: Box<VelocityObserver>,
        u_v: Vec3,
    },
    /// (5.11) with common linear velocity `v`.
    RingAttitude { v: Vec3, gains: Gains },
    /// (5.12)–(5.17), boxed: ≈ 390 bytes every other body would carry.
    DynamicPose(Box<DynamicPoseLaw>),
}

impl LawState {
    fn new(role: Role) -> Self {
        let (law, gains) = match role {
            Role::Leader(profile) => {
                return LawState::Leader {
                    profile,
                    velocity_override: None,
                }
            }
            Role::Follower { law, gains } => (law, gains),
        };
        let pose = |v_d, feedforward| PoseLaw {
            v_d,
            feedforward,
            gains,
            avoidance: None,
        };
        match law {
            LawKind::Attitude { v } => LawState::Attitude { v, gains },
            LawKind::Pose { v_d, feedforward } => LawState::Pose(pose(v_d, feedforward)),
            LawKind::VelocityObserver { k_v, freqs } => LawState::VelocityObserver {
                k_v,
                gains,
                observer: Box::new(VelocityObserver::new(freqs)),
                u_v: Vec3::zeros(),
            },
            LawKind::RingAttitude { v } => LawState::RingAttitude { v, gains },
            LawKind::DynamicPose {
                v_d,
                feedforward,
                k_a,
            } => LawState::DynamicPose(Box::new(DynamicPoseLaw {
                pose: pose(v_d, feedforward),
                k_a,
                dynamics: None,
                own_velocity: Vec6::zeros(),
                observer_velocity: Vec6::zeros(),
                last_v_d: None,
                velocity_error: Vec6::zeros(),
            })),
        }
    }

    fn role(&self) -> Role {
        let (law, gains) = match self {
            LawState::Leader { profile, .. } => return Role::Leader(profile.clone()),
            LawState::Attitude { v, gains } => (LawKind::Attitude { v: *v }, *gains),
            LawState::Pose(p) => (
                LawKind::Pose {
                    v_d: p.v_d,
                    feedforward: p.feedforward,
                },
                p.gains,
            ),
            LawState::VelocityObserver {
                k_v,
                gains,
                observer,
                ..
            } => (
                LawKind::VelocityObserver {
                    k_v: *k_v,
                    freqs: observer.frequencies(),
                },
                *gains,
            ),
            LawState::RingAttitude { v, gains } => (LawKind::RingAttitude { v: *v }, *gains),
            LawState::DynamicPose(d) => (
                LawKind::DynamicPose {
                    v_d: d.pose.v_d,
                    feedforward: d.pose.feedforward,
                    k_a: d.k_a,
                },
                d.pose.gains,
            ),
        };
        Role::Follower { law, gains }
    }

    fn name(&self) -> &'static str {
        match self {
            LawState::Leader { .. } => "leader",
            LawState::Attitude { .. } => "attitude",
            LawState::Pose(_) => "pose",
            LawState::VelocityObserver { .. } => "velocity_observer",
            LawState::RingAttitude { .. } => "ring_attitude",
            LawState::DynamicPose(_) => "dynamic_pose",
        }
    }

    fn not_this_law(&self, setting: &'static str) -> NotThisLaw {
        NotThisLaw {
            setting,
            law: self.name(),
        }
    }
}

/// The observers of one body, one per edge: what every law reads and writes.
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Debug, PartialEq)]
struct Observers {
    model: CameraModel,
    /// `g_is`: sensor frame in the body.
    sensor: Pose,
    /// The edges, estimates and signals are boxed slices (16 bytes each,
    /// not a `Vec`'s 24: their length never changes), and the controller's
    /// `planar` sits beside `pose_fit`: 320 bytes a controller, five lines
    /// (BENCHMARKS.md, session 10 second round).
    edges: Box<[ObserverEdge]>,
    /// Estimates `ḡ_sj`, one per edge.
    estimates: Box<[Pose]>,
    signals: Box<[EdgeSignals]>,
    /// `e_e` from a pose fit of the image instead of the first-order (2.5)/(2.8) inversion.
    #[serde(default)]
    pose_fit: bool,
    /// Keep `(v_x, v_y, ω_z)` of the command ([`project_planar`]).
    planar: bool,
}

impl Observers {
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

    /// `e_e` of every edge from this step's frames (one per edge, in edge
    /// order); with `images_done`, the edges with an image keep the `e_e`
    /// already stored by [`Controller::set_image_reconstruction`].
    #[inline]
    fn reconstruct(&mut self, frames: &[Frame], images_done: bool) {
        // Every edge's image done outside: nothing left (the common case
        // of `visync run`, tested inline before the loop's call).
        if images_done
            && frames.len() >= self.edges.len()
            && frames[..self.edges.len()]
                .iter()
                .all(|f| matches!(f, Frame::Image(_)))
        {
            return;
        }
        self.reconstruct_edges(frames, images_done);
    }

    /// [`Self::reconstruct`]'s loop over the edges.
    #[inline(never)]
    fn reconstruct_edges(&mut self, frames: &[Frame], images_done: bool) {
        for e in 0..self.edges.len() {
            let frame = frames.get(e);
            if images_done && matches!(frame, Some(Frame::Image(_))) {
                continue;
            }
            let (e_e, fallback) = self.reconstruct_edge(e, frame);
            let s = &mut self.signals[e];
            s.measured = e_e.is_some();
            s.fit_fallback = fallback;
            s.e_e = e_e.unwrap_or_else(Vec6::zeros);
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
}

/// Attitude synchronisation (3.1): `v_wi = v`, `ω_wi = k_c Σ sk(R̄_ij)∨`
/// (3.1a–b), `u = k_e (e_e − [0; sk(R̄_ij)∨]) + [R_e v; 0]` (3.1c).
fn attitude_3_1(obs: &mut Observers, v: &Vec3, gains: &Gains) -> Vec6 {
    let w = obs.attitude_control_error(gains.k_c);
    let v_wi = twist(v, &w);
    for sig in obs.signals.iter_mut() {
        let r_e = rotation_from_sk(&Vec3::new(sig.e_e[3], sig.e_e[4], sig.e_e[5]));
        sig.u = (sig.e_e - sig.e_c) * gains.k_e + twist(&(r_e * v), &Vec3::zeros());
    }
    v_wi
}

/// Pose synchronisation (4.1)/(4.6): `V_wi = k_c Σ Ad(g_dij) e_c +
/// Ad(g_dij) V_d` (4.1a), the observer inputs (4.6b), and the (5.22)
/// potential terms when configured.
fn pose_4_1(obs: &mut Observers, law: &PoseLaw) -> Vec6 {
    let (v_d, gains) = (law.v_d, &law.gains);
    let mut v_wi = Vec6::zeros();
    for e in 0..obs.edges.len() {
        // (4.1): g_c = g_dij⁻¹ g_is ḡ, e_c = e(g_c).
        let d = obs.edges[e].bias;
        let g_c = Pose::translation(d).inv_compose(&obs.sensor.compose(&obs.estimates[e]));
        let e_c = error_vector(&g_c);
        // (5.22) folds the potentials' gradient G into the control error:
        // V_wi = k_c Ad(g_d)(e_c − Ad(g_d⁻¹) G) and the observer's
        // cross term uses the same corrected error, so the observer is
        // not biased at the potentials' equilibrium (docs/gains.md).
        let e_u = match &law.avoidance {
            None => e_c,
            Some(a) => {
                let grad = avoidance_gradient(a, &obs.sensor, &obs.estimates[e]);
                e_c - ad_translation_apply(&(-d), &grad)
            }
        };
        let sig = &mut obs.signals[e];
        let (term, u) = pose_edge_terms(&d, &g_c.r, &e_u, &sig.e_e, gains);
        // (4.1a): V_wi = k_c Σ Ad(g_dij) e_c + Ad(g_dij) V_d.
        v_wi += term;
        if e == 0 {
            v_wi += ad_translation_apply(&d, &v_d);
        }
        sig.e_c = e_c;
        sig.u = if law.feedforward { u + v_d } else { u };
    }
    v_wi
}

/// Edge `e`'s terms of the pose law (4.1a)/(4.6b) from its corrected
/// control error `e_u`: `Ad(g_dij) e_u k_c` (its term of `V_wi`) and
/// `(e_e − Ad_{R_cᵀ} e_u) k_e` (its `u` before the feed-forward).
#[inline(always)]
fn pose_edge_terms(d: &Vec3, r_c: &Mat3, e_u: &Vec6, e_e: &Vec6, gains: &Gains) -> (Vec6, Vec6) {
    let term = ad_translation_apply(d, e_u) * gains.k_c;
    // (4.6b): u = k_e (e_e − Ad_{R_cᵀ} e_c) (+ V_d).
    let u = (e_e - ad_rotation_apply(&r_c.transpose(), e_u)) * gains.k_e;
    (term, u)
}

/// One edge of the pose law without potentials, as [`Controller::update`]
/// computes it: what [`crate::lanes::ReconLawBatch`] computes four edges at
/// a time, bit for bit (and calls for a non-finite lane).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PoseLawEdge {
    /// `e_c = e(g_dij⁻¹ g_is ḡ)` (4.1).
    pub e_c: Vec6,
    /// `(e_e − Ad_{R_cᵀ} e_c) k_e` (4.6b), the feed-forward not added.
    pub u: Vec6,
    /// `Ad(g_dij) e_c k_c`: the edge's term of `V_wi` (4.1a).
    pub term: Vec6,
}

/// [`PoseLawEdge`] of an edge with bias `d`, estimate `ḡ`, sensor `g_is`
/// and reconstructed `e_e` (the scalar path of `pose_4_1`).
#[inline]
pub fn pose_law_edge(
    sensor: &Pose,
    estimate: &Pose,
    d: &Vec3,
    e_e: &Vec6,
    gains: &Gains,
) -> PoseLawEdge {
    let g_c = Pose::translation(*d).inv_compose(&sensor.compose(estimate));
    let e_c = error_vector(&g_c);
    let (term, u) = pose_edge_terms(d, &g_c.r, &e_c, e_e, gains);
    PoseLawEdge { e_c, u, term }
}

/// Attitude synchronisation with the linear velocity observer (5.3):
/// `v_wi = v̄_i`, `ω_wi = k_c Σ sk(R̄_ij)∨` (5.3a–b), the observer input
/// `k_e (e_e − [0; sk(R̄_ij)∨]) + [v̄; 0]` (5.3e–f) and `u_v = k_v p_e` (5.3d).
fn velocity_observer_5_3(
    obs: &mut Observers,
    k_v: f64,
    gains: &Gains,
    observer: &VelocityObserver,
    u_v: &mut Vec3,
) -> Vec6 {
    let vbar = observer.estimate();
    let w = obs.attitude_control_error(gains.k_c);
    let mut p_e = Vec3::zeros();
    for sig in &obs.signals {
        p_e += Vec3::new(sig.e_e[0], sig.e_e[1], sig.e_e[2]);
    }
    let v_wi = twist(&vbar, &w);
    for sig in obs.signals.iter_mut() {
        sig.u = (sig.e_e - sig.e_c) * gains.k_e + twist(&vbar, &Vec3::zeros());
    }
    *u_v = p_e * k_v;
    v_wi
}

/// Leaderless attitude synchronisation under ring visibility (5.11):
/// `ω_wi = k Σ sk(R̄_ij)∨` (5.11a–b, `k = k_c`), `u = k e_e + [R_e v; 0]`
/// (5.11d, `k = k_e`), no `−sk(R̄)` term.
fn ring_5_11(obs: &mut Observers, v: &Vec3, gains: &Gains) -> Vec6 {
    let w = obs.attitude_control_error(gains.k_c);
    let v_wi = twist(v, &w);
    for sig in obs.signals.iter_mut() {
        let r_e = rotation_from_sk(&Vec3::new(sig.e_e[3], sig.e_e[4], sig.e_e[5]));
        sig.u = sig.e_e * gains.k_e + twist(&(r_e * v), &Vec3::zeros());
    }
    v_wi
}

/// Dynamic pose synchronisation (5.17a): `F = M V̇_d + C(ω) V_d +
/// Σ Ad(g_dij⁻¹)ᵀ e_c − k_a (V − V_d)` with `V_d` the pose law (4.6a)
/// (5.16). `V̇_d` is a backward difference (as the thesis does); the
/// coupling `Ad(g_d⁻¹)ᵀ e_c` is what cancels the cross term of `U_dij`
/// (5.19) (it is `e_c` for `d = 0`; docs/gains.md). No dynamics known: no wrench.
fn dynamic_pose_5_17(t: f64, obs: &mut Observers, law: &mut DynamicPoseLaw) -> Vec6 {
    let vd = pose_4_1(obs, &law.pose);
    let vd_dot = match law.last_v_d {
        Some((t0, v0)) if t > t0 => (vd - v0) / (t - t0),
        _ => Vec6::zeros(),
    };
    law.last_v_d = Some((t, vd));
    let Some(dyn_) = law.dynamics else {
        return Vec6::zeros();
    };
    let v = law.own_velocity;
    let r = v - vd;
    law.velocity_error = r;
    let mut f = dyn_.m_apply(&vd_dot) + dyn_.c_apply(&v, &vd) - r * law.k_a;
    for (edge, sig) in obs.edges.iter().zip(&obs.signals) {
        let d = edge.bias;
        let ep = Vec3::new(sig.e_c[0], sig.e_c[1], sig.e_c[2]);
        let er = Vec3::new(sig.e_c[3], sig.e_c[4], sig.e_c[5]);
        f += twist(&ep, &(d.cross(&ep) + er));
    }
    f
}

/// One body's controller: its observers' estimates and its law.
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Debug, PartialEq)]
pub struct Controller {
    law: LawState,
    obs: Observers,
    /// Last commanded body velocity `V_wi` (held over the step); the
    /// kinematic laws' observers predict with it too
    /// ([`Controller::observer_velocity`]; the dynamic law's is in its box).
    command: Vec6,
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
            law: LawState::new(role),
            obs: Observers {
                model,
                sensor,
                edges: edges.into_boxed_slice(),
                estimates: initial_estimates.into_boxed_slice(),
                signals: vec![EdgeSignals::default(); n].into_boxed_slice(),
                pose_fit: false,
                planar,
            },
            command: Vec6::zeros(),
        }
    }

    /// Reconstruct `e_e` by the pose fit (`simulation.reconstruction = "pose_fit"`).
    pub fn set_pose_fit(&mut self, on: bool) {
        self.obs.pose_fit = on;
    }

    /// The body's own mass and inertia (dynamic law (5.17) only). `None`
    /// is accepted by every law; `Some` on another law is refused.
    pub fn set_dynamics(&mut self, d: Option<Dynamics>) -> Result<(), NotThisLaw> {
        match (&mut self.law, d) {
            (LawState::DynamicPose(law), d) => law.dynamics = d,
            (_, None) => {}
            (law, Some(_)) => return Err(law.not_this_law("dynamics")),
        }
        Ok(())
    }

    /// Collision avoidance / visibility maintenance (5.22) on the pose laws
    /// (4.1), (5.17) only. `None` is accepted by every law; `Some` on
    /// another law is refused.
    pub fn set_avoidance(&mut self, a: Option<Avoidance>) -> Result<(), NotThisLaw> {
        match (&mut self.law, a) {
            (LawState::Pose(law), a) => law.avoidance = a.map(Box::new),
            (LawState::DynamicPose(law), a) => law.pose.avoidance = a.map(Box::new),
            (_, None) => {}
            (law, Some(_)) => return Err(law.not_this_law("avoidance")),
        }
        Ok(())
    }

    /// Proprioceptive measurement of the body's own velocity `V_wi(k)`,
    /// given before [`Controller::update`] (dynamic law (5.17) only; the
    /// kinematic laws command their velocity and ignore it).
    pub fn measure_own_velocity(&mut self, v: Vec6) {
        if let LawState::DynamicPose(law) = &mut self.law {
            law.own_velocity = v;
        }
    }

    /// Linear velocity estimate `v̄_i` of (5.3c), if this body runs the observer.
    pub fn velocity_estimate(&self) -> Option<Vec3> {
        match &self.law {
            LawState::VelocityObserver { observer, .. } => Some(observer.estimate()),
            _ => None,
        }
    }

    /// Velocity error `r_i = V_wi − V_di` (5.15) at the last update, if
    /// this body runs the dynamic law with known dynamics.
    pub fn velocity_error(&self) -> Option<Vec6> {
        match &self.law {
            LawState::DynamicPose(law) => law.dynamics.map(|_| law.velocity_error),
            _ => None,
        }
    }

    /// `V_wi` the observers use in their prediction (design.md §5 step 3).
    pub fn observer_velocity(&self) -> Vec6 {
        *self.observer_velocity_ref()
    }

    /// [`Self::observer_velocity`], not copied.
    #[inline(always)]
    pub fn observer_velocity_ref(&self) -> &Vec6 {
        match &self.law {
            LawState::DynamicPose(law) => &law.observer_velocity,
            _ => &self.command,
        }
    }

    /// The body's role: the leader's profile, or the follower's law and gains.
    pub fn role(&self) -> Role {
        self.law.role()
    }

    pub fn edges(&self) -> &[ObserverEdge] {
        &self.obs.edges
    }

    /// Renumber the observed bodies ([`ObserverEdge::target`]) by `slot`:
    /// a simulator that steps its bodies in an order of its own
    /// ([`crate::numbering::Numbering`]) reads each target's pose there.
    pub(crate) fn renumber_targets(&mut self, slot: impl Fn(usize) -> usize) {
        for e in self.obs.edges.iter_mut() {
            e.target = slot(e.target);
        }
    }

    pub fn estimates(&self) -> &[Pose] {
        &self.obs.estimates
    }

    /// Replace the observers' estimates (campaign `estimate_error` events).
    pub(crate) fn set_estimates(&mut self, estimates: &[Pose]) {
        self.obs.estimates.copy_from_slice(estimates);
    }

    pub fn signals(&self) -> &[EdgeSignals] {
        &self.obs.signals
    }

    pub fn command(&self) -> Vec6 {
        self.command
    }

    /// Replace the leader's profile by a fixed body velocity (`None` = back
    /// to the profile). Followers have no profile: ignored.
    pub fn set_velocity_override(&mut self, v: Option<Vec6>) {
        if let LawState::Leader {
            velocity_override, ..
        } = &mut self.law
        {
            *velocity_override = v;
        }
    }

    /// The leader's velocity override (`None` for followers).
    pub fn velocity_override(&self) -> Option<Vec6> {
        match &self.law {
            LawState::Leader {
                velocity_override, ..
            } => *velocity_override,
            _ => None,
        }
    }

    pub fn sensor_pose(&self) -> &Pose {
        &self.obs.sensor
    }

    /// design.md §5 step 2: reconstruct `e_e` from this step's frames (one per
    /// edge, in edge order) and compute `V_wi(k)` and `u(k)` from the
    /// estimates at k. Returns the commanded body velocity.
    pub fn update(&mut self, t: f64, frames: &[Frame]) -> Vec6 {
        self.update_with(t, frames, false)
    }

    /// Whether this controller's image edges may be reconstructed outside
    /// it, in lane groups with other edges ([`crate::lanes`]): a follower
    /// with the first-order reconstruction (not the pose fit).
    pub fn takes_batch_reconstruction(&self) -> bool {
        !matches!(self.law, LawState::Leader { .. }) && !self.obs.pose_fit
    }

    /// The camera model its reconstruction uses.
    pub fn camera_model(&self) -> &CameraModel {
        &self.obs.model
    }

    /// Stores edge `e`'s `e_e` reconstructed from its image outside
    /// (bit-identical to [`reconstruct`] on the same inputs), for
    /// [`Self::update_reconstructed`].
    pub fn set_image_reconstruction(&mut self, e: usize, e_e: Option<Vec6>) {
        self.set_image_reconstruction_of(e, e_e.as_ref());
    }

    /// [`Self::set_image_reconstruction`] from a reference (a lane group's
    /// result): copied once into the signals, not moved through an
    /// `Option<Vec6>` on the stack.
    #[inline(always)]
    pub fn set_image_reconstruction_of(&mut self, e: usize, e_e: Option<&Vec6>) {
        let s = &mut self.obs.signals[e];
        s.measured = e_e.is_some();
        s.fit_fallback = false;
        // Stored in each branch: a `match` giving the value went through a
        // temporary on the stack.
        match e_e {
            Some(v) => s.e_e = *v,
            None => s.e_e = Vec6::zeros(),
        }
    }

    /// [`Self::update`] with every image edge's `e_e` already stored by
    /// [`Self::set_image_reconstruction`] (only when
    /// [`Self::takes_batch_reconstruction`]).
    pub fn update_reconstructed(&mut self, t: f64, frames: &[Frame]) -> Vec6 {
        debug_assert!(self.takes_batch_reconstruction());
        self.update_with(t, frames, true)
    }

    /// The gains of the pose law (4.1)/(4.6) without potentials, when
    /// that is this controller's law and its image edges are reconstructed
    /// outside ([`Self::takes_batch_reconstruction`]): then
    /// [`Self::update_reconstructed`] may be run in pieces, its edges'
    /// [`PoseLawEdge`]s computed outside ([`crate::lanes::ReconLawBatch`]):
    /// [`Self::begin_pose_law`], [`Self::pose_law_inputs`] and
    /// [`Self::set_pose_law_edge`] for every edge in edge order.
    pub fn pose_law_gains(&self) -> Option<&Gains> {
        match &self.law {
            LawState::Pose(law) if law.avoidance.is_none() && !self.obs.pose_fit => {
                Some(&law.gains)
            }
            _ => None,
        }
    }

    /// The first piece of [`Self::update_reconstructed`] under
    /// [`Self::pose_law_gains`]: the edges without an image reconstructed,
    /// `V_wi` started from zero.
    pub fn begin_pose_law(&mut self, frames: &[Frame]) {
        debug_assert!(self.pose_law_gains().is_some());
        self.obs.reconstruct(frames, true);
        self.command = Vec6::zeros();
    }

    /// [`Self::begin_pose_law`] when every edge's frame is rendered and
    /// reconstructed outside ([`crate::lanes::RenderLawBatch`]): no frame
    /// is read, each edge's `e_e` (measured or not) is stored by
    /// [`Self::set_image_reconstruction`] before its law edge.
    #[inline]
    pub fn begin_pose_law_rendered(&mut self) {
        debug_assert!(self.pose_law_gains().is_some());
        self.command = Vec6::zeros();
    }

    /// Edge `e`'s sensor `g_is`, estimate `ḡ`, bias `d` and `e_e`: the
    /// inputs of [`pose_law_edge`].
    pub fn pose_law_inputs(&self, e: usize) -> (&Pose, &Pose, &Vec3, &Vec6) {
        let obs = &self.obs;
        (
            &obs.sensor,
            &obs.estimates[e],
            &obs.edges[e].bias,
            &obs.signals[e].e_e,
        )
    }

    /// The body's command from the law's `v`: projected onto the plane
    /// for a planar body.
    #[inline]
    fn set_command(&mut self, v: Vec6) {
        self.command = if self.obs.planar {
            project_planar(&v)
        } else {
            v
        };
    }

    /// Stores edge `e`'s [`PoseLawEdge`] (bit-identical to [`pose_law_edge`]
    /// on [`Self::pose_law_inputs`]) and adds its terms to `V_wi` as
    /// `pose_4_1` does; the last edge completes the update.
    #[inline(always)]
    pub fn set_pose_law_edge(&mut self, e: usize, r: &PoseLawEdge) {
        let LawState::Pose(law) = &self.law else {
            debug_assert!(false, "set_pose_law_edge under another law");
            return;
        };
        let v_d = law.v_d;
        self.command += r.term;
        if e == 0 {
            self.command += ad_translation_apply(&self.obs.edges[0].bias, &v_d);
        }
        let sig = &mut self.obs.signals[e];
        sig.e_c = r.e_c;
        sig.u = if law.feedforward { r.u + v_d } else { r.u };
        if e + 1 == self.obs.edges.len() {
            self.set_command(self.command);
        }
    }

    fn update_with(&mut self, t: f64, frames: &[Frame], images_done: bool) -> Vec6 {
        // The leader follows its profile and measures nothing.
        if !matches!(self.law, LawState::Leader { .. }) {
            self.obs.reconstruct(frames, images_done);
        }
        let obs = &mut self.obs;
        let v = match &mut self.law {
            LawState::Leader {
                profile,
                velocity_override,
            } => velocity_override.unwrap_or_else(|| profile.at(t)),
            LawState::Attitude { v, gains } => attitude_3_1(obs, v, gains),
            LawState::Pose(law) => pose_4_1(obs, law),
            LawState::VelocityObserver {
                k_v,
                gains,
                observer,
                u_v,
            } => velocity_observer_5_3(obs, *k_v, gains, observer, u_v),
            LawState::RingAttitude { v, gains } => ring_5_11(obs, v, gains),
            LawState::DynamicPose(law) => dynamic_pose_5_17(t, obs, law),
        };
        self.set_command(v);
        if let LawState::DynamicPose(law) = &mut self.law {
            law.observer_velocity = law.own_velocity;
        }
        self.command
    }

    /// Heap bytes this controller owns (capacity × element size of its
    /// arrays) and the heap blocks they are in: its share of
    /// [`crate::sim::Simulation::footprint`].
    pub fn heap_bytes(&self) -> (usize, usize) {
        fn vec<T>(v: &Vec<T>) -> (usize, usize) {
            let b = v.capacity() * std::mem::size_of::<T>();
            (b, usize::from(b > 0))
        }
        fn slice<T>(v: &[T]) -> (usize, usize) {
            let b = std::mem::size_of_val(v);
            (b, usize::from(b > 0))
        }
        let parts = [
            slice(&self.obs.edges),
            slice(&self.obs.estimates),
            slice(&self.obs.signals),
        ];
        let law = match &self.law {
            LawState::Leader { profile, .. } => {
                let mut t = vec(&profile.segments);
                for s in &profile.segments {
                    for c in &s.velocity {
                        let (b, n) = vec(&c.terms);
                        t = (t.0 + b, t.1 + n);
                    }
                }
                t
            }
            LawState::VelocityObserver { observer, .. } => {
                let (b, n) = observer.heap_bytes();
                (b + std::mem::size_of::<VelocityObserver>(), n + 1)
            }
            LawState::DynamicPose(law) => {
                let a = law.pose.avoidance.as_ref().map_or(0, |_| 1);
                (
                    std::mem::size_of::<DynamicPoseLaw>() + a * std::mem::size_of::<Avoidance>(),
                    1 + a,
                )
            }
            LawState::Pose(law) if law.avoidance.is_some() => (std::mem::size_of::<Avoidance>(), 1),
            _ => (0, 0),
        };
        parts
            .into_iter()
            .chain([law])
            .fold((0, 0), |(b, n), (b1, n1)| (b + b1, n + n1))
    }

    /// design.md §5 step 3: `ḡ(k+1) = exp(−h Ad(g_is⁻¹)V_wi)^ ḡ(k) exp(h u)^`,
    /// with the inputs computed by the last [`Controller::update`].
    pub fn advance_observers(&mut self, h: f64) {
        let Some(xi_left) = self.begin_observer_advance(h) else {
            return;
        };
        let left = exp_se3(&xi_left);
        for e in 0..self.obs.estimates.len() {
            let right = exp_se3(&self.observer_right_twist(e, h));
            let est = &mut self.obs.estimates[e];
            *est = left.compose(est).compose(&right);
        }
    }

    /// [`Self::advance_observers`] with the estimates updated outside, in
    /// lane groups ([`crate::lanes::MotionBatch`], bit-identical): advances
    /// the velocity observer (5.3c) and returns `ξ_L = −h Ad(g_is⁻¹) V_wi`;
    /// `None` (nothing advances) for a body without observers. Then each
    /// edge `e`'s `exp(ξ_L)^ ḡ exp(ξ_R)^`, with
    /// [`Self::observer_right_twist`], goes to [`Self::set_advanced_estimate`].
    pub fn begin_observer_advance(&mut self, h: f64) -> Option<Vec6> {
        if !self.begin_observer_advance_outside(h) {
            return None;
        }
        Some(ad_apply(&self.obs.sensor.inverse(), self.observer_velocity_ref()) * -h)
    }

    /// [`Self::begin_observer_advance`] with `ξ_L` computed outside too
    /// ([`crate::lanes::MotionBatch::push_observer_of`], from
    /// [`Self::sensor_pose`], [`Self::observer_velocity`] and `h`):
    /// advances the velocity observer; `false` (nothing advances) for a
    /// body without observers.
    #[inline]
    pub fn begin_observer_advance_outside(&mut self, h: f64) -> bool {
        if self.obs.estimates.is_empty() {
            return false;
        }
        if let LawState::VelocityObserver { observer, u_v, .. } = &mut self.law {
            // (5.3c): x̄_v with u_v held over the step.
            observer.advance(u_v, h);
        }
        true
    }

    /// `ξ_R = h u` of edge `e` (see [`Self::begin_observer_advance`]).
    pub fn observer_right_twist(&self, e: usize, h: f64) -> Vec6 {
        self.obs.signals[e].u * h
    }

    /// Edge `e`'s estimate advanced outside (see [`Self::begin_observer_advance`]).
    pub fn set_advanced_estimate(&mut self, e: usize, g: Pose) {
        self.obs.estimates[e] = g;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Model;

    fn model(text: &str) -> Model {
        Model::from_toml(text, "models/test.toml").expect("valid scenario")
    }

    /// Body 1 (a follower) of each law's scenario, with its estimates at the truth.
    fn follower(text: &str) -> (Model, Controller) {
        let m = model(text);
        let est = m
            .edges_of(1)
            .map(|(_, ed)| {
                m.bodies[1]
                    .initial
                    .inv_compose(&m.bodies[ed.target].initial)
            })
            .collect();
        let c = crate::sim::build_controller(&m, 1, est);
        (m, c)
    }

    const ATTITUDE: &str = include_str!("../../models/ch3_attitude_gain_a.toml");
    const POSE: &str = include_str!("../../models/ch4_pose.toml");
    const OBSERVER: &str = include_str!("../../models/ch5_velocity_observer.toml");
    const RING: &str = include_str!("../../models/ch5_ring.toml");
    const DYNAMIC: &str = include_str!("../../models/ch5_dynamic_pose.toml");

    #[test]
    fn each_law_keeps_its_own_state_and_reports_its_role() {
        for (text, name) in [
            (ATTITUDE, "attitude"),
            (POSE, "pose"),
            (OBSERVER, "velocity_observer"),
            (RING, "ring_attitude"),
            (DYNAMIC, "dynamic_pose"),
        ] {
            let (m, c) = follower(text);
            assert_eq!(c.law.name(), name);
            let Role::Follower { law, gains } = c.role() else {
                panic!("{name}: body 1 is a follower");
            };
            // The role rebuilt from the state is the one it was built from.
            assert_eq!(law, m.law, "{name}");
            assert_eq!(Some(gains), m.bodies[1].gains, "{name}");
            assert_eq!(
                c.velocity_estimate().is_some(),
                name == "velocity_observer",
                "{name}"
            );
            assert_eq!(
                c.velocity_error().is_some(),
                name == "dynamic_pose",
                "{name}"
            );
        }
        let m = model(POSE);
        let leader = crate::sim::build_controller(&m, 0, vec![]);
        assert_eq!(leader.role(), Role::Leader(m.leader.clone()));
    }

    #[test]
    fn settings_of_another_law_are_refused_and_change_nothing() {
        let d = Dynamics {
            mass: 1.0,
            inertia: crate::se3::Mat3::identity(),
        };
        let a = Avoidance {
            r_c: 0.1,
            big_r_c: 0.5,
            chi_m: None,
            chi_big_m: std::f64::consts::FRAC_PI_2,
            gain: 1.0,
        };
        let (_, mut c) = follower(ATTITUDE);
        let before = c.clone();
        let e = c.set_dynamics(Some(d)).unwrap_err();
        assert_eq!(
            e.to_string(),
            "dynamics does not apply to a body running the attitude law"
        );
        let e = c.set_avoidance(Some(a)).unwrap_err();
        assert_eq!(e.setting, "avoidance");
        assert_eq!(
            (c.set_dynamics(None), c.set_avoidance(None)),
            (Ok(()), Ok(()))
        );
        c.measure_own_velocity(Vec6::repeat(1.0));
        c.set_velocity_override(Some(Vec6::repeat(2.0)));
        assert_eq!(
            c, before,
            "a follower has no override, a kinematic law no own velocity"
        );
        assert_eq!(c.velocity_override(), None);

        let (_, mut p) = follower(POSE);
        assert_eq!(p.set_avoidance(Some(a)), Ok(()));
        assert!(p.set_dynamics(Some(d)).is_err());
        let (_, mut dy) = follower(DYNAMIC);
        assert_eq!(
            (dy.set_avoidance(Some(a)), dy.set_dynamics(Some(d))),
            (Ok(()), Ok(()))
        );
        let m = model(POSE);
        let mut leader = crate::sim::build_controller(&m, 0, vec![]);
        assert_eq!(leader.set_dynamics(Some(d)).unwrap_err().law, "leader");
        leader.set_velocity_override(Some(Vec6::repeat(2.0)));
        assert_eq!(leader.velocity_override(), Some(Vec6::repeat(2.0)));
        assert_eq!(leader.update(0.0, &[]), Vec6::repeat(2.0));
    }

    #[test]
    fn the_dynamic_law_predicts_with_the_measured_velocity_the_others_with_the_command() {
        for text in [ATTITUDE, POSE, OBSERVER, RING, DYNAMIC] {
            let (m, mut c) = follower(text);
            let frames: Vec<Frame> = vec![Frame::Invalid; c.edges().len()];
            let own = Vec6::new(0.1, 0.2, 0.3, 0.4, 0.5, 0.6);
            c.measure_own_velocity(own);
            let v = c.update(m.time(0), &frames);
            let expect = if m.law.is_dynamic() { own } else { v };
            assert_eq!(c.observer_velocity(), expect, "{}", m.law.name());
        }
    }

    /// `set_image_reconstruction_of` (the lane groups' setter, by
    /// reference) stores what `set_image_reconstruction` stores: `e_e` bit
    /// for bit (−0 and NaN kept), zeros and not measured for `None`.
    #[test]
    fn image_reconstruction_by_reference_stores_what_the_value_setter_stores() {
        let bits = |s: &EdgeSignals| (s.e_e.map(f64::to_bits), s.measured, s.fit_fallback);
        let values = Vec6::new(-0.0, f64::NAN, 1.5, -2.25, f64::INFINITY, 1e-300);
        for e_e in [Some(values), None] {
            let (_, mut by_value) = follower(POSE);
            let (_, mut by_ref) = follower(POSE);
            for c in [&mut by_value, &mut by_ref] {
                // A previous step's signals, to be replaced.
                c.set_image_reconstruction(0, Some(Vec6::repeat(7.0)));
            }
            by_value.set_image_reconstruction(0, e_e);
            by_ref.set_image_reconstruction_of(0, e_e.as_ref());
            let (a, b) = (&by_value.signals()[0], &by_ref.signals()[0]);
            assert_eq!(bits(a), bits(b), "{e_e:?}");
            assert_eq!(a.measured, e_e.is_some());
        }
    }
}
