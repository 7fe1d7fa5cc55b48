//! `summary.json`: the contract every front writes and other tools read.

use crate::metrics::Metrics;
use crate::scenario::Model;
use crate::se3::Pose;
use crate::sim::Simulation;
use serde::{Deserialize, Serialize};

/// Lower-case hexadecimal of `bytes`: the text of every digest visync
/// writes (`final_state_sha256`, scenario hashes, FMU GUIDs).
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EdgeSummary {
    pub observer: u32,
    pub target: u32,
    pub final_rotation_error_rad: f64,
    /// `null` for attitude laws.
    pub final_position_error_m: Option<f64>,
    pub rotation_settle_s: f64,
    pub position_settle_s: Option<f64>,
    /// Steps without a valid frame (target out of view, dropped): the observer coasted.
    pub unmeasured_steps: u64,
    /// `pose_fit` reconstruction: steps whose fit failed and fell back to
    /// the first-order `e_e` (0 for the other reconstructions).
    #[serde(default)]
    pub fit_fallbacks: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BodySummary {
    pub id: u32,
    pub position: [f64; 3],
    pub rotation_vector: [f64; 3],
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub scenario: String,
    pub law: String,
    /// Which front produced it: `inproc`, `agents`, `fmu`.
    pub front: String,
    pub steps: u64,
    pub h: f64,
    pub duration_s: f64,
    pub edges: Vec<EdgeSummary>,
    pub l2_error_norm: f64,
    pub final_error_norm: f64,
    pub min_edge_distance_m: f64,
    pub bodies: Vec<BodySummary>,
    pub final_state_sha256: String,
    /// Every idealisation in force ([`Model::idealisations`]); empty = none.
    #[serde(default)]
    pub idealised: Vec<String>,
    pub diverged: bool,
    /// Why the run diverged, if it did.
    pub divergence: Option<String>,
    /// Set when a run was cut short (Ctrl-C, a dead agent): the reason.
    pub aborted: Option<String>,
    pub wall_time_s: f64,
}

impl Summary {
    /// Summary of a simulation in its current state (steps = steps taken).
    pub fn of(sim: &Simulation, front: &str, wall_time_s: f64) -> Summary {
        let poses: Vec<Pose> = sim.poses().copied().collect();
        Summary::from_parts(
            sim.model(),
            sim.metrics(),
            &poses,
            sim.fingerprint(),
            sim.step_index(),
            sim.divergence().map(|d| d.to_string()),
            front,
            wall_time_s,
        )
    }

    /// Summary from the pieces a front holds: the metrics accumulated over
    /// the steps taken, the true poses and the fingerprint of the last state.
    #[allow(clippy::too_many_arguments)]
    pub fn from_parts(
        model: &Model,
        m: &Metrics,
        poses: &[Pose],
        final_state_sha256: String,
        steps: u64,
        divergence: Option<String>,
        front: &str,
        wall_time_s: f64,
    ) -> Summary {
        let attitude = model.law.is_attitude();
        let edges = model
            .edges
            .iter()
            .enumerate()
            .map(|(e, ed)| {
                let fin = m.edge_final(e);
                EdgeSummary {
                    observer: model.bodies[ed.observer].id,
                    target: model.bodies[ed.target].id,
                    final_rotation_error_rad: fin.map_or(f64::NAN, |f| f.rotation),
                    final_position_error_m: (!attitude)
                        .then(|| fin.map_or(f64::NAN, |f| f.position)),
                    rotation_settle_s: m.rotation_settle(e),
                    position_settle_s: (!attitude).then(|| m.position_settle(e)),
                    unmeasured_steps: m.unmeasured_steps(e),
                    fit_fallbacks: m.fit_fallbacks(e),
                }
            })
            .collect();
        let bodies = poses
            .iter()
            .zip(&model.bodies)
            .map(|(g, b)| {
                let r = g.rotvec();
                BodySummary {
                    id: b.id,
                    position: [g.p.x, g.p.y, g.p.z],
                    rotation_vector: [r.x, r.y, r.z],
                }
            })
            .collect();
        Summary {
            scenario: model.name.clone(),
            law: model.law.name().to_string(),
            front: front.to_string(),
            steps,
            h: model.h,
            duration_s: model.time(model.steps),
            edges,
            l2_error_norm: m.l2_error_norm(),
            final_error_norm: m.final_error_norm(),
            min_edge_distance_m: m.min_edge_distance(),
            bodies,
            final_state_sha256,
            idealised: model
                .idealisations()
                .into_iter()
                .map(String::from)
                .collect(),
            diverged: divergence.is_some(),
            divergence,
            aborted: None,
            wall_time_s,
        }
    }
}
