//! The coordinator's view of a distributed run: telemetry of every body,
//! step by step, folded into the core's [`Metrics`] in the order
//! `visync run` uses, and the final [`Summary`] (same fields, same
//! `final_state_sha256`).

use crate::protocol::{pose_from_wire, Cause, Telemetry};
use std::collections::{BTreeMap, HashMap};
use visync_core::law::EdgeSignals;
use visync_core::metrics::{EdgeError, Metrics};
use visync_core::se3::Pose;
use visync_core::sim::{divergence_reason, state_fingerprint, SimError};
use visync_core::{Model, Summary};

/// One completed step, for recorders.
#[derive(Debug, Clone)]
pub struct StepRecord {
    pub step: u64,
    pub time: f64,
    pub x_norm: f64,
    pub poses: Vec<Pose>,
    /// Every body's telemetry of the step, in body order.
    pub telemetry: Vec<Telemetry>,
}

#[derive(Debug, Clone)]
struct State {
    step: u64,
    poses: Vec<Pose>,
    estimates: Vec<Pose>,
}

pub struct Aggregator {
    model: Model,
    /// The `front` of the summary (`agents`, `fmu`).
    front: &'static str,
    metrics: Metrics,
    index_of: HashMap<u32, usize>,
    /// Edges each body observes (its telemetry's edge count).
    edge_counts: Vec<usize>,
    /// Telemetry of the steps not yet complete, and how many bodies sent it.
    pending: BTreeMap<u64, (usize, Vec<Option<Telemetry>>)>,
    next: u64,
    last: Option<State>,
    divergence: Option<String>,
    finished: bool,
    /// Telemetry that could not be used (unknown body, old step, duplicate).
    pub rejected: u64,
}

impl Aggregator {
    /// The aggregator of a run of `model` on the front end `front`.
    pub fn new(model: Model, front: &'static str) -> Self {
        Aggregator {
            front,
            metrics: Metrics::new(&model),
            index_of: model
                .bodies
                .iter()
                .enumerate()
                .map(|(n, b)| (b.id, n))
                .collect(),
            edge_counts: (0..model.bodies.len())
                .map(|i| model.edges_of(i).count())
                .collect(),
            model,
            pending: BTreeMap::new(),
            next: 0,
            last: None,
            divergence: None,
            finished: false,
            rejected: 0,
        }
    }

    pub fn is_finished(&self) -> bool {
        self.finished
    }

    /// Last step whose telemetry is complete.
    pub fn last_step(&self) -> Option<u64> {
        self.last.as_ref().map(|s| s.step)
    }

    /// Steps whose telemetry has not fully arrived, with the bodies missing.
    pub fn waiting_for(&self) -> Vec<u32> {
        match self.pending.get(&self.next) {
            None => self.model.bodies.iter().map(|b| b.id).collect(),
            Some((_, v)) => v
                .iter()
                .zip(&self.model.bodies)
                .filter(|(t, _)| t.is_none())
                .map(|(_, b)| b.id)
                .collect(),
        }
    }

    /// Why [`Aggregator::push`] would reject this message, if it would:
    /// an unknown body or the wrong edge count (`UnexpectedKey`), a step
    /// already folded or after the end (`StaleStep`) or beyond the run
    /// (`FutureStep`), a body's second message for a step (`Duplicate`).
    pub fn check(&self, step: u64, t: &Telemetry) -> Result<(), Cause> {
        let Some(&i) = self.index_of.get(&t.body) else {
            return Err(Cause::UnexpectedKey);
        };
        if t.edges.len() != self.edge_counts[i] {
            return Err(Cause::UnexpectedKey);
        }
        if self.finished || step < self.next {
            return Err(Cause::StaleStep);
        }
        if step > self.model.steps {
            return Err(Cause::FutureStep);
        }
        match self.pending.get(&step) {
            Some((_, slot)) if slot[i].is_some() => Err(Cause::Duplicate),
            _ => Ok(()),
        }
    }

    /// Take one telemetry message; returns the steps it completed.
    pub fn push(&mut self, step: u64, t: Telemetry) -> Vec<StepRecord> {
        let n = self.model.bodies.len();
        let Some(&i) = self.index_of.get(&t.body) else {
            self.rejected += 1;
            return vec![];
        };
        if self.finished || step < self.next || step > self.model.steps {
            self.rejected += 1;
            return vec![];
        }
        let (count, slot) = self
            .pending
            .entry(step)
            .or_insert_with(|| (0, vec![None; n]));
        if slot[i].is_some() || t.edges.len() != self.edge_counts[i] {
            self.rejected += 1;
            return vec![];
        }
        slot[i] = Some(t);
        *count += 1;
        let mut done = vec![];
        while !self.finished && self.pending.get(&self.next).is_some_and(|(c, _)| *c == n) {
            let k = self.next;
            let ts: Vec<Telemetry> = self
                .pending
                .remove(&k)
                .expect("checked")
                .1
                .into_iter()
                .map(|t| t.expect("counted"))
                .collect();
            done.push(self.process(k, ts));
            self.next += 1;
        }
        done
    }

    /// Step k of every body: the metrics and divergence test of
    /// `Simulation::observe`, on the same values in the same order.
    fn process(&mut self, k: u64, ts: Vec<Telemetry>) -> StepRecord {
        let poses: Vec<Pose> = ts.iter().map(|t| pose_from_wire(&t.pose)).collect();
        let signals: Vec<EdgeSignals> = ts
            .iter()
            .flat_map(|t| t.edges.iter().map(|e| e.signals()))
            .collect();
        let estimates: Vec<Pose> = ts
            .iter()
            .flat_map(|t| t.edges.iter().map(|e| pose_from_wire(&e.estimate)))
            .collect();
        let errors: Vec<EdgeError> = self
            .model
            .edges
            .iter()
            .map(|e| EdgeError::of(&poses[e.observer], &poses[e.target], &e.bias))
            .collect();
        let x = self.metrics.record_signals(k, signals.iter(), &errors);
        let time = self.model.time(k);
        if let Some(reason) = divergence_reason(
            x,
            estimates.iter(),
            poses.iter(),
            self.model.metrics.divergence_bound,
        ) {
            self.divergence = Some(
                SimError::Diverged {
                    step: k,
                    time,
                    reason,
                }
                .to_string(),
            );
            self.finished = true;
        }
        if k == self.model.steps {
            self.finished = true;
        }
        self.last = Some(State {
            step: k,
            poses: poses.clone(),
            estimates,
        });
        StepRecord {
            step: k,
            time,
            x_norm: x,
            poses,
            telemetry: ts,
        }
    }

    /// `summary.json` of the run so far (`aborted` when it was cut short).
    pub fn summary(&self, wall_time_s: f64, aborted: Option<String>) -> Summary {
        let (poses, estimates, steps) = match &self.last {
            Some(s) => (s.poses.clone(), s.estimates.clone(), s.step),
            None => (
                self.model.bodies.iter().map(|b| b.initial).collect(),
                vec![],
                0,
            ),
        };
        let mut s = Summary::from_parts(
            &self.model,
            &self.metrics,
            &poses,
            state_fingerprint(&poses, &estimates),
            steps,
            self.divergence.clone(),
            self.front,
            wall_time_s,
        );
        s.aborted = aborted;
        s
    }
}
