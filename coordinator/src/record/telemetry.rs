//! Snapshots from agent telemetry (`visync spawn`, the `fmu` campaign
//! backend): the telemetry of step k carries the state at `t_k` and the
//! signals step k computes from it, while the recording convention holds
//! the signals of step k − 1 over `t_k`. This feed keeps the step before.

use super::{EdgeSample, Snapshot};
use visync_agents::protocol::{pose_from_wire, Telemetry};
use visync_core::aggregate::StepRecord;
use visync_core::metrics::EdgeError;
use visync_core::Model;

#[derive(Default)]
pub struct TelemetryFeed {
    /// The previous step's telemetry and ‖x‖.
    prev: Option<(Vec<Telemetry>, f64)>,
}

impl TelemetryFeed {
    /// Take one completed step. When `keep`, `f` gets its snapshot: the
    /// poses and estimates of the step with the signals of the step
    /// before, except at t = 0 and at the last evaluated state (`last`:
    /// x(K), or a divergence), which carry their own, as `visync run`.
    pub fn push(
        &mut self,
        model: &Model,
        rec: StepRecord,
        last: bool,
        keep: bool,
        f: impl FnOnce(&Snapshot) -> anyhow::Result<()>,
    ) -> anyhow::Result<()> {
        let held = rec.step > 0 && !last;
        if keep {
            let (sig, x_norm) = match &self.prev {
                Some((p, x)) if held => (p.as_slice(), *x),
                _ => (rec.telemetry.as_slice(), rec.x_norm),
            };
            let edges = edge_samples(model, &rec.telemetry, sig, &rec);
            f(&Snapshot {
                step: rec.step,
                time: rec.time,
                poses: &rec.poses,
                edges: &edges,
                x_norm,
            })?;
        }
        self.prev = Some((rec.telemetry, rec.x_norm));
        Ok(())
    }
}

/// Edge samples of one recorded instant: true errors and estimates of
/// `now` (the state at t_k), signals of `sig`.
fn edge_samples(
    model: &Model,
    now: &[Telemetry],
    sig: &[Telemetry],
    rec: &StepRecord,
) -> Vec<EdgeSample> {
    let mut edges = Vec::with_capacity(model.edges.len());
    for (i, (t, ts)) in now.iter().zip(sig).enumerate() {
        for ((et, es), (_, ed)) in t.edges.iter().zip(&ts.edges).zip(model.edges_of(i)) {
            let err = EdgeError::of(&rec.poses[ed.observer], &rec.poses[ed.target], &ed.bias);
            let (e_e_norm, e_c_norm) = es.norms();
            edges.push(EdgeSample {
                rotation_error: err.rotation,
                position_error: err.position,
                e_e_norm,
                e_c_norm,
                measured: es.measured,
                estimate: pose_from_wire(&et.estimate),
            });
        }
    }
    edges
}
