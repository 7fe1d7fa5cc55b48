//! Metrics of design.md §6: ‖x‖_L2, per-edge true errors, settle times.

use crate::exact_sum::ExactSum;
use crate::law::EdgeSignals;
use crate::scenario::Model;
use crate::se3::{rotation_sin_cos, Pose, Vec3};

/// True error of one edge: angle of `R_ij` and `‖p_ij − d_ij‖`.
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EdgeError {
    pub rotation: f64,
    pub position: f64,
    /// Distance between the two bodies' origins.
    pub distance: f64,
}

impl EdgeError {
    pub fn of(g_wi: &Pose, g_wj: &Pose, bias: &Vec3) -> Self {
        Self::of_relative(&g_wi.inv_compose(g_wj), bias)
    }

    /// The same from `g_ij = g_wi⁻¹ g_wj`.
    pub fn of_relative(g_ij: &Pose, bias: &Vec3) -> Self {
        EdgeErrorTerms::of_relative(g_ij, bias).error()
    }
}

/// An [`EdgeError`] before its angle's `atan2`: what the metrics record
/// every step. The angle `atan2(sin θ, cos θ)` (libm's, ≈ 140
/// instructions) is only taken when a track's latest error is read
/// ([`Metrics::edge_final`]) or when the settle test cannot tell
/// `θ ≥ threshold` without it ([`EdgeRule::record`]): the same bits as
/// [`EdgeError::of_relative`] whenever it is read.
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EdgeErrorTerms {
    /// `‖sk(R_ij)∨‖ = sin θ` and `(tr R_ij − 1)/2 = cos θ`, clamped
    /// (`se3::rotation_sin_cos`).
    pub sin: f64,
    pub cos: f64,
    pub position: f64,
    pub distance: f64,
}

impl EdgeErrorTerms {
    pub fn of(g_wi: &Pose, g_wj: &Pose, bias: &Vec3) -> Self {
        Self::of_relative(&g_wi.inv_compose(g_wj), bias)
    }

    /// The same from `g_ij = g_wi⁻¹ g_wj`.
    #[inline]
    pub fn of_relative(g_ij: &Pose, bias: &Vec3) -> Self {
        let (sin, cos) = rotation_sin_cos(&g_ij.r);
        EdgeErrorTerms {
            sin,
            cos,
            position: (g_ij.p - bias).norm(),
            distance: g_ij.p.norm(),
        }
    }

    /// The error, its angle `atan2(sin, cos)` ([`se3::rotation_angle`]).
    pub fn error(&self) -> EdgeError {
        EdgeError {
            rotation: self.sin.atan2(self.cos),
            position: self.position,
            distance: self.distance,
        }
    }
}

/// `θ ≥ threshold` (or θ NaN) for `θ = atan2(sin, cos)`, libm's, without
/// taking it when the answer is certain: `sin·cos T − cos·sin T =
/// r sin(θ − T)` (`r = √(sin² + cos²)`, θ ∈ [0, π], T ∈ (0, π)) has the
/// sign of θ − T. Its rounding error and that of `sin T`, `cos T` are
/// below 10⁻¹⁵ (|sin| + |cos|), so beyond a margin of 10⁻¹² (|sin| + |cos|)
/// the sign is certain and |θ − T| > 10⁻¹² rad, thousands of times libm's
/// error (under an ulp, ≤ 4.5·10⁻¹⁶ on [0, π]): libm's angle is on the
/// same side of T. Within the margin (and for any non-finite term) the
/// angle is computed and compared, as before.
#[derive(Debug, Clone, Copy)]
struct AngleThreshold {
    t: f64,
    /// `(sin T, cos T)` when `T ∈ [10⁻⁶, π − 10⁻⁶]`, else always compute.
    sin_cos: Option<(f64, f64)>,
}

impl AngleThreshold {
    fn new(t: f64) -> Self {
        let inside = (1e-6..=std::f64::consts::PI - 1e-6).contains(&t);
        AngleThreshold {
            t,
            sin_cos: inside.then(|| (t.sin(), t.cos())),
        }
    }

    #[inline]
    fn at_or_above(&self, sin: f64, cos: f64) -> bool {
        if let Some((st, ct)) = self.sin_cos {
            let m = sin * ct - cos * st;
            let margin = 1e-12 * (sin.abs() + cos.abs());
            if m > margin {
                return true;
            }
            if m < -margin {
                return false;
            }
        }
        let angle = sin.atan2(cos);
        angle >= self.t || angle.is_nan()
    }
}

#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct EdgeTrack {
    /// The last recorded true error (valid once [`Metrics`] recorded a
    /// step: its `recorded`, one flag for every edge).
    last: EdgeErrorTerms,
    /// The last step at or above the rotation threshold, [`NEVER`] if none.
    last_rot_above: u64,
    /// The same for the position threshold.
    last_pos_above: u64,
    unmeasured: u64,
    #[serde(default)]
    fit_fallbacks: u64,
}

/// [`EdgeTrack`]'s "no step yet" (a step index never reaches it): the
/// record is one 64-byte line an edge, not 88 bytes of `Option`s, read and
/// written every step (BENCHMARKS.md, session 10 second round).
const NEVER: u64 = u64::MAX;

impl Default for EdgeTrack {
    fn default() -> Self {
        EdgeTrack {
            last: EdgeErrorTerms::default(),
            last_rot_above: NEVER,
            last_pos_above: NEVER,
            unmeasured: 0,
            fit_fallbacks: 0,
        }
    }
}

/// Accumulates the metrics along a run, step by step. Two are equal when
/// they record the same of every edge of the model, whatever order each
/// keeps its records in.
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Debug, Clone)]
pub struct Metrics {
    h: f64,
    steps: u64,
    rot_thr: f64,
    pos_thr: f64,
    l2_sq: f64,
    final_x: f64,
    min_distance: f64,
    edges: Vec<EdgeTrack>,
    /// Whether a step was recorded: every edge's `last` is then valid.
    #[serde(default)]
    recorded: bool,
    /// `slots[e]`: where the model's edge `e` is in `edges` (a simulator
    /// records in its own numbering, [`crate::numbering::Numbering`]);
    /// empty: the model's order.
    #[serde(default)]
    slots: Vec<u32>,
}

/// ‖x(k)‖² from the edge signals: the edges' terms summed exactly and
/// rounded once ([`ExactSum`]), so that every front, adding them in any
/// order or grouping, gets the same bits. `x_a` stacks `[sk(R̄_ij)∨;
/// e_e]`, `x_p` stacks `[e_c; e_e]`; both are `[e_c; e_e]` in the signals
/// (design.md §6).
pub fn x_norm_squared_of<'a>(signals: impl Iterator<Item = &'a EdgeSignals>) -> f64 {
    signals
        .map(|s| EdgeTerm::of(s).x2)
        .collect::<ExactSum>()
        .sum()
}

/// What the metrics read of one edge's signals: its term of ‖x(k)‖²
/// and its flags. Computed where the signals are (a step's workers, in
/// parallel) and summed there exactly ([`Metrics::record_terms`]): the
/// same terms and the same sum as from the signals, bit for bit.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EdgeTerm {
    pub x2: f64,
    pub measured: bool,
    pub fit_fallback: bool,
}

impl EdgeTerm {
    pub fn of(s: &EdgeSignals) -> Self {
        EdgeTerm {
            x2: s.e_c.norm_squared() + s.e_e.norm_squared(),
            measured: s.measured,
            fit_fallback: s.fit_fallback,
        }
    }
}

/// The per-edge part of recording step k (design.md §6), the same for
/// every edge: what a step's workers apply to their own edges in parallel.
#[derive(Debug, Clone, Copy)]
pub(crate) struct EdgeRule {
    k: u64,
    /// Step k < K: counted in the per-step tallies (step K is the final state).
    counted: bool,
    rot_thr: AngleThreshold,
    pos_thr: f64,
}

impl EdgeRule {
    /// Step k of one edge: its term's flags and its true error `e`.
    pub(crate) fn record(&self, t: &mut EdgeTrack, s: &EdgeTerm, e: &EdgeErrorTerms) {
        if !s.measured && self.counted {
            t.unmeasured += 1;
        }
        if s.fit_fallback && self.counted {
            t.fit_fallbacks += 1;
        }
        // NaN counts as "above": a non-finite error never settles.
        if self.rot_thr.at_or_above(e.sin, e.cos) {
            t.last_rot_above = self.k;
        }
        if e.position >= self.pos_thr || e.position.is_nan() {
            t.last_pos_above = self.k;
        }
        t.last = *e;
    }
}

impl PartialEq for Metrics {
    fn eq(&self, o: &Self) -> bool {
        // The fields as the derive compared them (floats by `==`), the
        // records edge by edge in the model's order.
        (self.h, self.steps, self.rot_thr, self.pos_thr) == (o.h, o.steps, o.rot_thr, o.pos_thr)
            && (self.l2_sq, self.final_x, self.min_distance) == (o.l2_sq, o.final_x, o.min_distance)
            && self.recorded == o.recorded
            && self.edges.len() == o.edges.len()
            && (0..self.edges.len()).all(|e| self.track(e) == o.track(e))
    }
}

impl Metrics {
    pub fn new(model: &Model) -> Self {
        Metrics {
            h: model.h,
            steps: model.steps,
            rot_thr: model.metrics.rotation_threshold,
            pos_thr: model.metrics.position_threshold,
            l2_sq: 0.0,
            final_x: 0.0,
            min_distance: f64::INFINITY,
            edges: vec![EdgeTrack::default(); model.edges.len()],
            recorded: false,
            slots: Vec::new(),
        }
    }

    /// The per-edge records kept in a simulator's edge slots: `slots[e]`
    /// is the model's edge `e`'s ([`crate::numbering::Numbering`]).
    pub(crate) fn in_slots(mut self, slots: Vec<u32>) -> Self {
        debug_assert_eq!(slots.len(), self.edges.len());
        self.slots = slots;
        self
    }

    /// The record of the model's edge `e`.
    fn track(&self, e: usize) -> &EdgeTrack {
        let s = self.slots.get(e).map_or(e, |&s| s as usize);
        &self.edges[s]
    }

    /// Record step k (0..=K) from the edge signals in global edge order;
    /// returns ‖x(k)‖. Step K (the final state) enters the final values but
    /// not the L2 sum `Σ_{k<K} ‖x(k)‖² h`.
    pub fn record_signals<'a>(
        &mut self,
        k: u64,
        signals: impl Iterator<Item = &'a EdgeSignals>,
        errors: &[EdgeErrorTerms],
    ) -> f64 {
        self.record_terms(k, signals.map(EdgeTerm::of), errors)
    }

    /// [`Metrics::record_signals`] from each edge's [`EdgeTerm`].
    pub fn record_terms(
        &mut self,
        k: u64,
        terms: impl Iterator<Item = EdgeTerm>,
        errors: &[EdgeErrorTerms],
    ) -> f64 {
        // The model's order (a simulator's record in slots sums itself).
        debug_assert!(self.slots.is_empty());
        let rule = self.edge_rule(k);
        let mut min_distance = f64::INFINITY;
        let mut x2 = ExactSum::ZERO;
        for ((t, e), s) in self.edges.iter_mut().zip(errors).zip(terms) {
            rule.record(t, &s, e);
            min_distance = min_distance.min(e.distance);
            x2.add(s.x2);
        }
        self.record_sums(k, x2.sum(), min_distance)
    }

    /// What [`EdgeRule::record`] needs to record step k.
    pub(crate) fn edge_rule(&self, k: u64) -> EdgeRule {
        EdgeRule {
            k,
            counted: k < self.steps,
            rot_thr: AngleThreshold::new(self.rot_thr),
            pos_thr: self.pos_thr,
        }
    }

    /// The per-edge records, in global edge order, or a simulator's edge
    /// slots (its workers each take their run of edges,
    /// [`EdgeRule::record`]).
    pub(crate) fn edge_tracks_mut(&mut self) -> &mut [EdgeTrack] {
        &mut self.edges
    }

    /// Bytes of the per-edge records (capacity × size).
    pub(crate) fn edge_bytes(&self) -> usize {
        self.edges.capacity() * std::mem::size_of::<EdgeTrack>() + 4 * self.slots.capacity()
    }

    /// The serial end of step k's record once every edge went through
    /// [`EdgeRule::record`]: `x2 = ‖x(k)‖²` ([`ExactSum`]) and
    /// the step's smallest edge distance (a minimum: the same in any
    /// grouping). Returns ‖x(k)‖.
    pub(crate) fn record_sums(&mut self, k: u64, x2: f64, min_distance: f64) -> f64 {
        if k < self.steps {
            self.l2_sq += x2 * self.h;
        }
        self.final_x = x2.sqrt();
        self.recorded = true;
        self.min_distance = self.min_distance.min(min_distance);
        self.final_x
    }

    pub fn l2_error_norm(&self) -> f64 {
        self.l2_sq.sqrt()
    }

    pub fn final_error_norm(&self) -> f64 {
        self.final_x
    }

    /// Smallest distance between an observer and its target seen so far.
    pub fn min_edge_distance(&self) -> f64 {
        self.min_distance
    }

    pub fn edge_count(&self) -> usize {
        self.edges.len()
    }

    /// Latest true error of edge `e`.
    pub fn edge_final(&self, e: usize) -> Option<EdgeError> {
        self.recorded.then(|| self.track(e).last.error())
    }

    /// Last time (s) the rotation error of edge `e` was at or above its threshold; 0 if never.
    pub fn rotation_settle(&self, e: usize) -> f64 {
        self.settle(self.track(e).last_rot_above)
    }

    /// Steps at which edge `e`'s observer had no valid measurement (it coasted).
    pub fn unmeasured_steps(&self, e: usize) -> u64 {
        self.track(e).unmeasured
    }

    /// Steps at which edge `e`'s pose fit failed and the first-order `e_e` was used.
    pub fn fit_fallbacks(&self, e: usize) -> u64 {
        self.track(e).fit_fallbacks
    }

    pub fn position_settle(&self, e: usize) -> f64 {
        self.settle(self.track(e).last_pos_above)
    }

    /// The time of step `last_above` (0 if [`NEVER`]).
    fn settle(&self, last_above: u64) -> f64 {
        match last_above {
            NEVER => 0.0,
            k => k as f64 * self.h,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    /// The settle test's decision as the metrics took it before: libm's
    /// angle compared with the threshold.
    fn with_atan2(t: f64, sin: f64, cos: f64) -> bool {
        let angle = sin.atan2(cos);
        angle >= t || angle.is_nan()
    }

    /// A threshold (inside `[10⁻⁶, π − 10⁻⁶]` or not) and `(sin, cos)` as
    /// `rotation_sin_cos` gives them: at the threshold to within 10⁻⁹ rad
    /// or a few ulps, anywhere, at 0 and π, scaled (a non-rotation `R`), or
    /// non-finite.
    fn case() -> impl Strategy<Value = (f64, f64, f64)> {
        let t = prop_oneof![
            4 => 1e-6f64..PI - 1e-6,
            1 => prop_oneof![Just(0.0), Just(-1.0), Just(4.0), Just(1e-7), Just(f64::NAN)],
        ];
        (t, 0u8..10, -1e-9f64..1e-9, 0.0f64..PI, 0.5f64..2.0).prop_map(|(t, case, d, th, scale)| {
            let near = if t.is_finite() { t } else { 0.5 };
            let (sin, cos) = match case {
                0..=2 => ((near + d).sin().abs(), (near + d).cos()),
                3 => {
                    // T a few ulps off: where libm's rounding decides.
                    let k = (d * 4e9) as i64;
                    let th = f64::from_bits((near.to_bits() as i64 + k) as u64);
                    (th.sin().abs(), th.cos())
                }
                4 => (th.sin() * scale, (th.cos() * scale).clamp(-1.0, 1.0)),
                5 => (0.0, if d > 0.0 { 1.0 } else { -1.0 }),
                6 => (f64::NAN, th.cos()),
                7 => (f64::INFINITY, 1.0),
                8 => (th.sin(), f64::NAN),
                _ => (th.sin(), th.cos()),
            };
            (t, sin, cos)
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(3000))]
        /// `AngleThreshold::at_or_above` decides `atan2(sin, cos) ≥ T` (or
        /// NaN) exactly as computing the angle does.
        #[test]
        fn the_settle_test_without_atan2_decides_as_atan2((t, sin, cos) in case()) {
            let rule = AngleThreshold::new(t);
            prop_assert_eq!(rule.at_or_above(sin, cos), with_atan2(t, sin, cos));
        }
    }

    /// The cases above reach both sides of the threshold, on the certain
    /// path and within the margin (where the angle is computed).
    #[test]
    fn the_cases_reach_both_sides_and_the_margin() {
        use proptest::strategy::ValueTree;
        let mut runner = proptest::test_runner::TestRunner::deterministic();
        let (mut above, mut below, mut margin) = (0, 0, 0);
        for _ in 0..3000 {
            let (t, sin, cos) = case().new_tree(&mut runner).expect("case").current();
            let rule = AngleThreshold::new(t);
            if let Some((st, ct)) = rule.sin_cos {
                let m = sin * ct - cos * st;
                if m.abs() <= 1e-12 * (sin.abs() + cos.abs()) {
                    margin += 1;
                }
            }
            if with_atan2(t, sin, cos) {
                above += 1;
            } else {
                below += 1;
            }
        }
        assert!(
            above > 500 && below > 500 && margin > 50,
            "{above} {below} {margin}"
        );
    }
}
