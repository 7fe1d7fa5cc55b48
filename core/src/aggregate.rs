//! The coordinator's view of a distributed run: the telemetry each body
//! publishes per step ([`Telemetry`]), folded step by step into the
//! core's [`Metrics`] in the order `visync run` uses, and the final
//! [`Summary`] (same fields, same `final_state_sha256`, design.md §9).
//! Pure: the agents' wire protocol and the FMU masters feed it records.

use crate::ids::IdMap;
use crate::law::EdgeSignals;
use crate::metrics::{EdgeErrorTerms, EdgeTerm, Metrics};
use crate::se3::{Pose, Vec6};
use crate::sim::{divergence_reason, name_non_finite, state_fingerprint, EdgeQuantities, SimError};
use crate::{Model, Summary};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// A pose as `p` then `R` row-major (the core's `Pose::to_array`).
pub type WirePose = [f64; 12];

/// One observer edge of the publishing body at the step: what the
/// coordinator folds, not the signals themselves. The summary's term of
/// the edge is `‖e_c‖² + ‖e_e‖²` ([`EdgeTerm::of`]) and the recording
/// carries `‖e_e‖`, `‖e_c‖` (their square roots, as nalgebra's `norm`
/// computes them); the divergence report names a quantity only by whether
/// it is finite. So the squared norms and the finiteness travel, 16 bytes
/// and three flags where the three 6-vectors took 144 (format 9): the same
/// bits in every front, a third of a 1 000-body tree's telemetry bytes
/// gone (docs/protocol.md "Telemetry").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EdgeTelemetry {
    pub target: u32,
    /// Estimate `ḡ_sj(k)` the step's inputs were computed from.
    pub estimate: WirePose,
    /// `‖e_e‖²` (`Vec6::norm_squared`).
    pub e_e2: f64,
    /// `‖e_c‖²`.
    pub e_c2: f64,
    pub e_e_finite: bool,
    pub e_c_finite: bool,
    pub u_finite: bool,
    pub measured: bool,
    /// The `pose_fit` reconstruction fell back to the first-order `e_e`.
    pub fit_fallback: bool,
}

impl EdgeTelemetry {
    pub fn new(target: u32, estimate: &Pose, s: &EdgeSignals) -> Self {
        let q = EdgeQuantities::of(target, s, estimate);
        EdgeTelemetry {
            target,
            estimate: estimate.to_array(),
            e_e2: s.e_e.norm_squared(),
            e_c2: s.e_c.norm_squared(),
            e_e_finite: q.e_e_finite,
            e_c_finite: q.e_c_finite,
            u_finite: q.u_finite,
            measured: s.measured,
            fit_fallback: s.fit_fallback,
        }
    }

    /// The edge's summary term: [`EdgeTerm::of`] of the signals it came
    /// from, bit for bit (the same two squared norms, summed in its order).
    pub fn term(&self) -> EdgeTerm {
        EdgeTerm {
            x2: self.e_c2 + self.e_e2,
            measured: self.measured,
            fit_fallback: self.fit_fallback,
        }
    }

    /// `‖e_e‖` and `‖e_c‖` as `Vec6::norm` gives them (the square root of
    /// `norm_squared`).
    pub fn norms(&self) -> (f64, f64) {
        (self.e_e2.sqrt(), self.e_c2.sqrt())
    }

    fn quantities(&self) -> EdgeQuantities {
        EdgeQuantities {
            target: self.target,
            e_e_finite: self.e_e_finite,
            e_c_finite: self.e_c_finite,
            u_finite: self.u_finite,
            estimate_finite: self.estimate.iter().all(|x| x.is_finite()),
        }
    }
}

/// `visync/<run>/telemetry/<i>`: what body i did at step k.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Telemetry {
    pub body: u32,
    /// True pose `g_wi(k)` (before the step's advance).
    pub pose: WirePose,
    /// Whether the commanded body velocity `V_wi(k)` is finite (what the
    /// divergence report needs of it).
    pub command_finite: bool,
    pub edges: Vec<EdgeTelemetry>,
}

impl Telemetry {
    /// Body `body`'s record: its true pose, whether its command is finite,
    /// and one [`EdgeTelemetry`] per observer edge.
    pub fn new(body: u32, pose: &Pose, command: &Vec6, edges: Vec<EdgeTelemetry>) -> Self {
        Telemetry {
            body,
            pose: pose.to_array(),
            command_finite: command.iter().all(|x| x.is_finite()),
            edges,
        }
    }
}

/// Why a received message was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Cause {
    UnexpectedKey,
    StaleStep,
    FutureStep,
    Malformed,
    Duplicate,
}

/// Ranges per body in a re-send ask ([`Lack`]), its open tail included:
/// beyond them the last one kept is opened (everything from its start
/// on), so a body with many gaps re-sends copies, never loses a record.
/// Bounds the ask: docs/protocol.md "Telemetry" gives its size.
pub const LACK_RANGES: usize = 4;

/// The steps `start..end` (half-open, `start < end`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct StepRange {
    pub start: u64,
    pub end: u64,
}

/// The steps of one body's telemetry the coordinator lacks: those in
/// `ranges` (sorted, disjoint, none touching another or the tail, at most
/// [`LACK_RANGES`] − 1) and every step from `from` on (the open tail).
/// Decoding refuses any other shape.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "LackFields")]
pub struct Lack {
    pub body: u32,
    pub ranges: Vec<StepRange>,
    pub from: u64,
}

#[derive(Deserialize)]
struct LackFields {
    body: u32,
    ranges: Vec<StepRange>,
    from: u64,
}

impl TryFrom<LackFields> for Lack {
    type Error = String;

    fn try_from(l: LackFields) -> Result<Self, String> {
        let lack = Lack {
            body: l.body,
            ranges: l.ranges,
            from: l.from,
        };
        lack.check()?;
        Ok(lack)
    }
}

impl Lack {
    /// Whether the coordinator lacks this body's record of `step`.
    pub fn contains(&self, step: u64) -> bool {
        step >= self.from || self.ranges.iter().any(|r| r.start <= step && step < r.end)
    }

    /// The shape [`Lack`] documents, or what breaks it.
    pub fn check(&self) -> Result<(), String> {
        if self.ranges.len() >= LACK_RANGES {
            return Err(format!(
                "body {}: {} ranges and the tail, at most {LACK_RANGES} in all",
                self.body,
                self.ranges.len()
            ));
        }
        let mut floor = 0;
        for (n, r) in self.ranges.iter().enumerate() {
            // Each starts after the previous one's end (not touching it)
            // and ends before the tail (not touching it either).
            if r.start >= r.end || (n > 0 && r.start <= floor) || r.end >= self.from {
                return Err(format!(
                    "body {}: range {}..{} out of order",
                    self.body, r.start, r.end
                ));
            }
            floor = r.end;
        }
        Ok(())
    }
}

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
    index_of: IdMap<u32, usize>,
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

    /// What to ask again when the telemetry stops completing steps: for
    /// every body lacking a step up to the newest one pending (every body
    /// if nothing is pending), in scenario order, the steps it lacks among
    /// the pending ones and every step after the newest it holds
    /// ([`Lack`]); at most [`LACK_RANGES`] ranges a body (the last one
    /// kept opened: copies, never a loss).
    pub fn lacking(&self) -> Vec<Lack> {
        let newest = self.pending.keys().next_back().copied();
        let mut out = vec![];
        for (n, b) in self.model.bodies.iter().enumerate() {
            let mut ranges = vec![];
            // The first step not known held from here on.
            let mut from = self.next;
            for (&k, (_, slots)) in &self.pending {
                if slots[n].is_some() {
                    if k > from {
                        ranges.push(StepRange {
                            start: from,
                            end: k,
                        });
                    }
                    from = k + 1;
                }
            }
            if ranges.is_empty() && newest.is_some_and(|k| from > k) {
                continue; // holds every pending step: lacks nothing yet
            }
            if ranges.len() >= LACK_RANGES {
                from = ranges[LACK_RANGES - 1].start;
                ranges.truncate(LACK_RANGES - 1);
            }
            out.push(Lack {
                body: b.id,
                ranges,
                from,
            });
        }
        out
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
        let poses: Vec<Pose> = ts.iter().map(|t| Pose::from_array(&t.pose)).collect();
        let estimates: Vec<Pose> = ts
            .iter()
            .flat_map(|t| t.edges.iter().map(|e| Pose::from_array(&e.estimate)))
            .collect();
        let errors: Vec<EdgeErrorTerms> = self
            .model
            .edges
            .iter()
            .map(|e| EdgeErrorTerms::of(&poses[e.observer], &poses[e.target], &e.bias))
            .collect();
        let terms = ts
            .iter()
            .flat_map(|t| t.edges.iter().map(EdgeTelemetry::term));
        let x = self.metrics.record_terms(k, terms, &errors);
        let time = self.model.time(k);
        if let Some(reason) = divergence_reason(
            x,
            estimates.iter(),
            poses.iter(),
            self.model.metrics.divergence_bound,
        ) {
            // Name the culprit as `Simulation::observe` does.
            let reason = non_finite_quantity(&ts).unwrap_or(reason);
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

/// The first non-finite quantity of a step's telemetry (body order), named
/// as `visync run` names it.
fn non_finite_quantity(ts: &[Telemetry]) -> Option<String> {
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    let bodies = ts.iter().map(|t| {
        let edges = t.edges.iter().map(EdgeTelemetry::quantities);
        (t.body, edges, t.command_finite)
    });
    name_non_finite(bodies, ts.iter().map(|t| (t.body, finite(&t.pose))))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> Model {
        let text = include_str!("../../models/ch4_pose.toml");
        let mut m = Model::from_toml(text, "ch4_pose.toml").unwrap();
        m.steps = 3;
        m
    }

    /// An edge's signals at rest, measured.
    fn rest() -> EdgeSignals {
        EdgeSignals {
            e_e: Vec6::zeros(),
            e_c: Vec6::zeros(),
            u: Vec6::zeros(),
            measured: true,
            fit_fallback: false,
        }
    }

    /// Body `n`'s (index) telemetry of a step: its true initial pose, its
    /// edges at rest.
    fn telemetry(m: &Model, n: usize) -> Telemetry {
        let edges = m
            .edges_of(n)
            .map(|(_, e)| EdgeTelemetry::new(m.bodies[e.target].id, &Pose::identity(), &rest()))
            .collect();
        Telemetry::new(m.bodies[n].id, &m.bodies[n].initial, &Vec6::zeros(), edges)
    }

    fn lack(body: u32, ranges: &[(u64, u64)], from: u64) -> Lack {
        Lack {
            body,
            ranges: ranges
                .iter()
                .map(|&(start, end)| StepRange { start, end })
                .collect(),
            from,
        }
    }

    #[test]
    fn the_bodies_lacking_are_those_missing_from_any_incomplete_step() {
        let m = model();
        let ids: Vec<u32> = m.bodies.iter().map(|b| b.id).collect();
        let mut agg = Aggregator::new(m.clone(), "agents");
        let everyone_from = |k| ids.iter().map(|&b| lack(b, &[], k)).collect::<Vec<_>>();
        assert_eq!(agg.lacking(), everyone_from(0), "nothing arrived");
        // Step 0 lacks the last body, step 2 (ahead) the first two; step 1
        // nobody sent.
        for i in 0..ids.len() - 1 {
            agg.push(0, telemetry(&m, i));
        }
        for i in 2..ids.len() {
            agg.push(2, telemetry(&m, i));
        }
        let last = ids.len() - 1;
        let mut want = vec![lack(ids[0], &[], 1), lack(ids[1], &[], 1)];
        want.extend((2..last).map(|i| lack(ids[i], &[(1, 2)], 3)));
        want.push(lack(ids[last], &[(0, 2)], 3));
        assert_eq!(agg.lacking(), want);
        // Step 0 complete, step 1 not begun: everyone, from step 1 on,
        // with the gap before the step 2 most of them hold.
        agg.push(0, telemetry(&m, last));
        assert_eq!(agg.last_step(), Some(0));
        let mut want = vec![lack(ids[0], &[], 1), lack(ids[1], &[], 1)];
        want.extend((2..ids.len()).map(|i| lack(ids[i], &[(1, 2)], 3)));
        assert_eq!(agg.lacking(), want);
        // Step 1 of everyone: step 2 lacks the first two bodies only; the
        // others hold every pending step and are not named.
        for i in 0..ids.len() {
            agg.push(1, telemetry(&m, i));
        }
        assert_eq!(agg.last_step(), Some(1));
        assert_eq!(agg.lacking(), [lack(ids[0], &[], 2), lack(ids[1], &[], 2)]);
    }

    #[test]
    fn lacking_ranges_are_capped_by_opening_the_last_one_kept() {
        let mut m = model();
        m.steps = 100;
        let mut agg = Aggregator::new(m.clone(), "agents");
        // Body index 0 holds every other step from 2 on (the coordinator
        // lacks 0..2, 3, 5, 7, ...); body 1 holds 10..=12 and 20; the
        // others hold steps 0..=40 but step 0 of body 4 and 30 of body 3.
        for k in (2..=20).step_by(2) {
            agg.push(k, telemetry(&m, 0));
        }
        for k in [10, 11, 12, 20] {
            agg.push(k, telemetry(&m, 1));
        }
        for i in 2..m.bodies.len() {
            for k in 0..=40 {
                if (i, k) != (4, 0) && (i, k) != (3, 30) {
                    agg.push(k, telemetry(&m, i));
                }
            }
        }
        assert_eq!(agg.last_step(), None);
        let ids: Vec<u32> = m.bodies.iter().map(|b| b.id).collect();
        let got = agg.lacking();
        assert_eq!(
            got,
            [
                // Gaps 0..2, 3..4, 5..6, 7..8, ...: three kept, the fourth
                // opened (every step from 5 on: nothing lost).
                lack(ids[0], &[(0, 2), (3, 4), (5, 6)], 7),
                lack(ids[1], &[(0, 10), (13, 20)], 21),
                // Body 2 holds every pending step: not named.
                lack(ids[3], &[(30, 31)], 41),
                lack(ids[4], &[(0, 1)], 41),
            ]
        );
        for l in &got {
            assert_eq!(l.check(), Ok(()));
            assert!(l.ranges.len() < LACK_RANGES);
        }
        // Every record the coordinator does not hold is asked for; the
        // capped body re-sends copies of what it holds from 7 on, the
        // others nothing they hold.
        for l in &got {
            let i = ids.iter().position(|&b| b == l.body).unwrap();
            for k in 0..=m.steps {
                let held = agg.check(k, &telemetry(&m, i)) == Err(Cause::Duplicate);
                if !held {
                    assert!(l.contains(k), "body {} step {k} not asked", l.body);
                } else if i != 0 || k < 7 {
                    assert!(!l.contains(k), "body {} step {k} held, asked", l.body);
                }
            }
        }
    }

    #[test]
    fn a_lack_of_another_shape_is_refused() {
        assert_eq!(lack(1, &[(0, 2), (3, 4), (5, 6)], 7).check(), Ok(()));
        for bad in [
            lack(1, &[(0, 2), (3, 4), (5, 6), (8, 9)], 10), // too many
            lack(1, &[(2, 2)], 5),                          // empty
            lack(1, &[(3, 2)], 5),                          // reversed
            lack(1, &[(0, 2), (2, 4)], 5),                  // touching
            lack(1, &[(3, 4), (0, 2)], 5),                  // unsorted
            lack(1, &[(0, 5)], 5),                          // touching the tail
            lack(1, &[(0, 6)], 5),                          // over the tail
        ] {
            assert!(bad.check().is_err(), "{bad:?}");
        }
    }

    #[test]
    fn steps_complete_in_order_once_every_body_reported_and_bad_records_are_named() {
        let m = model();
        let n = m.bodies.len();
        let mut agg = Aggregator::new(m.clone(), "agents");
        // Step 1 arrives complete before step 0: nothing completes yet.
        for i in 0..n {
            assert_eq!(agg.check(1, &telemetry(&m, i)), Ok(()));
            assert!(agg.push(1, telemetry(&m, i)).is_empty());
        }
        assert_eq!(agg.last_step(), None);
        for i in 0..n - 1 {
            assert!(agg.push(0, telemetry(&m, i)).is_empty());
        }
        assert_eq!(agg.waiting_for(), vec![m.bodies[n - 1].id]);
        assert_eq!(
            agg.check(0, &telemetry(&m, 0)),
            Err(Cause::Duplicate),
            "a body's second record of a step"
        );
        // The last record of step 0 completes steps 0 and 1, in order.
        let done = agg.push(0, telemetry(&m, n - 1));
        assert_eq!(done.iter().map(|r| r.step).collect::<Vec<_>>(), [0, 1]);
        assert!(done.iter().all(|r| r.telemetry.len() == n));
        assert_eq!(agg.last_step(), Some(1));
        assert_eq!(agg.check(0, &telemetry(&m, 0)), Err(Cause::StaleStep));
        assert_eq!(
            agg.check(m.steps + 1, &telemetry(&m, 0)),
            Err(Cause::FutureStep)
        );
        let mut stranger = telemetry(&m, 0);
        stranger.body = 99;
        assert_eq!(agg.check(2, &stranger), Err(Cause::UnexpectedKey));
        let mut wrong_edges = telemetry(&m, 1);
        wrong_edges.edges.clear();
        assert_eq!(agg.check(2, &wrong_edges), Err(Cause::UnexpectedKey));
        assert!(agg.push(2, stranger).is_empty());
        assert_eq!(agg.rejected, 1);
        // Through the last step: the run is finished.
        for k in 2..=m.steps {
            for i in 0..n {
                agg.push(k, telemetry(&m, i));
            }
        }
        assert!(agg.is_finished());
        assert_eq!(agg.summary(0.0, None).steps, m.steps);
    }
}
