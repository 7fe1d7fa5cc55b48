//! The sampled-data closed loop (design.md §5) and the pieces every front end
//! shares: building controllers, capturing frames, one step, the fingerprint.

use crate::camera::{Lens, Mirror};
use crate::events::Action;
use crate::exact_sum::ExactSum;
use crate::features::{relative_sensor_pose, render_into, set_image, Frame};
use crate::lanes::{
    renders_in_lanes, Batch, MotionBatch, ReconLawBatch, RenderBatch, RenderLawBatch,
};
use crate::law::{Controller, EdgeSignals, LawKind, ObserverEdge, PoseLawEdge, Role};
use crate::metrics::{EdgeError, EdgeErrorTerms, EdgeTerm, Metrics};
use crate::noise::gaussian;
use crate::numbering::Numbering;
use crate::plant::Plant;
use crate::reconstruction::{pose_fit, reconstruct};
use crate::scenario::{Model, ObserverStart, Reconstruction};
use crate::se3::{Pose, Vec6};
use sha2::{Digest, Sha256};
use std::sync::{Mutex, PoisonError};

#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    #[error("observer start: body {observer} cannot fit the pose of body {target} from its first image ({reason})")]
    PoseFit {
        observer: u32,
        target: u32,
        reason: String,
    },
    #[error("diverged at step {step} (t = {time:.4} s): {reason}")]
    Diverged {
        step: u64,
        time: f64,
        reason: String,
    },
}

/// design.md §5 step 1 for one edge: body `target` rendered into body
/// `observer`'s camera from the true poses at step k, with the configured
/// pixel noise (keyed by seed, step and edge so every front adds the same).
pub fn capture(model: &Model, edge: usize, g_wi: &Pose, g_wj: &Pose, k: u64) -> Frame {
    let e = &model.edges[edge];
    let g_is = model.bodies[e.observer].camera.sensor_pose();
    let mut frame = Frame::Invalid;
    capture_into(model, edge, &g_is, &g_wi.inv_compose(g_wj), k, &mut frame);
    frame
}

/// [`capture`] from the observer's sensor pose `g_is` and the relative
/// pose `g_ij = g_wi⁻¹ g_wj` (both shared with the step's other uses of
/// them: the same values, the same bits), written into `out`.
pub fn capture_into(model: &Model, edge: usize, g_is: &Pose, g_ij: &Pose, k: u64, out: &mut Frame) {
    let pts = &model.bodies[model.edges[edge].target].points;
    capture_points_into(model, edge, pts, g_is, g_ij, k, out);
}

/// [`capture_into`] with the target's feature points `pts` given (a copy
/// of `model.bodies[target].points`: the simulator passes the one its
/// observer holds, next in memory to the rest of the edge's data, instead
/// of a random access into the bodies of a large network).
pub fn capture_points_into(
    model: &Model,
    edge: usize,
    pts: &crate::features::FeaturePoints,
    g_is: &Pose,
    g_ij: &Pose,
    k: u64,
    out: &mut Frame,
) {
    let e = &model.edges[edge];
    let cam = &model.bodies[e.observer].camera;
    let g_sj = g_is.inv_compose(g_ij);
    render_into(cam, &g_sj, pts, out);
    match model.reconstruction {
        Reconstruction::Oracle => {
            // The ideal sensor still needs the target in view.
            if out.is_valid() {
                *out = Frame::RelativePose(g_sj);
            }
        }
        Reconstruction::Image | Reconstruction::PoseFit => add_pixel_noise(model, edge, k, out),
    }
}

/// The pixel noise of step `k` on edge `edge`'s rendered image (design.md
/// §5 step 1), if the model has any; the second half of
/// [`capture_points_into`] for an image frame.
fn add_pixel_noise(model: &Model, edge: usize, k: u64, out: &mut Frame) {
    let e = &model.edges[edge];
    if let Frame::Image(img) = out {
        let std = model.noise.pixel_std;
        if std > 0.0 {
            for (c, f) in img.as_mut_slice().iter_mut().enumerate() {
                *f += std
                    * gaussian(
                        model.noise.seed,
                        k,
                        e.observer as u32,
                        e.target as u32,
                        c as u32,
                    );
            }
        }
    }
}

/// The observer edges of body `i` as its controller knows them.
pub fn observer_edges(model: &Model, i: usize) -> Vec<ObserverEdge> {
    model
        .edges_of(i)
        .map(|(_, e)| ObserverEdge {
            target: e.target,
            points: model.bodies[e.target].points,
            bias: e.bias,
        })
        .collect()
}

/// The observer start `g_is⁻¹ (I, d_ij)`: the desired relative pose of
/// body `i`'s edge `e` (index into `model.edges`) in its sensor frame.
fn desired_estimate(model: &Model, i: usize, e: usize) -> Pose {
    let g_is = model.bodies[i].camera.sensor_pose();
    g_is.inv_compose(&Pose::translation(model.edges[e].bias))
}

/// An estimate from one frame alone (no memory): a Gauss–Newton pose fit
/// on an image started from the desired pose (Appendix A's model), a
/// relative-pose frame as is. `Err` says why there is none.
fn fit_from_frame(model: &Model, i: usize, e: usize, frame: &Frame) -> Result<Pose, &'static str> {
    let target = model.edges[e].target;
    match frame {
        Frame::Image(img) => pose_fit(
            &model.bodies[i].camera.model,
            &model.bodies[target].points,
            img,
            &desired_estimate(model, i, e),
        )
        .ok_or("Gauss-Newton did not converge"),
        Frame::RelativePose(g) => Ok(*g),
        Frame::Invalid => Err("the target is not in view"),
    }
}

/// Initial estimates `ḡ_sj(0)` of body `i`'s observers. `first_frames` are
/// the step-0 frames of its edges (used by the pose fit); `initial_poses`
/// are the scenario's initial true poses (used by the `truth` start only).
pub fn initial_estimates(
    model: &Model,
    i: usize,
    initial_poses: &[Pose],
    first_frames: &[Frame],
) -> Result<Vec<Pose>, SimError> {
    let body = &model.bodies[i];
    let mut out = Vec::with_capacity(model.edges_of(i).len());
    for (n, (e, ed)) in model.edges_of(i).enumerate() {
        let est = match model.observer_start {
            ObserverStart::Truth => {
                relative_sensor_pose(&body.camera, &initial_poses[i], &initial_poses[ed.target])
            }
            ObserverStart::Desired => desired_estimate(model, i, e),
            ObserverStart::PoseFit => {
                let frame = first_frames.get(n).unwrap_or(&Frame::Invalid);
                fit_from_frame(model, i, e, frame).map_err(|reason| SimError::PoseFit {
                    observer: body.id,
                    target: model.bodies[ed.target].id,
                    reason: if matches!(frame, Frame::Invalid) {
                        "the target is not in view at t = 0".into()
                    } else {
                        reason.into()
                    },
                })?
            }
        };
        out.push(est);
    }
    Ok(out)
}

/// Estimates of body `i`'s observers after a cold restart (its agent
/// process was killed and started again: the controller lost its memory).
/// Whatever the scenario's `observer_start`, they come from this step's
/// frames only, never from the truth: a pose fit on a valid image started
/// from the desired pose, a relative-pose frame as is, and the desired pose
/// `g_is⁻¹ (I, d_ij)` when the frame is invalid or the fit fails (a restart
/// mid-run cannot stop the run).
pub fn restart_estimates(model: &Model, i: usize, frames: &[Frame]) -> Vec<Pose> {
    model
        .edges_of(i)
        .enumerate()
        .map(|(n, (e, _))| {
            let frame = frames.get(n).unwrap_or(&Frame::Invalid);
            fit_from_frame(model, i, e, frame).unwrap_or_else(|_| desired_estimate(model, i, e))
        })
        .collect()
}

/// The signals the metrics see, in global edge order: each controller's,
/// zero and unmeasured for the edges of a down body (its agent reports the same).
fn step_signals<'a>(
    controllers: &'a [Controller],
    down: &'a [bool],
) -> impl Iterator<Item = &'a EdgeSignals> + Clone {
    const NONE: &EdgeSignals = &EdgeSignals {
        e_e: crate::se3::Vec6::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        e_c: crate::se3::Vec6::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        u: crate::se3::Vec6::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        measured: false,
        fit_fallback: false,
    };
    controllers
        .iter()
        .zip(down)
        .flat_map(|(c, &d)| c.signals().iter().map(move |s| if d { NONE } else { s }))
}

/// Build body `i`'s controller from the model (measurements only from here on).
pub fn build_controller(model: &Model, i: usize, estimates: Vec<Pose>) -> Controller {
    let body = &model.bodies[i];
    // Under the ring law (5.11) there is no leader: body 1 runs the law too.
    let leaderless = matches!(model.law, LawKind::RingAttitude { .. });
    let role = match body.gains {
        Some(gains) if i > 0 || leaderless => Role::Follower {
            law: model.law,
            gains,
        },
        _ => Role::Leader(model.leader.clone()),
    };
    let follower = matches!(role, Role::Follower { .. });
    let mut c = Controller::new(
        role,
        body.camera.model,
        body.camera.sensor_pose(),
        model.planar,
        observer_edges(model, i),
        estimates,
    );
    c.set_pose_fit(model.reconstruction == Reconstruction::PoseFit);
    if follower {
        // Validation admits dynamics only under (5.17) and avoidance only
        // under the pose laws; what a hand-built model gives another law is
        // refused by the controller and has no effect.
        let _ = c.set_dynamics(body.dynamics);
        let _ = c.set_avoidance(model.avoidance);
    }
    c
}

/// [`build_controller`] for a simulator that keeps its bodies in `num`'s
/// slots: its edges' targets are slots.
fn build_controller_in_slots(
    model: &Model,
    num: &Numbering,
    i: usize,
    estimates: Vec<Pose>,
) -> Controller {
    let mut c = build_controller(model, i, estimates);
    c.renumber_targets(|t| num.slot(t));
    c
}

/// Body `i`'s plant: Newton–Euler (at rest) for dynamic-law followers,
/// kinematic otherwise.
pub fn build_plant(model: &Model, i: usize) -> Plant {
    let b = &model.bodies[i];
    match b.dynamics {
        Some(d) if model.law.is_dynamic() && i > 0 => {
            Plant::newton_euler(b.initial, d, crate::se3::Vec6::zeros())
        }
        _ => Plant::new(b.initial),
    }
}

/// SHA-256 of the final true poses then the final estimates (body index
/// order, edge order within a body), each pose as `p` then `R` row-major,
/// little-endian f64: the fingerprint all fronts share.
pub fn state_fingerprint<'a>(
    poses: impl IntoIterator<Item = &'a Pose>,
    estimates: impl IntoIterator<Item = &'a Pose>,
) -> String {
    let mut h = Sha256::new();
    for g in poses.into_iter().chain(estimates) {
        for x in g.to_array() {
            h.update(x.to_le_bytes());
        }
    }
    crate::summary::hex(&h.finalize())
}

/// One edge's quantities of a step, as the divergence report names them.
#[derive(Debug, Clone, Copy)]
pub struct EdgeQuantities {
    /// The target's body id.
    pub target: u32,
    pub e_e_finite: bool,
    pub e_c_finite: bool,
    pub u_finite: bool,
    pub estimate_finite: bool,
}

impl EdgeQuantities {
    /// Which of an edge's signals and estimate are finite.
    pub fn of(target: u32, s: &EdgeSignals, estimate: &Pose) -> Self {
        let finite = |v: &Vec6| v.iter().all(|x| x.is_finite());
        EdgeQuantities {
            target,
            e_e_finite: finite(&s.e_e),
            e_c_finite: finite(&s.e_c),
            u_finite: finite(&s.u),
            estimate_finite: estimate.is_finite(),
        }
    }
}

/// The first quantity of a step that is not a finite number, named with its
/// body id and edge (design.md §6): body by body (`(id, edges, command
/// V_wi)`), each body's edges in order (`e_e`, then `e_c`, `u`, the
/// estimate), then its command; then the true poses (`(id, finite)`).
/// `visync run` and the agents' coordinator both name the culprit through
/// this one function, so both fronts report the same reason.
pub fn name_non_finite<B, E>(
    bodies: B,
    poses: impl IntoIterator<Item = (u32, bool)>,
) -> Option<String>
where
    B: IntoIterator<Item = (u32, E, bool)>,
    E: IntoIterator<Item = EdgeQuantities>,
{
    for (i, edges, command_finite) in bodies {
        for q in edges {
            let bad = [
                (
                    q.e_e_finite,
                    "e_e (reconstruction J†(f − f̄) from the image)",
                ),
                (q.e_c_finite, "control error e_c"),
                (q.u_finite, "observer input u"),
                (q.estimate_finite, "estimate ḡ"),
            ]
            .into_iter()
            .find(|(ok, _)| !ok);
            if let Some((_, what)) = bad {
                return Some(format!(
                    "body {i}: {what} of its edge to body {} is not finite",
                    q.target
                ));
            }
        }
        if !command_finite {
            return Some(format!("body {i}: command V_w{i} is not finite"));
        }
    }
    poses
        .into_iter()
        .find(|(_, ok)| !ok)
        .map(|(i, _)| format!("body {i}: true pose is not finite"))
}

/// The divergence test of design.md §6 on one step's state: ‖x(k)‖, every
/// estimate and every true pose (body order). `None` while all is well.
pub fn divergence_reason<'a>(
    x: f64,
    mut estimates: impl Iterator<Item = &'a Pose>,
    poses: impl Iterator<Item = &'a Pose>,
    bound: f64,
) -> Option<String> {
    if !x.is_finite() || estimates.any(|g| !g.is_finite()) {
        Some("a state or error became non-finite".to_string())
    } else if x > bound {
        Some(format!(
            "‖x‖ = {x:.3e} exceeds the divergence bound {bound:.1e}"
        ))
    } else {
        poses
            .enumerate()
            .find(|(_, p)| !p.is_finite() || p.p.norm() > bound)
            .map(|(i, p)| {
                format!(
                    "body {} at |p| = {:.3e} exceeds the divergence bound {bound:.1e}",
                    i + 1,
                    p.p.norm()
                )
            })
    }
}

/// The monolithic in-process simulator (`visync run`).
///
/// Serialised (the FMU state) by hand, [`SimulationView`]: the same fields
/// in the same order as this derive reads them, the plants with their
/// poses from `poses` (which a fused step of kinematic plants keeps alone).
#[derive(serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Debug, Clone)]
pub struct Simulation {
    model: Model,
    /// The order the simulator keeps its bodies and edges in (design.md
    /// §5.1, "Numbering and the split"): every per-body and per-edge array
    /// below is in its slots, each controller's targets are slots; every
    /// output is in the model's order.
    numbering: Numbering,
    plants: Vec<Plant>,
    controllers: Vec<Controller>,
    /// Scratch for the frames of one block of bodies, a run of
    /// `block_cap` frames per worker: a frame is captured and read within
    /// the block that senses its edge (design.md §5 "Blocks"), so a step
    /// writes 144 bytes an edge into the first-level cache instead of
    /// streaming an array of every edge's frame through memory.
    #[serde(skip)]
    frames: Vec<Frame>,
    k: u64,
    metrics: Metrics,
    diverged: Option<SimError>,
    /// Edges whose frames are dropped (delivered invalid): fault injection.
    dropped: Vec<bool>,
    /// Scratch for the true edge errors of one block, like `frames`.
    #[serde(skip)]
    errors: Vec<EdgeErrorTerms>,
    /// Each thread's exact sum of its edges' terms of ‖x(k)‖² (a recorded
    /// step's `sense` adds them, `observe` drains them into the step's):
    /// one a thread, each on lines of its own.
    #[serde(skip)]
    sums: Vec<ExactSum>,
    /// The most edges a block of [`StepInput::sense`] can have
    /// (`BLOCK_EDGES − 1` + the most edges of a body): each worker's share
    /// of `frames` and `errors`.
    #[serde(skip)]
    block_cap: usize,
    /// The plants' poses, contiguous (96 bytes a body instead of a whole
    /// [`Plant`]): what every edge reads of its target, at random in a
    /// large tree: the poses at k during a step. Refreshed by
    /// [`Self::advance`], or swapped with `next_poses` by a fused step.
    #[serde(skip)]
    poses: Vec<Pose>,
    /// The poses at k+1 a fused step writes (its bodies read only `poses`,
    /// the poses at k); swapped with `poses` once the step is healthy.
    #[serde(skip)]
    next_poses: Vec<Pose>,
    /// A fused step of kinematic plants only (every plant of a fusable
    /// law, `build_plant`): the plants' poses live in `poses` alone, so the
    /// step reads and writes no [`Plant`] (104 bytes a body); `plants`
    /// keep the poses they had (read through [`Self::true_pose`], written
    /// back by the serialisation and before any other advance).
    #[serde(skip)]
    poses_only: bool,
    /// Each body's camera as the render reads it beside the model its
    /// controller holds ([`Optics`]: 32 bytes a body, contiguous; not three
    /// lines of each body model a step).
    #[serde(skip)]
    lenses: Vec<Optics>,
    /// A fused step's log of the estimates at k (edge order): what a
    /// diverged fused step restores, so that it leaves the state at k.
    #[serde(skip)]
    saved_estimates: Vec<Pose>,
    /// Scratch for the per-step metric terms of every edge, filled and
    /// summed by the step's workers.
    #[serde(skip)]
    terms: Vec<EdgeTerm>,
    /// Bodies that are down (their agent process killed or paused):
    /// motionless, invisible, their controller not updated.
    #[serde(default)]
    down: Vec<bool>,
    /// Bodies whose controller restarts cold from the next step's frames.
    #[serde(default)]
    cold: Vec<bool>,
    /// Worker threads of a step (0 or 1: the calling thread only). Each
    /// body's update reads only the state at k, so the split changes no bit.
    #[serde(skip)]
    threads: usize,
    /// `edge_start[s]`: the edge slot of slot `s`'s first edge (edges are
    /// stored by observer); `edge_start[n]` = the number of edges.
    #[serde(skip)]
    edge_start: Vec<usize>,
    /// The step's workers beside the calling thread (design.md §5.1):
    /// started by the first step that splits its work, joined on drop.
    #[serde(skip)]
    workers: crate::pool::Workers,
}

/// What every body's update reads of the state at step k (shared by the
/// workers of a step; nothing here is written during it).
#[derive(Clone, Copy)]
struct StepInput<'a> {
    model: &'a Model,
    numbering: &'a Numbering,
    poses: &'a [Pose],
    lenses: &'a [Optics],
    down: &'a [bool],
    dropped: &'a [bool],
    k: u64,
    pass: Pass,
    bound: f64,
    /// Step k's per-edge metric record ([`Pass::Step`] only).
    record: Option<crate::metrics::EdgeRule>,
    /// Fused step ([`Simulation::fusable`]): each block also advances its
    /// bodies' observers and plants (design.md §5 steps 3–4, sampling
    /// period `h`) once they are sensed, into the chunk's `next_poses`, the
    /// estimates at k logged into `saved`.
    fuse: Option<f64>,
    /// [`Simulation::poses_only`] (fused steps only): the chunks hold no
    /// plants, each body's pose at k is `poses[i]`.
    poses_only: bool,
    /// Prefetch the next blocks' data ([`StepInput::prefetch_ahead`]):
    /// networks of [`PREFETCH_BODIES`] bodies or more only.
    prefetch: bool,
    /// Write a fused step's write-only arrays with non-temporal stores
    /// ([`stream_poses`]): networks of [`STREAM_BODIES`] bodies or more
    /// only.
    stream: bool,
}

/// What a body's [`Lens`] holds beyond its camera model (which its
/// controller holds, in the line the render reads for `g_is`): two lenses
/// a cache line instead of one.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Optics {
    fov_half_angle: Option<f64>,
    mirror: Mirror,
}

impl Optics {
    fn of(camera: &crate::camera::Camera) -> Self {
        Optics {
            fov_half_angle: camera.fov_half_angle,
            mirror: camera.mirror,
        }
    }
}

/// Which pass over the bodies [`Simulation::sense`] makes.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Pass {
    /// `Simulation::new`: the signals at k = 0 from the frames captured
    /// there (no capture, no restart, nothing recorded).
    Initial,
    /// `Simulation::evaluate_current_step`: capture and update on a copy,
    /// for the outputs at t_k (no restart, nothing recorded).
    Evaluate,
    /// `Simulation::step`: capture, cold restarts, update, record step k.
    Step,
}

/// What a worker found of the divergence test (design.md §6) on its bodies
/// at step k: the serial part builds the message only when one fails.
#[derive(Clone, Copy)]
struct Health {
    estimates_finite: bool,
    poses_ok: bool,
    /// The smallest edge distance of these bodies' edges (metrics).
    min_distance: f64,
}

impl Health {
    const OK: Health = Health {
        estimates_finite: true,
        poses_ok: true,
        min_distance: f64::INFINITY,
    };
    /// Commutative and associative, bit for bit, so that the health of a
    /// step is the same however its pieces fall to threads: the flags are
    /// `&&`s, and `f64::min` returns the other operand of a NaN and is
    /// exact otherwise; its one order-dependent case, `min(0.0, -0.0)`,
    /// cannot occur, as a distance is a norm (never −0).
    fn and(self, o: Health) -> Health {
        Health {
            estimates_finite: self.estimates_finite && o.estimates_finite,
            poses_ok: self.poses_ok && o.poses_ok,
            min_distance: self.min_distance.min(o.min_distance),
        }
    }
}

/// The bodies `first..first + controllers.len()` of one worker, and their
/// edges from `edge0` on (`frames` and `errors`: the worker's scratch,
/// the block's edges in its front, block-local indices).
struct BodyChunk<'a> {
    first: usize,
    edge0: usize,
    controllers: &'a mut [Controller],
    plants: &'a mut [Plant],
    /// The poses at k+1 of these bodies (written by a fused step only).
    next_poses: &'a mut [Pose],
    /// Their edges' estimates at k (written by a fused step only).
    saved: &'a mut [Pose],
    cold: &'a mut [bool],
    /// Scratch: at least as many as the largest block's edges.
    frames: &'a mut [Frame],
    /// Scratch, like `frames`.
    errors: &'a mut [EdgeErrorTerms],
    terms: &'a mut [EdgeTerm],
    /// Their edges' metric records (written by [`Pass::Step`] only).
    tracks: &'a mut [crate::metrics::EdgeTrack],
}

impl<'a> BodyChunk<'a> {
    /// The bodies from `b` on and their edges (from `e` on), `self`
    /// keeping those before: a run cut at a piece's boundary
    /// ([`crate::pool::Pool::claim`]). An array left empty (not used by
    /// this step) stays empty in both; the scratch is the thread's.
    fn split_off(&mut self, b: usize, e: usize) -> BodyChunk<'a> {
        let (nb, ne) = (b - self.first, e - self.edge0);
        BodyChunk {
            first: b,
            edge0: e,
            controllers: take_back(&mut self.controllers, nb),
            plants: take_back(&mut self.plants, nb),
            next_poses: take_back(&mut self.next_poses, nb),
            saved: take_back(&mut self.saved, ne),
            cold: take_back(&mut self.cold, nb),
            frames: &mut [],
            errors: &mut [],
            terms: take_back(&mut self.terms, ne),
            tracks: take_back(&mut self.tracks, ne),
        }
    }
}

/// The bodies `first..first + controllers.len()` of a step's advance
/// ([`Simulation::advance`]).
struct Bodies<'a> {
    first: usize,
    controllers: &'a mut [Controller],
    plants: &'a mut [Plant],
    poses: &'a mut [Pose],
}

impl<'a> Bodies<'a> {
    /// The bodies from `b` on, `self` keeping those before.
    fn split_off(&mut self, b: usize) -> Bodies<'a> {
        let n = b - self.first;
        Bodies {
            first: b,
            controllers: take_back(&mut self.controllers, n),
            plants: take_back(&mut self.plants, n),
            poses: take_back(&mut self.poses, n),
        }
    }
}

/// The most controllers of a block that [`StepInput::sense_block`] may
/// render, reconstruct and update in one pass (`RenderLawBatch`); a block
/// has [`BLOCK_EDGES`] edges or so, the others take the passes apart.
const RENDERED_MOST: usize = 32;

/// Edges of one block of [`StepInput::sense`]: the block's controllers,
/// frames, errors and terms (≈ 1.5 kB an edge) stay in the first-level
/// cache from its first pass to its last (BENCHMARKS.md, session 7).
const BLOCK_EDGES: usize = 16;

/// Ask the core to bring every cache line of `xs` into its second-level
/// cache (a hint: no value changes, no fault on any address; a no-op off
/// x86-64). [`StepInput::sense`] names the next blocks' data while it
/// senses this one, so that it arrives while this block computes: a
/// target's pose is read at random in a large tree (a miss no stream
/// prefetcher foresees), and a step streams a dozen arrays at once.
#[inline(always)]
fn prefetch<T>(xs: &[T]) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T1};
        let bytes = std::mem::size_of_val(xs);
        let p = xs.as_ptr().cast::<i8>();
        let mut o = 0;
        while o < bytes {
            // SAFETY: SSE is part of x86-64; a prefetch reads nothing the
            // program sees and never faults, whatever the address.
            unsafe { _mm_prefetch::<_MM_HINT_T1>(p.wrapping_add(o)) };
            o += 64;
        }
        if bytes > 0 {
            // The last byte's line (a 96-byte pose spans two).
            unsafe { _mm_prefetch::<_MM_HINT_T1>(p.wrapping_add(bytes - 1)) };
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = xs;
}

/// Copy `src` into `dst` (of the same length) with non-temporal stores
/// (x86-64; plain stores elsewhere): the bytes go to memory without the
/// read for ownership a plain store of a line not in the caches costs,
/// nor displacing what the step reads. For the arrays a fused step writes
/// and no one reads before the next step (the log of the estimates, the
/// poses at k+1) in networks too large for the caches
/// ([`STREAM_BODIES`]; only `sense_run::<true>` calls it, so the
/// smaller networks' code is what it was). The same bytes as
/// `copy_from_slice`.
///
/// # Safety
///
/// The thread calls [`fence_streams`] before anything (it or another
/// thread) accesses `dst` again: non-temporal stores are ordered by no
/// other synchronisation.
#[inline(always)]
unsafe fn stream_poses(dst: &mut [Pose], src: &[Pose]) {
    assert_eq!(dst.len(), src.len());
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{__m128i, _mm_loadu_si128, _mm_stream_si128, _mm_stream_si64};
        // A pose is twelve `f64`s and nothing else (no padding): its bytes
        // are twelve 8-byte words, whatever the order of its fields.
        const WORDS: usize = 12;
        const _: () = assert!(std::mem::size_of::<Pose>() == 8 * WORDS);
        const _: () = assert!(std::mem::align_of::<Pose>() == 8);
        // 16-byte aligned (what `_mm_stream_si128` needs): if the first
        // pose is, every pose is (96 bytes apart); the allocator's blocks
        // are.
        let aligned = (dst.as_ptr() as usize).is_multiple_of(16);
        for (g, p) in dst.iter_mut().zip(src) {
            let (d, s) = (
                (g as *mut Pose).cast::<i64>(),
                (p as *const Pose).cast::<i64>(),
            );
            if aligned {
                // SAFETY: SSE2 is part of x86-64; `s` and `d` point to a
                // pose each (twelve words), `d` 16-byte aligned
                // (`_mm_loadu_si128` needs no alignment); `&mut` and `&`
                // slices do not overlap.
                unsafe {
                    for w in (0..WORDS).step_by(2) {
                        let x = _mm_loadu_si128(s.add(w).cast::<__m128i>());
                        _mm_stream_si128(d.add(w).cast::<__m128i>(), x);
                    }
                }
            } else {
                // SAFETY: as above, a word at a time (8-byte aligned: a
                // pose's alignment).
                unsafe {
                    for w in 0..WORDS {
                        _mm_stream_si64(d.add(w), *s.add(w));
                    }
                }
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    dst.copy_from_slice(src);
}

/// Order the non-temporal stores of [`stream_poses`] before this
/// thread's later stores (the pool's signal that a piece is done), so that
/// whoever reads the arrays next sees them; a no-op off x86-64.
#[inline(always)]
fn fence_streams() {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: SSE is part of x86-64.
    unsafe {
        std::arch::x86_64::_mm_sfence()
    };
}

/// The smallest network whose step prefetches (≈ 1 MB of arrays at ≈ 2 kB
/// a body, the second-level cache of a core): a smaller one stays in the
/// caches from step to step, where a prefetch only costs its instructions
/// (≈ 100 an edge-step, +3% on the 10²-body tree; BENCHMARKS.md session 10).
const PREFETCH_BODIES: usize = 512;

/// The smallest network whose fused step writes its write-only arrays
/// with non-temporal stores ([`stream_poses`]): ≈ 32 MB of arrays at
/// ≈ 2 kB a body, the last-level cache of this machine. A smaller
/// network's arrays stay in that level from step to step, where the
/// streams would send to memory what the next step reads (the 10³ and
/// 10⁴ trees ≈ 2% slower with them, the 2·10⁴ one ≈ 2% faster;
/// BENCHMARKS.md session 13).
const STREAM_BODIES: usize = 16_384;

/// Pieces of the prefetch a block spreads over its work
/// ([`StepInput::prefetch_ahead`]).
const AHEAD_PIECES: usize = 8;
/// Of which this many are spread over the pushes of its bodies (which run
/// the lane kernels as the groups fill: ≈ 70% of a block's time), the
/// others over the bodies' advance (before it when the step is not
/// fused). 8 and 6 were the fastest of the splits tried (4 / 3, 6 / 5,
/// 8 / 7, 12 / 9, 16 / 12).
const AHEAD_IN_PUSHES: usize = 6;

/// The run after a block (from the next block on) and the block's size:
/// what [`StepInput::prefetch_ahead`] names.
#[derive(Clone, Copy)]
struct Ahead<'r> {
    /// The first body of `controllers`.
    b: usize,
    nb: usize,
    ne: usize,
    controllers: &'r [Controller],
    plants: &'r [Plant],
    terms: &'r [EdgeTerm],
    tracks: &'r [crate::metrics::EdgeTrack],
}

impl<'r> Ahead<'r> {
    fn new(
        b: usize,
        (nb, ne): (usize, usize),
        controllers: &'r [Controller],
        plants: &'r [Plant],
        terms: &'r [EdgeTerm],
        tracks: &'r [crate::metrics::EdgeTrack],
    ) -> Self {
        Ahead {
            b,
            nb,
            ne,
            controllers,
            plants,
            terms,
            tracks,
        }
    }
}

/// Pieces `next..end` of a block's prefetch ([`StepInput::prefetch_ahead`])
/// issued evenly over `len` steps of its work: [`Self::before`] step `n`
/// issues the pieces due by then, [`Self::rest`] any left (a block of one
/// body reaches only its first).
struct Spread<'s, 'a> {
    input: &'s StepInput<'a>,
    ahead: Option<&'s Ahead<'s>>,
    first: usize,
    next: usize,
    end: usize,
    len: usize,
}

impl Spread<'_, '_> {
    #[inline(always)]
    fn before(&mut self, n: usize) {
        let Some(a) = self.ahead else { return };
        let count = self.end - self.first;
        while self.next < self.end && n * count >= (self.next - self.first) * self.len {
            self.input.prefetch_ahead(a, self.next);
            self.next += 1;
        }
    }

    #[inline(always)]
    fn rest(&mut self) {
        let Some(a) = self.ahead else { return };
        for p in self.next..self.end {
            self.input.prefetch_ahead(a, p);
        }
        self.next = self.end;
    }
}

/// The first block of a run's `controllers`: (bodies, edges), whole
/// bodies up to [`BLOCK_EDGES`] edges, at least one body.
fn block_len(controllers: &[Controller]) -> (usize, usize) {
    let (mut nb, mut ne) = (0, 0);
    while nb < controllers.len() && (ne < BLOCK_EDGES || nb == 0) {
        ne += controllers[nb].edges().len();
        nb += 1;
    }
    (nb, ne)
}

/// `xs[r]`, or empty where `r` runs past the end.
fn part<T>(xs: &[T], r: std::ops::Range<usize>) -> &[T] {
    let end = r.end.min(xs.len());
    &xs[r.start.min(end)..end]
}

impl StepInput<'_> {
    /// design.md §5 steps 1–2 for a run of bodies, in blocks of about
    /// [`BLOCK_EDGES`] edges (whole bodies): each block passes through every
    /// phase of [`Self::sense_block`] before the next is touched, so a large
    /// network's data is read from memory once a step instead of once a
    /// phase. Every body's result depends on its own data and the poses at
    /// k only (a lane group is bit-identical to the scalar path on each of
    /// its edges, `crate::lanes`), so the block boundaries change no bit.
    /// `x2`: the thread's exact sum of ‖x(k)‖², to which a recorded step
    /// adds its edges' terms.
    fn sense(&self, chunk: BodyChunk<'_>, x2: &mut ExactSum) -> Health {
        // Two compilations, so that a network that does not stream (below
        // [`STREAM_BODIES`] bodies, or not fused) runs the code it ran
        // before the streams, with no branch for them.
        if self.fuse.is_some() && self.stream {
            self.sense_run::<true>(chunk, x2)
        } else {
            self.sense_run::<false>(chunk, x2)
        }
    }

    /// [`Self::sense`]; `STREAM`: a fused step's write-only arrays (the
    /// log of the estimates, the poses at k+1) written with non-temporal
    /// stores ([`stream_poses`]).
    fn sense_run<const STREAM: bool>(&self, chunk: BodyChunk<'_>, x2: &mut ExactSum) -> Health {
        let BodyChunk {
            first,
            edge0,
            mut controllers,
            mut plants,
            mut next_poses,
            mut saved,
            mut cold,
            frames,
            errors,
            mut terms,
            mut tracks,
        } = chunk;
        let mut health = Health::OK;
        let fused = self.fuse.is_some();
        // One for the run (each block leaves it empty): not built per block.
        let mut render_law = RenderLawBatch::default();
        let (mut b, mut e) = (first, edge0);
        if self.prefetch && !controllers.is_empty() {
            let (nb, ne) = block_len(controllers);
            self.prefetch_first(&Ahead::new(b, (nb, ne), controllers, plants, terms, tracks));
        }
        while !controllers.is_empty() {
            let (nb, ne) = block_len(controllers);
            let block = BodyChunk {
                first: b,
                edge0: e,
                controllers: take_front(&mut controllers, nb),
                plants: take_front(&mut plants, if self.poses_only { 0 } else { nb }),
                next_poses: take_front(&mut next_poses, if fused { nb } else { 0 }),
                saved: take_front(&mut saved, if fused { ne } else { 0 }),
                cold: take_front(&mut cold, nb),
                // The scratch's front: every block writes its frames and
                // errors before it reads them.
                frames: &mut frames[..ne],
                errors: &mut errors[..ne],
                terms: take_front(&mut terms, ne),
                tracks: take_front(&mut tracks, ne),
            };
            // The run after this block, for the prefetches this block
            // spreads over its phases.
            let ahead = self
                .prefetch
                .then(|| Ahead::new(b + nb, (nb, ne), controllers, plants, terms, tracks));
            let tally = (&mut health, &mut *x2);
            self.sense_block::<STREAM>(block, &mut render_law, ahead.as_ref(), tally);
            b += nb;
            e += ne;
        }
        if STREAM {
            // What `stream_poses` asks of the blocks' streams: the arrays
            // are read after this run only (the next step, a restore).
            fence_streams();
        }
        health
    }

    /// A run's first block has no block before it to prefetch its data
    /// while it works: its own arrays at once (the controllers' arrays, the
    /// per-body and per-edge arrays), then what a block before it would
    /// have spread ([`Self::prefetch_ahead`] from `a`, the run from the
    /// first block on: the first block's targets' poses, the second's
    /// arrays, the third's controllers). Without it each of a
    /// split step's pieces began with ≈ 5 µs of misses, 6–8% of the work of
    /// 40 pieces (BENCHMARKS.md session 17); hints only, no bit depends on
    /// them.
    fn prefetch_first(&self, a: &Ahead<'_>) {
        let (b, nb, ne) = (a.b, a.nb, a.ne);
        for c in &a.controllers[..nb] {
            prefetch(c.edges());
            prefetch(c.estimates());
            prefetch(c.signals());
        }
        prefetch(part(a.plants, 0..nb));
        prefetch(part(a.terms, 0..ne));
        prefetch(part(a.tracks, 0..ne));
        prefetch(part(self.poses, b..b + nb));
        prefetch(part(self.lenses, b..b + nb));
        for p in 0..AHEAD_PIECES {
            self.prefetch_ahead(a, p);
        }
    }

    /// Piece `p` of [`AHEAD_PIECES`] of what the next blocks of a run
    /// read (see [`prefetch`]; hints only, no bit depends on them), taking
    /// them to be as large as the block being sensed (`a`: the run after
    /// it): the targets' poses of the next block, named by its
    /// controllers' edges (prefetched one block earlier, their headers two
    /// blocks earlier: `model.edges` is not read); the controllers' edge,
    /// estimate and signal arrays and the per-body and per-edge arrays of
    /// the block after it; the controllers of the third block. A block
    /// issues the pieces spread over its work ([`AHEAD_IN_PUSHES`]): the
    /// whole prefetch at once, a burst of several hundred lines, made the
    /// 10⁵-body tree ≈ 15% slower (BENCHMARKS.md session 13), as if the
    /// core waited once its misses in flight were at their limit.
    fn prefetch_ahead(&self, a: &Ahead<'_>, p: usize) {
        let Ahead {
            b,
            nb,
            ne,
            controllers,
            plants,
            terms,
            tracks,
        } = *a;
        let (bodies, edges) = (controllers.len(), terms.len());
        // Piece p of the range lo..hi.
        let piece = |lo: usize, hi: usize| {
            let n = hi - lo;
            lo + n * p / AHEAD_PIECES..lo + n * (p + 1) / AHEAD_PIECES
        };
        // The next block.
        let (b1, b2) = (nb.min(bodies), (2 * nb).min(bodies));
        for c in &controllers[piece(0, b1)] {
            for oe in c.edges() {
                prefetch(std::slice::from_ref(&self.poses[oe.target]));
            }
        }
        // The block after it.
        let (e1, e2) = (ne.min(edges), (2 * ne).min(edges));
        let (bs, es) = (piece(b1, b2), piece(e1, e2));
        for c in &controllers[bs.clone()] {
            prefetch(c.edges());
            prefetch(c.estimates());
            prefetch(c.signals());
        }
        prefetch(part(plants, bs.clone()));
        prefetch(&terms[es.clone()]);
        prefetch(part(tracks, es));
        prefetch(part(self.poses, b + bs.start..b + bs.end));
        prefetch(part(self.lenses, b + bs.start..b + bs.end));
        // The third.
        prefetch(&controllers[piece(b2, (3 * nb).min(bodies))]);
    }

    /// The pending renders of a block into its frames (`le`: the
    /// edge's index in the block): each image as `capture_points_into`
    /// writes it, its pixel noise added; a lane off the common path is
    /// captured by the scalar path.
    fn flush_render(
        &self,
        batch: &mut RenderBatch<(usize, usize, usize)>,
        edge0: usize,
        controllers: &[Controller],
        frames: &mut [Frame],
    ) {
        batch.flush(|tag, uv| self.capture_lane(controllers, edge0, tag, uv, frames));
    }

    /// A rendered lane's image into its frame (`le`: the edge's index in
    /// the block), as `capture_points_into` writes it: the lane's values
    /// with their pixel noise added, or (`None`: a lane off the render's
    /// common path) the scalar capture.
    #[inline(always)]
    fn capture_lane(
        &self,
        controllers: &[Controller],
        edge0: usize,
        (n, x, le): (usize, usize, usize),
        uv: Option<&[f64; 2 * crate::lanes::POINTS]>,
        frames: &mut [Frame],
    ) {
        let (model, num) = (self.model, self.numbering);
        let f = &mut frames[le];
        // The pixel noise is keyed by the model's edge (its bodies' indices).
        let edge = num.edge(edge0 + le);
        match uv {
            Some(uv) => {
                set_image(f, uv);
                add_pixel_noise(model, edge, self.k, f);
            }
            None => {
                let c = &controllers[n];
                let ed = &model.edges[edge];
                let (gi, gj) = (
                    &self.poses[num.slot(ed.observer)],
                    &self.poses[num.slot(ed.target)],
                );
                let g_ij = gi.inv_compose(gj);
                let pts = &c.edges()[x].points;
                capture_points_into(model, edge, pts, c.sensor_pose(), &g_ij, self.k, f);
            }
        }
    }

    /// The pending renders, reconstructions and law edges of a block's
    /// pose-law controllers rendered in lanes (`le`: the edge's index in
    /// the block), into their controllers: a lane's image as
    /// `capture_points_into` writes it (pixel noise added; a lane off the
    /// render's common path captured by the scalar path, into `frames` as
    /// scratch), then its `e_e` and law edge (see [`set_law_edge`]), and
    /// its true error into `errors`.
    fn flush_render_law(
        &self,
        batch: &mut RenderLawBatch<(usize, usize, usize)>,
        edge0: usize,
        controllers: &mut [Controller],
        frames: &mut [Frame],
        (errors, terms, estimates_finite): (&mut [EdgeErrorTerms], &mut [EdgeTerm], &mut bool),
    ) {
        let model = self.model;
        let cs: &[Controller] = controllers;
        batch.render(model.noise.pixel_std > 0.0, |tag, uv| {
            self.capture_lane(cs, edge0, tag, uv, frames);
            match &frames[tag.2] {
                Frame::Image(img) => Some(*img),
                _ => None,
            }
        });
        batch.flush(|(n, x, le), e_e, r, error, x2, estimate_finite| {
            set_law_edge(&mut controllers[n], x, e_e, r);
            errors[le] = *error;
            // `EdgeTerm::of` of the signals just set, its sums from the
            // lanes (the terms' pass skips these controllers).
            terms[le] = EdgeTerm {
                x2,
                measured: matches!(e_e, Some(Some(_))),
                fit_fallback: false,
            };
            // The health test's, of the estimate in the lanes.
            *estimates_finite &= estimate_finite;
        });
    }

    /// design.md §5 steps 1–2 for a block of bodies: capture their frames
    /// from the true poses at k, rebuild the controllers due for a cold
    /// restart from them, update every controller, and record the true
    /// errors of their edges at k. Body by body, in the serial order.
    /// Then the per-edge metric terms and the divergence test of these
    /// bodies (while their data is in this core's cache).
    /// Under a fused step, then steps 3–4 of these bodies. The block's
    /// health and terms of ‖x(k)‖² go into its run's (`health`, `x2`).
    fn sense_block<const STREAM: bool>(
        &self,
        chunk: BodyChunk<'_>,
        render_law: &mut RenderLawBatch<(usize, usize, usize)>,
        ahead: Option<&Ahead<'_>>,
        (health, x2): (&mut Health, &mut ExactSum),
    ) {
        let nb = chunk.controllers.len();
        let spread = |pieces: std::ops::Range<usize>| Spread {
            input: self,
            ahead,
            first: pieces.start,
            next: pieces.start,
            end: pieces.end,
            len: nb.max(1),
        };
        let BodyChunk {
            first,
            edge0,
            controllers,
            plants,
            next_poses,
            saved,
            cold,
            frames,
            errors,
            terms,
            tracks,
        } = chunk;
        let model = self.model;
        let t = model.time(self.k);
        // The images four edges per lane group (crate::lanes: the scalar
        // render on every lane; a lane off the common path is rendered by
        // `capture_points_into`).
        let lanes = model.reconstruction != Reconstruction::Oracle;
        let mut render = None::<RenderBatch<(usize, usize, usize)>>;
        // A pose-law controller (not down, not restarting) whose every edge
        // renders in lanes goes through `RenderLawBatch` instead: its
        // images rendered straight into the reconstruction's lanes, then
        // the law, no frame written (`rendered[n]`: the law's pass below
        // skips it).
        let mut rendered = [false; RENDERED_MOST];
        // Whether the estimates of these controllers are all finite (the
        // health test's, from the law's lanes).
        let mut rendered_finite = true;
        let mut others = false;
        let mut e = edge0;
        // The first pieces of the prefetch over the bodies' pushes (which
        // flush their lane groups as they fill), the others over the advance.
        let mut in_pushes = spread(0..AHEAD_IN_PUSHES);
        for n in 0..controllers.len() {
            in_pushes.before(n);
            let i = first + n;
            let c = &controllers[n];
            let m = c.edges().len();
            let o = &self.lenses[i];
            let cam = &Lens {
                model: *c.camera_model(),
                fov_half_angle: o.fov_half_angle,
                mirror: o.mirror,
            };
            debug_assert_eq!(*cam, model.bodies[self.numbering.body(i)].camera.lens());
            let gains = c.pose_law_gains().copied().filter(|_| {
                lanes
                    && m > 0
                    && n < RENDERED_MOST
                    && !self.down[i]
                    && !(self.pass == Pass::Step && cold[n])
                    && c.edges().iter().enumerate().all(|(x, ed)| {
                        !self.dropped[e + x]
                            && !self.down[ed.target]
                            && renders_in_lanes(cam, &ed.points)
                    })
            });
            if let Some(gains) = gains {
                rendered[n] = true;
                controllers[n].begin_pose_law_rendered();
                for x in 0..m {
                    // `g_ij` and the edge's true error in the lanes too.
                    if !render_law.fits(cam) {
                        self.flush_render_law(
                            render_law,
                            edge0,
                            controllers,
                            frames,
                            (errors, terms, &mut rendered_finite),
                        );
                    }
                    let c = &controllers[n];
                    let (g_wi, g_wj) = (&self.poses[i], &self.poses[c.edges()[x].target]);
                    let (sensor, est, d, _) = c.pose_law_inputs(x);
                    let (pts, tag) = (&c.edges()[x].points, (n, x, e - edge0 + x));
                    let pushed =
                        render_law.push(tag, cam, (g_wi, g_wj), (sensor, est, d), pts, &gains);
                    debug_assert!(pushed, "a group that fits takes the edge");
                }
                e += m;
                continue;
            }
            others = true;
            // `g_is` as the controller was built with: the same bits as
            // `camera.sensor_pose()`, without recomputing it.
            let g_is = *c.sensor_pose();
            for x in 0..m {
                // The controller's copy of the edge's target, bias and
                // points (`observer_edges`: the model's values), in the
                // lines the render reads anyway: not `model.edges`.
                let ed = &c.edges()[x];
                let edge = self.numbering.edge(e + x);
                debug_assert_eq!(model.edges[edge].observer, self.numbering.body(i));
                debug_assert_eq!(model.edges[edge].target, self.numbering.body(ed.target));
                let (gi, gj) = (&self.poses[i], &self.poses[ed.target]);
                let g_ij = gi.inv_compose(gj);
                // Every pass captures (the frames are the block's scratch;
                // at k = 0 the frames `Simulation::new` built its estimates
                // from: the same bits).
                let down = self.down[i] || self.down[ed.target];
                let f = &mut frames[e - edge0 + x];
                let pts = &ed.points;
                if self.dropped[e + x] || down {
                    *f = Frame::Invalid;
                } else if lanes && renders_in_lanes(cam, pts) {
                    let render = render.get_or_insert_with(RenderBatch::default);
                    if !render.fits(cam) {
                        self.flush_render(render, edge0, controllers, frames);
                    }
                    let pushed = render.push((n, x, e - edge0 + x), cam, &g_is, &g_ij, pts);
                    debug_assert!(pushed, "a group that fits takes the edge");
                } else {
                    capture_points_into(model, edge, pts, &g_is, &g_ij, self.k, f);
                }
                errors[e - edge0 + x] = EdgeErrorTerms::of_relative(&g_ij, &ed.bias);
            }
            if self.pass == Pass::Step && std::mem::take(&mut cold[n]) {
                // Cold restart: rebuilt from the frames just captured (the
                // agent builds it from the same frames).
                if let Some(render) = &mut render {
                    self.flush_render(render, edge0, controllers, frames);
                }
                let fr = &frames[e - edge0..e - edge0 + m];
                let c = &mut controllers[n];
                let body = self.numbering.body(i);
                let est = restart_estimates(model, body, fr);
                let mut fresh = build_controller_in_slots(model, self.numbering, body, est);
                fresh.set_velocity_override(c.velocity_override());
                *c = fresh;
            }
            e += m;
        }
        in_pushes.rest();
        if let Some(render) = &mut render {
            self.flush_render(render, edge0, controllers, frames);
        }
        let scratch = (&mut *errors, &mut *terms, &mut rendered_finite);
        self.flush_render_law(render_law, edge0, controllers, frames, scratch);
        // The controllers `RenderLawBatch` did not take (none in a block
        // of pose-law followers that all render in lanes: no passes, no
        // lane groups to clear).
        if others {
            // `e_e` of every image edge of the followers that update, four edges
            // per lane group (crate::lanes: the scalar result on every lane).
            let mut batch = Batch::<(usize, usize)>::default();
            let mut e = 0;
            for n in 0..controllers.len() {
                let m = controllers[n].edges().len();
                let fr = &frames[e..e + m];
                e += m;
                let c = &controllers[n];
                // The pose law's controllers reconstruct in the law's groups below.
                let fused = c.pose_law_gains().is_some() && m > 0;
                if self.down[first + n] || !c.takes_batch_reconstruction() || fused {
                    continue;
                }
                for (x, f) in fr.iter().enumerate() {
                    let Frame::Image(img) = f else { continue };
                    let c = &controllers[n];
                    let (model, points) = (*c.camera_model(), &c.edges()[x].points);
                    if !Batch::<(usize, usize)>::takes(points, img) {
                        let e_e = reconstruct(&model, &c.estimates()[x], points, img);
                        controllers[n].set_image_reconstruction(x, e_e);
                        continue;
                    }
                    if !batch.fits(&model) {
                        batch.flush(|(n, x), e_e| controllers[n].set_image_reconstruction(x, e_e));
                    }
                    let c = &controllers[n];
                    let pushed =
                        batch.push((n, x), &model, &c.estimates()[x], &c.edges()[x].points, img);
                    debug_assert!(pushed, "a group that fits takes the edge");
                }
            }
            batch.flush(|(n, x), e_e| controllers[n].set_image_reconstruction(x, e_e));
            // The pose law's edges four per lane group (crate::lanes: the scalar
            // `pose_4_1` on every lane; each controller sums its edges' terms
            // in edge order, the last one completing its update).
            let mut law = ReconLawBatch::<(usize, usize)>::default();
            let mut e = 0;
            for n in 0..controllers.len() {
                let i = first + n;
                let c = &mut controllers[n];
                let m = c.edges().len();
                let fr = &frames[e..e + m];
                e += m;
                if self.down[i] || rendered.get(n) == Some(&true) {
                    continue;
                }
                // Dynamic plants: the body's own velocity is a proprioceptive measurement.
                if let Some(v) = plants.get(n).and_then(Plant::velocity) {
                    c.measure_own_velocity(v);
                }
                if !c.takes_batch_reconstruction() {
                    c.update(t, fr);
                } else if let Some(gains) = c.pose_law_gains().copied().filter(|_| m > 0) {
                    // The edges without an image first (their `e_e` is the
                    // controller's); an image edge's `e_e` is reconstructed in
                    // the law's lane group and stored when it is flushed.
                    c.begin_pose_law(fr);
                    for (x, f) in fr.iter().enumerate() {
                        let image = match f {
                            Frame::Image(img) => Some(img),
                            _ => None,
                        };
                        let points = &controllers[n].edges()[x].points;
                        let in_lanes =
                            image.filter(|img| Batch::<(usize, usize)>::takes(points, img));
                        if law.is_full()
                            || in_lanes.is_some() && !law.fits(controllers[n].camera_model())
                        {
                            law.flush(|(n, x), e_e, r| {
                                set_law_edge(&mut controllers[n], x, e_e, r)
                            });
                        }
                        if let (Some(img), None) = (image, in_lanes) {
                            // An image off the lanes' path: reconstructed here,
                            // its `e_e` then brought to the law's lane.
                            let c = &controllers[n];
                            let e_e = reconstruct(
                                c.camera_model(),
                                c.pose_law_inputs(x).1,
                                &c.edges()[x].points,
                                img,
                            );
                            controllers[n].set_image_reconstruction(x, e_e);
                        }
                        let c = &controllers[n];
                        let (sensor, est, d, e_e) = c.pose_law_inputs(x);
                        let pushed = match in_lanes {
                            Some(img) => law.push_image(
                                (n, x),
                                c.camera_model(),
                                (sensor, est, d),
                                &c.edges()[x].points,
                                img,
                                &gains,
                            ),
                            None => law.push_law((n, x), (sensor, est, d, e_e), &gains),
                        };
                        debug_assert!(pushed, "a group that fits takes the edge");
                    }
                } else {
                    c.update_reconstructed(t, fr);
                }
            }
            law.flush(|(n, x), e_e, r| set_law_edge(&mut controllers[n], x, e_e, r));
        }
        health.estimates_finite &= rendered_finite;
        let mut out = terms.iter_mut();
        for (n, c) in controllers.iter().enumerate() {
            let i = first + n;
            let down = self.down[i];
            let m = c.signals().len();
            if rendered.get(n) == Some(&true) {
                // Terms and estimates' test by `flush_render_law`.
                if m > 0 {
                    out.nth(m - 1);
                }
            } else {
                for (s, term) in c.signals().iter().zip(out.by_ref()) {
                    *term = if down {
                        EdgeTerm::of(&EdgeSignals::default())
                    } else {
                        EdgeTerm::of(s)
                    };
                }
                health.estimates_finite &= c.estimates().iter().all(|g| g.is_finite());
            }
            let p = &self.poses[i];
            health.poses_ok &= p.is_finite() && p.p.norm() <= self.bound;
        }
        if let Some(rule) = self.record {
            // `Metrics::record_terms`, here in parallel: each edge's
            // record, and ‖x(k)‖²'s exact sum (any grouping, any thread).
            for ((t, s), err) in tracks.iter_mut().zip(terms.iter()).zip(errors.iter()) {
                rule.record(t, s, err);
                health.min_distance = health.min_distance.min(err.distance);
                x2.add(s.x2);
            }
        }
        let mut in_advance = spread(AHEAD_IN_PUSHES..AHEAD_PIECES);
        if self.fuse.is_none() {
            in_advance.rest();
        }
        if let Some(h) = self.fuse {
            // Steps 3–4 of these bodies while their data is in this core's
            // cache: what `Simulation::advance` does, body by body, after
            // everything above has read the state at k.
            let mut e = 0;
            for c in controllers.iter() {
                let m = c.edges().len();
                let (log, est) = (&mut saved[e..e + m], c.estimates());
                if STREAM {
                    // SAFETY: `Self::sense_run` fences once the run is sensed;
                    // nothing reads the log before.
                    unsafe { stream_poses(log, est) };
                } else {
                    log.copy_from_slice(est);
                }
                e += m;
            }
            let nb = controllers.len();
            let down = &self.down[first..first + nb];
            let plants = if self.poses_only {
                Plants::Kinematic(&self.poses[first..first + nb])
            } else {
                Plants::Held(plants)
            };
            let before = |n| in_advance.before(n);
            advance_bodies::<STREAM>(down, controllers, plants, next_poses, h, before);
            in_advance.rest();
        }
    }
}

/// `*g = p`, a non-temporal store where `STREAM` (see [`advance_bodies`]).
#[inline(always)]
fn set_pose_streamed<const STREAM: bool>(g: &mut Pose, p: Pose) {
    if STREAM {
        // SAFETY: `STREAM` only from a fused step's `sense_block`, whose
        // run `StepInput::sense_run` fences before the poses at k+1 are
        // read.
        unsafe { stream_poses(std::slice::from_mut(g), &[p]) };
    } else {
        *g = p;
    }
}

/// The plants [`advance_bodies`] moves: held in [`Plant`]s, or (a fused
/// step of kinematic plants, [`Simulation::poses_only`]) their poses at k
/// only, each advanced by `exp(h V)^` as [`Plant::begin_advance`] does.
enum Plants<'a> {
    Held(&'a mut [Plant]),
    Kinematic(&'a [Pose]),
}

/// A [`ReconLawBatch`] result into its controller: the image's `e_e`
/// (image edges), then the law's edge (in edge order).
#[inline(always)]
fn set_law_edge(c: &mut Controller, x: usize, e_e: Option<Option<&Vec6>>, r: &PoseLawEdge) {
    if let Some(e_e) = e_e {
        c.set_image_reconstruction_of(x, e_e);
    }
    c.set_pose_law_edge(x, r);
}

/// design.md §5 steps 3–4 for a run of bodies (`down[n]` of body n of
/// the run; `before_body(n)` is called before body n: the fused step
/// spreads its prefetch there): their observers and plants advance over `h` with the inputs
/// held (a down body: motionless, its observers not advanced), the SE(3)
/// exponentials and compositions four at a time
/// (crate::lanes::MotionBatch: the scalar result on every lane); the new
/// poses go to `gs` (and to the plants if held), with non-temporal stores
/// where `STREAM` ([`stream_poses`]; the caller then fences before `gs`
/// is accessed again).
fn advance_bodies<const STREAM: bool>(
    down: &[bool],
    cs: &mut [Controller],
    mut ps: Plants<'_>,
    gs: &mut [Pose],
    h: f64,
    mut before_body: impl FnMut(usize),
) {
    let mut obs = MotionBatch::<(usize, usize)>::default();
    let mut pls = MotionBatch::<usize>::default();
    for n in 0..cs.len() {
        before_body(n);
        let input = if down[n] {
            crate::se3::Vec6::zeros()
        } else {
            // `ξ_L` in the lanes too (`push_observer_of`).
            if cs[n].begin_observer_advance_outside(h) {
                for e in 0..cs[n].edges().len() {
                    if obs.is_full() {
                        obs.flush(|(n, e), g| cs[n].set_advanced_estimate(e, g));
                    }
                    let c = &cs[n];
                    // `ξ_R = h u` (`observer_right_twist`) multiplied in the lanes.
                    let (est, u) = (&c.estimates()[e], &c.signals()[e].u);
                    let left = (c.sensor_pose(), c.observer_velocity_ref(), h);
                    let pushed = obs.push_observer_of_scaled((n, e), left, est, (u, h));
                    debug_assert!(pushed, "a group not full takes an observer");
                }
            }
            cs[n].command()
        };
        if pls.is_full() {
            pls.flush(|n, g| {
                if let Plants::Held(ps) = &mut ps {
                    ps[n].set_pose(g);
                }
                set_pose_streamed::<STREAM>(&mut gs[n], g);
            });
        }
        let pushed = match &mut ps {
            Plants::Held(ps) => {
                let xi = ps[n].begin_advance(&input, h);
                pls.push_plant(n, ps[n].pose(), &xi)
            }
            // `Plant::begin_advance` of a kinematic plant.
            Plants::Kinematic(g) => pls.push_plant_scaled(n, &g[n], (&input, h)),
        };
        debug_assert!(pushed, "a group not full takes a plant");
    }
    obs.flush(|(n, e), g| cs[n].set_advanced_estimate(e, g));
    pls.flush(|n, g| {
        if let Plants::Held(ps) = &mut ps {
            ps[n].set_pose(g);
        }
        set_pose_streamed::<STREAM>(&mut gs[n], g);
    });
}

/// Largest worker count of a step.
pub const MAX_THREADS: usize = 64;

/// Edges of a piece of a split step ([`Simulation::partition`]): a few
/// dozen blocks, so that a piece's start (its burst of prefetches) and its
/// claim cost little, while a thread slowed for a while holds the step up
/// by a piece of this size at most (≈ 60 µs of computation at ≈ 230 ns
/// an edge-step), not by its whole run ([`crate::pool::Pool::claim`]).
const PIECE_EDGES: usize = 256;

/// The most pieces of a split step (the piece boundaries are an array on
/// the stack, written every phase). At least [`MAX_THREADS`], a piece for
/// every run.
const MAX_PIECES: usize = MAX_THREADS;

// A step's runs are the pool's ([`crate::pool::Pool::claim`] takes up to
// its `MAX_RUNS`).
const _: () = assert!(MAX_THREADS <= crate::pool::MAX_RUNS);

impl Simulation {
    pub fn new(model: Model) -> Result<Self, SimError> {
        let numbering = Numbering::depth_first(&model);
        let initial: Vec<Pose> = model.bodies.iter().map(|b| b.initial).collect();
        let plants = (0..model.bodies.len())
            .map(|s| build_plant(&model, numbering.body(s)))
            .collect();
        let frames: Vec<Frame> = (0..model.edges.len())
            .map(|e| {
                let ed = &model.edges[e];
                capture(&model, e, &initial[ed.observer], &initial[ed.target], 0)
            })
            .collect();
        // The estimates in the model's order (the first body whose start
        // fails is the one named), the controllers built in slot order, so
        // that each one's own arrays follow the previous slot's in memory
        // (the estimates copied: built in the model's order, their blocks
        // would be scattered over the slots).
        let mut estimates = Vec::with_capacity(model.bodies.len());
        for i in 0..model.bodies.len() {
            let first: Vec<Frame> = model.edges_of(i).map(|(e, _)| frames[e]).collect();
            estimates.push(initial_estimates(&model, i, &initial, &first)?);
        }
        let controllers = (0..model.bodies.len())
            .map(|s| {
                let i = numbering.body(s);
                build_controller_in_slots(&model, &numbering, i, estimates[i].clone())
            })
            .collect();
        drop(estimates);
        let metrics = Metrics::new(&model).in_slots(numbering.edge_slot_table());
        let dropped = vec![false; model.edges.len()];
        let n = model.bodies.len();
        let edges = model.edges.len();
        drop(frames);
        let mut sim = Simulation {
            dropped,
            down: vec![false; n],
            cold: vec![false; n],
            errors: Vec::new(),
            sums: Vec::new(),
            block_cap: 0,
            terms: vec![EdgeTerm::default(); edges],
            poses: Vec::new(),
            next_poses: Vec::new(),
            poses_only: false,
            lenses: Vec::new(),
            saved_estimates: Vec::new(),
            threads: 1,
            edge_start: Vec::new(),
            workers: Default::default(),
            model,
            numbering,
            plants,
            controllers,
            frames: Vec::new(),
            k: 0,
            metrics,
            diverged: None,
        };
        // Signals at k = 0 for recorders; step() recomputes them identically.
        sim.sense(Pass::Initial, false);
        Ok(sim)
    }

    /// Split each step's per-body work over `n` threads (at most
    /// [`MAX_THREADS`]; 0 and 1 mean the calling thread only). The result
    /// is bit-identical for every `n`: a body's update reads only the state
    /// at k and writes only its own controller, frames, plant and edge
    /// records; the sum of ‖x‖² over edges is exact (any grouping).
    pub fn set_threads(&mut self, n: usize) {
        self.threads = n.clamp(1, MAX_THREADS);
        if self.threads == 1 {
            self.workers.stop();
        }
    }

    pub fn threads(&self) -> usize {
        self.threads.max(1)
    }

    pub fn model(&self) -> &Model {
        &self.model
    }

    /// Current step index k (the state is at time k h).
    pub fn step_index(&self) -> u64 {
        self.k
    }

    pub fn time(&self) -> f64 {
        self.model.time(self.k)
    }

    pub fn is_done(&self) -> bool {
        self.k >= self.model.steps || self.diverged.is_some()
    }

    /// The true poses, in the model's body order.
    pub fn poses(&self) -> impl Iterator<Item = &Pose> {
        self.numbering.body_slots().map(|s| self.true_pose(s))
    }

    /// The true pose of the body in slot `s` now: `poses` once built (the
    /// plants' poses in step with it, or behind it under
    /// [`Self::poses_only`]), the plant's before (a state just restored).
    fn true_pose(&self, s: usize) -> &Pose {
        if self.poses.len() == self.plants.len() {
            &self.poses[s]
        } else {
            self.plants[s].pose()
        }
    }

    /// The controllers in their slots, put in the model's body order.
    fn in_model_order<'a>(
        &'a self,
        controllers: &'a [Controller],
    ) -> impl ExactSizeIterator<Item = &'a Controller> + Clone + 'a {
        self.numbering.body_slots().map(move |s| &controllers[s])
    }

    /// The plants' poses set from `poses` (behind it after fused steps of
    /// [`Self::poses_only`]): before the plants advance themselves.
    fn sync_plants(&mut self) {
        if self.poses_only && self.poses.len() == self.plants.len() {
            for (p, g) in self.plants.iter_mut().zip(&self.poses) {
                p.set_pose(*g);
            }
        }
    }

    /// The controllers, in the model's body order. Their edges name their
    /// targets by the simulator's own slots ([`Numbering`]), which is why
    /// [`crate::law::ObserverEdge`] keeps the target to the core:
    /// `model().edges_of(i)` names body `i`'s targets, in the same order as
    /// its controller's edges.
    pub fn controllers(&self) -> impl ExactSizeIterator<Item = &Controller> + Clone {
        self.in_model_order(&self.controllers)
    }

    /// The controller of the model's body `i` (see [`Self::controllers`]);
    /// panics past the last body, like indexing.
    pub fn controller(&self, i: usize) -> &Controller {
        &self.controllers[self.numbering.slot(i)]
    }

    /// Body velocities of the Newton–Euler plants (`None` for kinematic
    /// ones), in the model's body order.
    pub fn plant_velocities(&self) -> Vec<Option<crate::se3::Vec6>> {
        let slots = self.numbering.body_slots();
        slots.map(|s| self.plants[s].velocity()).collect()
    }

    pub fn metrics(&self) -> &Metrics {
        &self.metrics
    }

    pub fn divergence(&self) -> Option<&SimError> {
        self.diverged.as_ref()
    }

    /// Apply an event (design.md §5): from the current step on, before it
    /// runs, as [`Action::apply_to`] says (shared with the agents' bodies);
    /// a process fault acts on its body alone (a front end with a process
    /// layout applies it to every body of the process). Unknown edges and
    /// bodies are ignored ([`Action::check`] rejects them up front).
    pub fn apply(&mut self, action: &Action) {
        action.apply_to(self);
    }
}

/// The simulator holds every body: every action acts.
impl crate::events::EventTarget for Simulation {
    fn leader_velocity(&mut self, v: Option<crate::se3::Vec6>) {
        self.set_leader_velocity(v);
    }
    fn edge_dropped(&mut self, e: usize, dropped: bool) {
        self.set_edge_dropped(e, dropped);
    }
    fn pixel_std(&mut self, std: f64) {
        self.set_pixel_std(std);
    }
    fn body_down(&mut self, body: u32, down: bool, cold: bool) {
        if let Some(i) = self.model.body_index(body) {
            self.set_body_down(i, down, cold);
        }
    }
    fn displace_estimate(&mut self, e: usize, offset: &Pose) {
        Simulation::displace_estimate(self, e, offset);
    }
}

impl Simulation {
    /// Events (campaigns, FMU inputs). They act from the next step on.
    ///
    /// Replace the leader's velocity profile (`None` restores it).
    pub fn set_leader_velocity(&mut self, v: Option<crate::se3::Vec6>) {
        if let Some(s) = self.numbering.body_slot(0) {
            self.controllers[s].set_velocity_override(v);
        }
    }

    /// Drop (`true`) or restore the frames of edge `e` (index into `model.edges`).
    pub fn set_edge_dropped(&mut self, e: usize, dropped: bool) {
        if let Some(s) = self.numbering.edge_slot(e) {
            self.dropped[s] = dropped;
        }
    }

    /// Change the pixel noise standard deviation.
    pub fn set_pixel_std(&mut self, std: f64) {
        self.model.noise.pixel_std = std.max(0.0);
    }

    /// Take body `i` down (`down = true`) or bring it up again: the twin of
    /// an agent process fault (docs/protocol.md, "Process faults"). In visync
    /// the process of a body also simulates its light path, so while down
    /// (from the next step on) the body is invisible and blind — every frame
    /// into or out of it is invalid, its observers' targets coast (design.md §5) —
    /// and motionless: its command is zero and its plant is advanced with
    /// zero input (a Newton–Euler body coasts with its velocity). Its
    /// controller is not updated and its observers are not advanced; its
    /// edges count as unmeasured with zero signals in the metrics.
    ///
    /// Up again with `cold_restart = false` (a resumed process), the
    /// controller goes on from the state it kept. With `cold_restart = true`
    /// (a restarted process that lost its memory) it is rebuilt from the
    /// frames of the step it rejoins at ([`restart_estimates`], never the
    /// truth); the leader keeps its velocity override (a campaign command,
    /// not controller memory). Unknown bodies are ignored.
    pub fn set_body_down(&mut self, i: usize, down: bool, cold_restart: bool) {
        if let Some(s) = self.numbering.body_slot(i) {
            self.down[s] = down;
            self.cold[s] = !down && cold_restart;
        }
    }

    /// Displace the estimate of edge `e` (index into `model.edges`):
    /// `ḡ ← ḡ · offset`, from the next step on. A test input (an initial
    /// estimation error for `visync roa`), never a measurement: the
    /// controller still sees frames only. Unknown edges are ignored.
    pub fn displace_estimate(&mut self, e: usize, offset: &Pose) {
        let Some(ed) = self.model.edges.get(e) else {
            return;
        };
        let i = ed.observer;
        let n = self.model.edges_of(i).position(|(k, _)| k == e);
        let c = &mut self.controllers[self.numbering.slot(i)];
        if let Some(n) = n {
            let mut est = c.estimates().to_vec();
            est[n] = est[n].compose(offset);
            c.set_estimates(&est);
        }
    }

    /// The edge signals of the current step in global edge order, as the
    /// metrics see them: zero and unmeasured for the edges of a down body.
    pub fn edge_signals(&self) -> Vec<EdgeSignals> {
        let slots: Vec<&EdgeSignals> = step_signals(&self.controllers, &self.down).collect();
        self.numbering.edge_slots().map(|s| *slots[s]).collect()
    }

    /// True per-edge errors at the current state.
    pub fn edge_errors(&self) -> Vec<EdgeError> {
        self.edge_error_terms().iter().map(|e| e.error()).collect()
    }

    /// [`Self::edge_errors`] before the angles' `atan2`, as the metrics
    /// record them ([`Metrics::record_signals`]).
    pub fn edge_error_terms(&self) -> Vec<EdgeErrorTerms> {
        self.model
            .edges
            .iter()
            .map(|e| {
                EdgeErrorTerms::of(
                    self.true_pose(self.numbering.slot(e.observer)),
                    self.true_pose(self.numbering.slot(e.target)),
                    &e.bias,
                )
            })
            .collect()
    }

    /// Body `i`'s first edge, for every `i` and one past the last body.
    fn edge_starts(&mut self) -> &[usize] {
        let n = self.controllers.len();
        if self.edge_start.len() != n + 1 {
            self.edge_start.clear();
            self.edge_start.push(0);
            let mut e = 0;
            for c in &self.controllers {
                e += c.edges().len();
                self.edge_start.push(e);
            }
        }
        if self.block_cap == 0 {
            // Not serialised either: the largest block's edges.
            let most = self.edge_start.windows(2).map(|w| w[1] - w[0]).max();
            self.block_cap = BLOCK_EDGES - 1 + most.unwrap_or(0).max(1);
        }
        if self.poses.len() != self.plants.len() {
            self.poses = self.plants.iter().map(|p| *p.pose()).collect();
        }
        if self.lenses.len() != self.model.bodies.len() {
            let (bodies, num) = (&self.model.bodies, &self.numbering);
            self.lenses = (0..bodies.len())
                .map(|s| Optics::of(&bodies[num.body(s)].camera))
                .collect();
        }
        if self.fusable() && self.next_poses.len() != self.plants.len() {
            // The fused step's buffers (not serialised either).
            self.next_poses = self.poses.clone();
            self.saved_estimates = vec![Pose::identity(); self.model.edges.len()];
            self.poses_only = self.plants.iter().all(|p| p.velocity().is_none());
        }
        if self.terms.len() != self.model.edges.len() {
            // Not serialised: rebuilt after a state restore.
            self.terms
                .resize(self.model.edges.len(), EdgeTerm::default());
        }
        &self.edge_start
    }

    /// Body boundaries of the pieces of a step (into `out`: piece `p` is
    /// bodies `out[p]..out[p + 1]`), of about equal edge counts; returns
    /// how many runs (threads at work) and pieces. One thread: one piece,
    /// the whole network. Several: pieces of about [`PIECE_EDGES`] edges,
    /// at least two a run ([`crate::pool::Pool::claim`] cuts them into
    /// `runs` runs), at most [`MAX_PIECES`].
    fn partition(&mut self, out: &mut [usize; MAX_PIECES + 1]) -> (usize, usize) {
        let threads = self.threads();
        let starts = self.edge_starts();
        let n = starts.len() - 1;
        let total = starts[n];
        let runs = threads.min(n.max(1));
        let pieces = if runs <= 1 {
            1
        } else {
            // `runs <= n` and `runs <= MAX_PIECES`: at least a piece a run.
            total
                .div_ceil(PIECE_EDGES)
                .max(2 * runs)
                .min(MAX_PIECES)
                .min(n)
        };
        out[0] = 0;
        let mut b = 0;
        for p in 1..pieces {
            let goal = total * p / pieces;
            while b < n && starts[b] < goal {
                b += 1;
            }
            // At least a body a piece (`pieces <= n`; bodies without
            // edges, such as a leader, would leave one empty).
            b = b.max(out[p - 1] + 1).min(n - (pieces - p));
            out[p] = b;
        }
        out[pieces] = n;
        (runs, pieces)
    }

    /// design.md §5 steps 1–2 for every body (see [`StepInput::sense`]),
    /// the bodies cut into the pieces of [`Self::partition`], which the
    /// step's threads claim ([`crate::pool::Pool::claim`]): thread `r`
    /// begins with run `r` here and in [`Self::advance`] (its data stays in
    /// its core's cache), a thread done with its own run takes pieces of
    /// the others'. Each thread senses its pieces with its own scratch
    /// (`frames`, `errors`); a piece's result depends only on the state at
    /// k and its own bodies, and [`Health::and`] is order-independent, so
    /// which thread senses a piece changes no bit.
    fn sense(&mut self, pass: Pass, fuse: bool) -> Health {
        let mut bounds = [0usize; MAX_PIECES + 1];
        let (runs, pieces) = self.partition(&mut bounds);
        let input = StepInput {
            model: &self.model,
            numbering: &self.numbering,
            poses: &self.poses,
            lenses: &self.lenses,
            down: &self.down,
            dropped: &self.dropped,
            k: self.k,
            pass,
            bound: self.model.metrics.divergence_bound,
            record: (pass == Pass::Step).then(|| self.metrics.edge_rule(self.k)),
            fuse: fuse.then_some(self.model.h),
            poses_only: fuse && self.poses_only,
            prefetch: self.plants.len() >= PREFETCH_BODIES,
            stream: self.plants.len() >= STREAM_BODIES,
        };
        // Each thread's scratch (allocated when the thread count changes).
        let cap = self.block_cap;
        let len = scratch_len::<Frame>(runs, cap);
        if self.frames.len() != len {
            self.frames = vec![Frame::Invalid; len];
            self.errors = vec![EdgeErrorTerms::default(); scratch_len::<EdgeErrorTerms>(runs, cap)];
        }
        if self.sums.len() != runs.max(1) {
            self.sums = vec![ExactSum::ZERO; runs.max(1)];
        }
        let starts = &self.edge_start;
        // Empty under `poses_only` (a fused step), like these two unless
        // fused: each piece takes what there is.
        let held = if fuse && self.poses_only {
            0
        } else {
            self.plants.len()
        };
        let whole = BodyChunk {
            first: 0,
            edge0: 0,
            controllers: &mut self.controllers[..],
            plants: &mut self.plants[..held],
            next_poses: if fuse {
                &mut self.next_poses[..]
            } else {
                &mut []
            },
            saved: if fuse {
                &mut self.saved_estimates[..]
            } else {
                &mut []
            },
            cold: &mut self.cold[..],
            frames: &mut [],
            errors: &mut [],
            terms: &mut self.terms[..],
            tracks: self.metrics.edge_tracks_mut(),
        };
        let (frames, errors) = (&mut self.frames[..], &mut self.errors[..]);
        let sums = &mut self.sums[..];
        if runs <= 1 {
            let chunk = BodyChunk {
                frames,
                errors,
                ..whole
            };
            return input.sense(chunk, &mut sums[0]);
        }
        // Thread r's scratch and sum (threads beyond the runs, none).
        let (frames, errors) = (shares(frames, cap), shares(errors, cap));
        let mut each = frames.into_iter().zip(errors);
        let mut sums = sums.iter_mut();
        let scratch: [_; MAX_THREADS] = std::array::from_fn(|_| {
            let (frames, errors) = each.next().expect("MAX_THREADS shares");
            crate::pool::Padded(Mutex::new((frames, errors, sums.next())))
        });
        let health = self.workers.get(runs).claim(
            runs,
            pieces,
            whole,
            |c, p| c.split_off(bounds[p], starts[bounds[p]]),
            |r, c| {
                // Only thread r locks slot r: never contended.
                let mut s = scratch[r].0.lock().unwrap_or_else(PoisonError::into_inner);
                let (frames, errors, x2) = &mut *s;
                let x2 = x2.as_deref_mut().expect("a sum for each run");
                input.sense(
                    BodyChunk {
                        frames,
                        errors,
                        ..c
                    },
                    x2,
                )
            },
            Health::and,
        );
        health.unwrap_or(Health::OK)
    }

    /// design.md §5 steps 3–4 for every body, cut and claimed like
    /// [`Self::sense`] (thread `r` begins with the run it sensed):
    /// observers and plants advance with the inputs held.
    fn advance(&mut self) {
        self.sync_plants();
        let mut bounds = [0usize; MAX_PIECES + 1];
        let (runs, pieces) = self.partition(&mut bounds);
        let h = self.model.h;
        let down = &self.down[..];
        let work = |c: Bodies<'_>| {
            let down = &down[c.first..c.first + c.controllers.len()];
            advance_bodies::<false>(
                down,
                c.controllers,
                Plants::Held(c.plants),
                c.poses,
                h,
                |_| {},
            )
        };
        let whole = Bodies {
            first: 0,
            controllers: &mut self.controllers[..],
            plants: &mut self.plants[..],
            poses: &mut self.poses[..],
        };
        if runs <= 1 {
            return work(whole);
        }
        self.workers.get(runs).claim(
            runs,
            pieces,
            whole,
            |c, p| c.split_off(bounds[p]),
            |_, c| work(c),
            |(), ()| (),
        );
    }

    /// One sampled-data step k → k+1 (design.md §5): capture every frame from
    /// the true poses at k, compute every input from the estimates at k,
    /// then advance observers and plants with the inputs held.
    pub fn step(&mut self) -> Result<(), SimError> {
        if let Some(d) = &self.diverged {
            return Err(d.clone());
        }
        let fuse = self.fusable();
        let health = self.sense(Pass::Step, fuse);
        self.observe(health, fuse)?;
        if fuse {
            // The step is healthy: its poses at k+1 become the snapshot.
            std::mem::swap(&mut self.poses, &mut self.next_poses);
        } else {
            self.advance();
        }
        self.k += 1;
        if self.k == self.model.steps {
            // x(K): the final state's signals, without advancing.
            let health = self.sense(Pass::Step, false);
            self.observe(health, false)?;
        }
        Ok(())
    }

    /// Whether a step can advance each block of bodies right after sensing
    /// it (design.md §5.1, "Fused step"): when what the advance changes is
    /// the plants' poses (kept at k in `poses`) and the estimates (logged
    /// in `saved_estimates`) only, so that a step that turns out diverged
    /// can be put back to k exactly. Not under the velocity-observer law
    /// (its observer state advances too) nor the dynamic law (Newton–Euler
    /// plants carry a velocity).
    fn fusable(&self) -> bool {
        !matches!(
            self.model.law,
            LawKind::VelocityObserver { .. } | LawKind::DynamicPose { .. }
        )
    }

    /// Put a fused step's bodies back to step k: the plants at the poses
    /// at k (`poses`, untouched by the step), the estimates from their log.
    fn undo_fused_advance(&mut self) {
        let mut e = 0;
        for ((c, p), g) in self
            .controllers
            .iter_mut()
            .zip(&mut self.plants)
            .zip(&self.poses)
        {
            let m = c.edges().len();
            c.set_estimates(&self.saved_estimates[e..e + m]);
            e += m;
            p.set_pose(*g);
        }
    }

    /// Metrics of the current step; divergence check.
    /// `fused`: the step already advanced its bodies ([`Self::fusable`]);
    /// a failure puts them back to k first (and a failed test without a
    /// reason, which cannot happen, advances them again).
    fn observe(&mut self, health: Health, fused: bool) -> Result<f64, SimError> {
        // `sense` recorded each edge's metrics at k and summed ‖x(k)‖²
        // exactly, as `Metrics::record_terms` sums it; left: its rounding.
        let mut x2 = ExactSum::ZERO;
        for s in &mut self.sums {
            s.drain_into(&mut x2);
        }
        let x = self
            .metrics
            .record_sums(self.k, x2.sum(), health.min_distance);
        let bound = self.model.metrics.divergence_bound;
        // `sense` ran the per-body part of `divergence_reason`; the test
        // below is the same, and only a failure pays for the message.
        let failed = !x.is_finite() || !health.estimates_finite || x > bound || !health.poses_ok;
        if failed && fused {
            self.undo_fused_advance();
        }
        let reason = failed
            .then(|| {
                divergence_reason(
                    x,
                    self.controllers().flat_map(|c| c.estimates().iter()),
                    self.poses(),
                    bound,
                )
            })
            .flatten()
            // Name the culprit only once diverged: no cost on the normal path.
            .map(|r| self.non_finite_quantity().unwrap_or(r));
        match reason {
            Some(reason) => {
                let err = SimError::Diverged {
                    step: self.k,
                    time: self.model.time(self.k),
                    reason,
                };
                self.diverged = Some(err.clone());
                Err(err)
            }
            None => {
                if failed && fused {
                    // Advanced into `poses`: `step` swaps them back in.
                    self.advance();
                    self.next_poses.copy_from_slice(&self.poses);
                }
                Ok(x)
            }
        }
    }

    /// The first quantity of this step that is not a finite number, named
    /// with its body (id) and edge: what the divergence is reported as.
    fn non_finite_quantity(&self) -> Option<String> {
        let id = |i: usize| self.model.bodies[i].id;
        // The model's order; a controller's targets are slots.
        let num = &self.numbering;
        let bodies = (0..self.controllers.len())
            .map(|i| (i, num.slot(i)))
            .filter(|&(_, s)| !self.down[s])
            .map(|(i, s)| {
                let c = &self.controllers[s];
                let edges = c.edges().iter().zip(c.signals()).zip(c.estimates());
                let edges = edges.map(move |((edge, s), est)| {
                    EdgeQuantities::of(id(num.body(edge.target)), s, est)
                });
                let command_finite = c.command().iter().all(|x| x.is_finite());
                (id(i), edges, command_finite)
            });
        let poses = self.poses().enumerate();
        name_non_finite(bodies, poses.map(|(i, p)| (id(i), p.is_finite())))
    }

    /// The controllers as the coming step k leaves them after design.md §5
    /// steps 1–2 (frames captured at k with the events set now, every
    /// `update` at `t_k`), on a copy: nothing here advances. Their signals
    /// and commands are `x(k)` and `V(k)` exactly as [`Simulation::step`]
    /// will compute them, for fronts that report the state at `t_k` before
    /// stepping (the network FMU's outputs at a communication point). At
    /// the end, or after a divergence, the last evaluation is already held.
    pub fn evaluate_current_step(&self) -> Vec<Controller> {
        if self.is_done() {
            return self.controllers().cloned().collect();
        }
        let mut s = self.clone();
        s.sense(Pass::Evaluate, false);
        self.in_model_order(&s.controllers).cloned().collect()
    }

    /// Run every remaining step; stops at the first divergence.
    pub fn run(&mut self) -> Result<(), SimError> {
        while !self.is_done() {
            self.step()?;
        }
        Ok(())
    }

    pub fn fingerprint(&self) -> String {
        state_fingerprint(
            self.poses(),
            self.controllers().flat_map(|c| c.estimates().iter()),
        )
    }

    /// Take `start`'s whole state (a copy of it), keeping this
    /// simulation's thread count and worker threads: a benchmark that
    /// times the same steps again from the same state (`visync bench`'s
    /// scaling window), where `*self = start.clone()` would join the
    /// workers and the next step would start them again.
    pub fn reset_to(&mut self, start: &Simulation) {
        let workers = std::mem::replace(&mut self.workers, start.workers.clone());
        let threads = self.threads;
        self.clone_from(start);
        (self.workers, self.threads) = (workers, threads);
    }
}

/// What a [`Simulation`] holds in memory, array by array
/// ([`Simulation::footprint`]).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Footprint {
    /// `(array, bytes)`: capacity × element size of each array the
    /// simulation owns (the controllers' own arrays summed in one row).
    pub arrays: Vec<(&'static str, usize)>,
    /// Heap blocks those bytes are in (the allocator adds ≈ 16 bytes to
    /// each, not counted in `arrays`).
    pub heap_blocks: usize,
}

impl Footprint {
    /// Bytes of every array.
    pub fn total(&self) -> usize {
        self.arrays.iter().map(|(_, b)| b).sum()
    }
}

impl Simulation {
    /// The bytes this simulation's arrays hold, exactly (capacity × element
    /// size; the `Simulation` struct itself, the allocator's overhead per
    /// block and the worker threads' stacks are not counted): what a body
    /// and an edge cost in memory (BENCHMARKS.md, session 8).
    pub fn footprint(&self) -> Footprint {
        fn vec<T>(v: &Vec<T>) -> usize {
            v.capacity() * std::mem::size_of::<T>()
        }
        let m = &self.model;
        let (ctl_heap, ctl_blocks) = self
            .controllers
            .iter()
            .map(Controller::heap_bytes)
            .fold((0, 0), |(b, n), (b1, n1)| (b + b1, n + n1));
        let plant_heap: usize = self.plants.iter().map(Plant::heap_bytes).sum();
        let plant_blocks = self.plants.iter().filter(|p| p.heap_bytes() > 0).count();
        // The simulation's own arrays, one heap block each.
        let mut arrays = vec![
            ("model.bodies", vec(&m.bodies)),
            ("model.edges", vec(&m.edges)),
            ("numbering", self.numbering.heap_bytes()),
            ("plants", vec(&self.plants)),
            ("poses", vec(&self.poses)),
            ("next_poses", vec(&self.next_poses)),
            ("lenses", vec(&self.lenses)),
            ("saved_estimates", vec(&self.saved_estimates)),
            ("controllers", vec(&self.controllers)),
            ("frames", vec(&self.frames)),
            ("errors", vec(&self.errors)),
            ("sums", vec(&self.sums)),
            ("terms", vec(&self.terms)),
            ("metrics (edge tracks)", self.metrics.edge_bytes()),
            ("dropped", vec(&self.dropped)),
            ("down", vec(&self.down)),
            ("cold", vec(&self.cold)),
            ("edge_start", vec(&self.edge_start)),
        ];
        let blocks = arrays.iter().filter(|(_, b)| *b > 0).count() + ctl_blocks + plant_blocks;
        // What the plants and controllers hold on the heap, one row each.
        arrays.push(("plants' dynamics", plant_heap));
        arrays.push(("controllers' own arrays", ctl_heap));
        Footprint {
            arrays,
            heap_blocks: blocks,
        }
    }
}

/// [`Simulation`] as its derived `Deserialize` reads it (the fields not
/// skipped, in their order), the plants' poses from [`Simulation::poses`].
#[derive(serde::Serialize)]
#[serde(rename = "Simulation")]
struct SimulationView<'a> {
    model: &'a Model,
    numbering: &'a Numbering,
    plants: PlantsView<'a>,
    controllers: &'a [Controller],
    k: u64,
    metrics: &'a Metrics,
    diverged: &'a Option<SimError>,
    dropped: &'a [bool],
    down: &'a [bool],
    cold: &'a [bool],
}

/// The plants, each with its true pose ([`Simulation::true_pose`]).
struct PlantsView<'a>(&'a Simulation);

impl serde::Serialize for PlantsView<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let sim = self.0;
        s.collect_seq(sim.plants.iter().enumerate().map(|(i, p)| {
            let g = sim.true_pose(i);
            if g == p.pose() {
                std::borrow::Cow::Borrowed(p)
            } else {
                std::borrow::Cow::Owned(p.with_state(*g, p.velocity()))
            }
        }))
    }
}

impl serde::Serialize for Simulation {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        SimulationView {
            model: &self.model,
            numbering: &self.numbering,
            plants: PlantsView(self),
            controllers: &self.controllers,
            k: self.k,
            metrics: &self.metrics,
            diverged: &self.diverged,
            dropped: &self.dropped,
            down: &self.down,
            cold: &self.cold,
        }
        .serialize(s)
    }
}

/// Slots of `T` that span at least 128 bytes: the gap between two
/// threads' scratch ([`shares`]).
fn gap<T>() -> usize {
    128usize.div_ceil(std::mem::size_of::<T>().max(1))
}

/// Slots of a block scratch array for `runs` threads of `cap` slots each:
/// one thread's `cap`, or on a split each thread's share and its gap
/// ([`shares`]).
fn scratch_len<T>(runs: usize, cap: usize) -> usize {
    if runs > 1 {
        runs * (cap + gap::<T>())
    } else {
        runs * cap
    }
}

/// Each thread's share of a scratch array of [`scratch_len`] slots (a
/// split's): `cap` slots (fewer past its end), then a gap of at least 128
/// bytes, so that no cache line, nor the pair of lines the adjacent-line
/// prefetcher fetches, is written by two threads. Every block writes the
/// front of its thread's scratch: without the gap, the line that held one
/// thread's last slot and the next thread's first went from core to core
/// every block, 7% of the 10⁴-body split on distant cores (BENCHMARKS.md
/// session 19).
fn shares<T>(mut all: &mut [T], cap: usize) -> [&mut [T]; MAX_THREADS] {
    std::array::from_fn(|_| {
        let n = cap.min(all.len());
        let mine = take_front(&mut all, n);
        let skip = gap::<T>().min(all.len());
        take_front(&mut all, skip);
        mine
    })
}

/// The first `n` elements of `*s`, leaving the rest in `s`: hands each
/// thread its contiguous run of a per-body or per-edge array.
fn take_front<'a, T>(s: &mut &'a mut [T], n: usize) -> &'a mut [T] {
    let (front, rest) = std::mem::take(s).split_at_mut(n);
    *s = rest;
    front
}

/// The elements of `*s` from `n` on, leaving the first `n` in `s`; an
/// empty `*s` (an array the step does not use) gives an empty one.
fn take_back<'a, T>(s: &mut &'a mut [T], n: usize) -> &'a mut [T] {
    if s.is_empty() {
        return &mut [];
    }
    let (front, back) = std::mem::take(s).split_at_mut(n);
    *s = front;
    back
}

#[cfg(test)]
mod scratch {
    use super::*;

    /// Byte addresses of a share's first slot and one past its last.
    fn span<T>(s: &[T]) -> (usize, usize) {
        let a = s.as_ptr() as usize;
        (a, a + std::mem::size_of_val(s))
    }

    fn check<T: Clone>(fill: T) {
        let cap = BLOCK_EDGES;
        for runs in 2..=MAX_THREADS.min(8) {
            let mut all = vec![fill.clone(); scratch_len::<T>(runs, cap)];
            let s = shares(&mut all, cap);
            for (r, share) in s.iter().enumerate() {
                let want = if r < runs { cap } else { 0 };
                assert_eq!(share.len(), want, "thread {r} of {runs}");
            }
            for (r, pair) in s[..runs].windows(2).enumerate() {
                let (_, end) = span(pair[0]);
                let (next, _) = span(pair[1]);
                // No 128-byte pair of lines holds bytes of both.
                assert!(
                    (end - 1) / 128 < next / 128,
                    "threads {r} and {} share a pair of lines",
                    r + 1
                );
            }
        }
    }

    /// Two threads' scratch never share a cache line, whatever the
    /// allocation's alignment and the slot's size (sense's frames and
    /// errors).
    #[test]
    fn threads_write_no_common_line() {
        check(Frame::Invalid);
        check(EdgeErrorTerms::default());
        check(0u8);
    }
}

#[cfg(test)]
mod pieces {
    use super::*;

    /// The pieces of [`Simulation::partition`] cover every body once, in
    /// order, whole bodies of about equal edge counts: one on one thread,
    /// at least two a run and about [`PIECE_EDGES`] edges on several, never
    /// more than [`MAX_PIECES`] nor than the bodies.
    #[test]
    fn pieces_cover_the_bodies_in_runs_of_about_equal_edges() {
        for (bodies, threads, runs, want) in [
            (3000, 1, 1, 1),
            (3000, 2, 2, 12),
            (3000, 7, 7, 14),
            (10, 2, 2, 4),
            (10, 64, 10, 10),
            (20_000, 2, 2, MAX_PIECES),
        ] {
            let tree = crate::tree::random_tree(bodies, "pinhole", 3);
            let mut sim = Simulation::new(tree).unwrap();
            sim.set_threads(threads);
            let mut out = [usize::MAX; MAX_PIECES + 1];
            let (r, p) = sim.partition(&mut out);
            assert_eq!((r, p), (runs, want), "{bodies} bodies, {threads} threads");
            assert_eq!((out[0], out[p]), (0, bodies));
            let starts = &sim.edge_start;
            let most = starts.windows(2).map(|w| w[1] - w[0]).max().unwrap();
            let even = starts[bodies] as f64 / p as f64;
            for w in out[..=p].windows(2) {
                assert!(
                    w[0] < w[1],
                    "{bodies} bodies, {threads} threads: an empty piece"
                );
                let edges = (starts[w[1]] - starts[w[0]]) as f64;
                assert!(
                    (edges - even).abs() <= most as f64 + 1.0,
                    "{edges} edges, not {even}"
                );
            }
        }
    }
}

#[cfg(test)]
mod slots {
    use super::*;

    /// What the depth-first slots buy a split step (design.md §5.1,
    /// "Numbering and the split"): in a tree, a piece's bodies read no
    /// pose of a later piece, and each pose they read of an earlier one
    /// is an ancestor's of the piece's first body (a preorder's contiguous
    /// run enters the tree through that body's branch). Pinned on the
    /// 3 000-body random tree against the model's order: the edges whose
    /// target another piece steps.
    #[test]
    fn a_piece_reads_the_poses_of_its_own_bodies_and_its_first_body_s_ancestors() {
        let tree = crate::tree::random_tree(3000, "pinhole", 3);
        let mut sim = Simulation::new(tree).unwrap();
        sim.set_threads(2);
        let mut out = [0usize; MAX_PIECES + 1];
        let (_, pieces) = sim.partition(&mut out);
        // Each slot's target slot (a tree: one edge a follower).
        let parent: Vec<Option<usize>> = sim
            .controllers
            .iter()
            .map(|c| c.edges().first().map(|e| e.target))
            .collect();
        let ancestors = |s: usize| std::iter::successors(parent[s], |&a| parent[a]);
        let mut crossing = 0;
        for w in out[..=pieces].windows(2) {
            let (a, b) = (w[0], w[1]);
            for t in (a..b).filter_map(|s| parent[s]) {
                assert!(t < b, "a pose of a later piece");
                if t < a {
                    crossing += 1;
                    assert!(ancestors(a).any(|x| x == t), "slot {t}, piece {a}..{b}");
                }
            }
        }
        // The same pieces' sizes over the model's order.
        let model = sim.model();
        let piece_of = |i: usize| out[..=pieces].partition_point(|&b| b <= i);
        let in_model_order = model
            .edges
            .iter()
            .filter(|e| piece_of(e.observer) != piece_of(e.target))
            .count();
        assert_eq!((pieces, crossing, in_model_order), (12, 189, 2452));
    }
}

#[cfg(test)]
mod footprint {
    use super::*;
    use std::mem::size_of;

    /// The size of every struct a step touches, per body and per edge, and
    /// the whole footprint of a 10³ tree per body: printed for
    /// BENCHMARKS.md (`cargo test --release -p visync-core --lib
    /// footprint -- --nocapture`), bounded so that a field added to a hot
    /// struct shows here first.
    #[test]
    fn per_body_and_per_edge_bytes_stay_within_their_budget() {
        let per_body = [
            ("BodyModel", size_of::<crate::scenario::BodyModel>()),
            ("Camera", size_of::<crate::camera::Camera>()),
            ("Lens", size_of::<Lens>()),
            ("Plant", size_of::<Plant>()),
            ("Pose (poses)", size_of::<Pose>()),
            ("Controller", size_of::<Controller>()),
        ];
        let per_edge = [
            ("EdgeModel", size_of::<crate::scenario::EdgeModel>()),
            ("ObserverEdge", size_of::<ObserverEdge>()),
            ("FeaturePoints", size_of::<crate::features::FeaturePoints>()),
            ("Pose (estimate)", size_of::<Pose>()),
            ("EdgeSignals", size_of::<EdgeSignals>()),
            ("Frame", size_of::<Frame>()),
            ("Image", size_of::<crate::features::Image>()),
            ("EdgeErrorTerms", size_of::<EdgeErrorTerms>()),
            ("EdgeTerm", size_of::<EdgeTerm>()),
            ("EdgeTrack", size_of::<crate::metrics::EdgeTrack>()),
        ];
        for (name, b) in per_body.iter().chain(&per_edge) {
            println!("{name:<16} {b:>5} bytes");
        }
        let n = 1000;
        let sim = Simulation::new(crate::tree::random_tree(n, "pinhole", 7)).unwrap();
        let f = sim.footprint();
        for (name, b) in &f.arrays {
            println!("{name:<22} {:>8.1} bytes per body", *b as f64 / n as f64);
        }
        let total = f.total() as f64 / n as f64;
        println!(
            "total {total:.1} bytes per body, {:.2} heap blocks per body",
            f.heap_blocks as f64 / n as f64
        );
        // The shares the step streams through every step (design.md §5.1).
        let get = |name: &str| f.arrays.iter().find(|(k, _)| *k == name).unwrap().1;
        // The frames and errors are one block's scratch (each body of the
        // tree observes one target: a block of `BLOCK_EDGES`), not an array
        // of every edge.
        assert_eq!(get("frames"), BLOCK_EDGES * size_of::<Frame>());
        assert_eq!(get("errors"), BLOCK_EDGES * size_of::<EdgeErrorTerms>());
        assert_eq!(get("poses"), n * size_of::<Pose>());
        // The fused step's second poses and its log of the estimates at k.
        assert_eq!(get("next_poses"), n * size_of::<Pose>());
        // The render's cameras beside the controllers' models, half a line
        // a body (one before session 11).
        assert_eq!(get("lenses"), n * size_of::<Optics>());
        assert!(size_of::<Optics>() <= 32, "{} bytes", size_of::<Optics>());
        assert_eq!(get("saved_estimates"), (n - 1) * size_of::<Pose>());
        // 4 482 before session 8, 2 012 after it; + 192 for the fused step,
        // − 168 for the frames and errors as a block's scratch, + 64 for the
        // lenses: 2 102 (BENCHMARKS.md session 10); − 80 for the
        // controller's avoidance boxed and its observer velocity derived
        // (432 → 352 bytes: session 10, second round), − 24 for the
        // metric record without `Option`s (88 → 64), − 32 for the
        // controller's boxed slices (352 → 320, five lines): 1 975; − 32
        // for the lenses' models read from the controllers (session 11);
        // + 20 for the simulator's numbering (its four tables and the
        // metrics' edge slots, session 16): 1 963.
        assert!(total <= 1965.0, "{total:.0} bytes per body");
        assert_eq!(get("numbering"), 4 * (2 * n + 2 * (n - 1)));
        let controller = size_of::<Controller>();
        assert!(controller <= 320, "{controller} bytes");
        // The metric record, one line an edge (88 bytes before).
        let track = size_of::<crate::metrics::EdgeTrack>();
        assert!(track <= 64, "{track} bytes");
        // A dynamic-law network: each follower's Newton–Euler state is
        // counted once, on the heap.
        let model = Model::from_toml(
            include_str!("../../models/ch5_dynamic_pose.toml"),
            "ch5_dynamic_pose.toml",
        )
        .unwrap();
        let dynamic = (1..model.bodies.len()).count();
        let f = Simulation::new(model).unwrap().footprint();
        let get = |name: &str| f.arrays.iter().find(|(k, _)| *k == name).unwrap().1;
        assert_eq!(
            get("plants' dynamics"),
            dynamic * size_of::<(crate::dynamics::Dynamics, crate::se3::Vec6)>()
        );
    }
}
