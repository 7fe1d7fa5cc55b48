//! The validated model: what the simulator and every front run.

use super::*;
use crate::camera::{Camera, CameraModel, Mirror};
use crate::dynamics::Dynamics;
use crate::features::FeaturePoints;
use crate::law::{Gains, LawKind};
use crate::motion::MotionProfile;
use crate::potentials::Avoidance;
use crate::se3::{Pose, Vec3};

#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Debug, PartialEq)]
pub struct BodyModel {
    pub id: u32,
    pub initial: Pose,
    pub camera: Camera,
    pub points: FeaturePoints,
    /// `None` for the leader.
    pub gains: Option<Gains>,
    /// Newton–Euler parameters (dynamic_pose followers), else `None`.
    pub dynamics: Option<Dynamics>,
}

#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EdgeModel {
    /// 0-based index of the body that sees.
    pub observer: usize,
    /// 0-based index of the body seen.
    pub target: usize,
    pub bias: Vec3,
}

#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Noise {
    pub pixel_std: f64,
    pub seed: u64,
}

#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MetricsConfig {
    pub position_threshold: f64,
    pub rotation_threshold: f64,
    pub divergence_bound: f64,
}

/// A validated scenario: everything the fronts need, nothing unchecked.
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Debug, PartialEq)]
pub struct Model {
    pub name: String,
    pub description: String,
    pub h: f64,
    pub steps: u64,
    pub law: LawKind,
    pub bodies: Vec<BodyModel>,
    /// Edges sorted by observer, then file order.
    pub edges: Vec<EdgeModel>,
    pub leader: MotionProfile,
    pub reconstruction: Reconstruction,
    pub observer_start: ObserverStart,
    pub noise: Noise,
    pub planar: bool,
    pub metrics: MetricsConfig,
    /// (5.20)–(5.22) potentials of the pose laws, if configured.
    pub avoidance: Option<Avoidance>,
}

impl Model {
    /// Parse and validate TOML text; `file` is used in error messages.
    pub fn from_toml(text: &str, file: &str) -> Result<Model, ScenarioError> {
        let spec = parse_toml(text, file)?;
        spec.validate(file)
    }

    /// Every idealisation in force, in a fixed order (the `idealised` list
    /// of `summary.json`; README "Readings and decisions"):
    /// - `unbounded_mirror`: a panoramic camera images what no real mirror
    ///   reflects ((2.8) beyond c ∈ (0, 1) or beyond the rim);
    /// - `oracle_reconstruction`: `e_e` from the true pose, not the image;
    /// - `observer_start_truth`: observers start at the true relative pose,
    ///   which a real observer learns only from a converged first-image fit.
    pub fn idealisations(&self) -> Vec<&'static str> {
        let mut v = vec![];
        if self.bodies.iter().any(|b| {
            matches!(b.camera.model, CameraModel::Panoramic { .. })
                && b.camera.mirror == Mirror::Unbounded
        }) {
            v.push("unbounded_mirror");
        }
        if self.reconstruction == Reconstruction::Oracle {
            v.push("oracle_reconstruction");
        }
        if self.observer_start == ObserverStart::Truth {
            v.push("observer_start_truth");
        }
        v
    }

    /// Edges whose observer is body `i` (0-based), in order. The edges are
    /// sorted by observer (validation sorts them; the simulator's per-body
    /// runs rely on it), so body `i`'s are one run, found by bisection: a
    /// network's every body in O(n log E) instead of O(n E) (ten seconds
    /// of `Simulation::new` at 10⁵ bodies otherwise).
    pub fn edges_of(&self, i: usize) -> impl ExactSizeIterator<Item = (usize, &EdgeModel)> {
        let start = self.edges.partition_point(|e| e.observer < i);
        let len = self.edges[start..].partition_point(|e| e.observer == i);
        self.edges[start..start + len]
            .iter()
            .enumerate()
            .map(move |(k, e)| (start + k, e))
    }

    /// Edges whose target is body `j`: the cameras body j is rendered into.
    pub fn observers_of(&self, j: usize) -> impl Iterator<Item = (usize, &EdgeModel)> {
        self.edges
            .iter()
            .enumerate()
            .filter(move |(_, e)| e.target == j)
    }

    /// Time of step k: `k h`, computed the same way everywhere.
    pub fn time(&self, k: u64) -> f64 {
        k as f64 * self.h
    }
}
