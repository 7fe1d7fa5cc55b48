//! Expectations: resolved against the model when the campaign is planned,
//! evaluated against a case's `summary.json` after it ran.

use super::spec::{ExpectKind, ExpectSpec};
use serde::Serialize;
use visync_core::{Model, Summary};

/// The ε the campaign asks `visync gains` for (its default).
const GAINS_EPSILON: f64 = 0.5;

#[derive(Debug, Clone, PartialEq)]
pub struct Expectation {
    pub kind: ExpectKind,
    /// Index into `model.edges`; `None` = every edge.
    pub edge: Option<usize>,
    pub bound: Bound,
    pub kappa: Option<f64>,
    /// Where κ comes from: the campaign file, or `visync gains` (the
    /// certified κ of the case's scenario at ε = 0.5) when not given.
    pub kappa_source: String,
    pub value: bool,
    pub sha256: String,
    /// `l2_dissipation`: `(κ, U(0))` of every certificate found for the
    /// case's scenario and initial state (empty: none; `kappa_source` says why).
    pub storage: Vec<visync_core::gains::StorageBound>,
    /// Where it was written (`cases[2].expect[0]`), for the report.
    pub source: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Bound {
    pub min: Option<f64>,
    pub max: Option<f64>,
    pub approx: Option<f64>,
    pub rel_tol: f64,
}

impl Bound {
    fn holds(&self, x: f64) -> bool {
        let lo = !matches!(self.min, Some(m) if x < m);
        let hi = !matches!(self.max, Some(m) if x > m);
        let near = !matches!(self.approx, Some(a) if (x - a).abs() > self.rel_tol * a.abs());
        x.is_finite() && lo && hi && near
    }

    fn describe(&self, unit: &str) -> String {
        let mut parts = vec![];
        if let Some(m) = self.min {
            parts.push(format!("≥ {}{unit}", num(m)));
        }
        if let Some(m) = self.max {
            parts.push(format!("≤ {}{unit}", num(m)));
        }
        if let Some(a) = self.approx {
            parts.push(format!(
                "≈ {}{unit} (±{}%)",
                num(a),
                num(self.rel_tol * 100.0)
            ));
        }
        parts.join(" and ")
    }
}

pub fn num(x: f64) -> String {
    if x == 0.0 || (1e-3..1e4).contains(&x.abs()) {
        let s = format!("{x:.6}");
        let s = s.trim_end_matches('0').trim_end_matches('.');
        s.to_string()
    } else {
        format!("{x:.4e}")
    }
}

/// The outcome of one expectation.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Verdict {
    /// e.g. `position_settle (edge 3→2)`.
    pub expectation: String,
    pub expected: String,
    pub actual: String,
    pub status: Status,
    pub source: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    Pass,
    Fail,
    /// The measurement or the reference is not available (it does not hold).
    NotAvailable,
}

/// Resolve an expectation; `Err((field, value, reason))` relative to the entry.
pub fn resolve(
    model: &Model,
    spec: &ExpectSpec,
    source: &str,
) -> Result<Expectation, (String, String, String)> {
    use ExpectKind::*;
    let err = |f: &str, v: String, r: &str| (f.to_string(), v, r.to_string());
    let per_edge = matches!(
        spec.kind,
        RotationSettle
            | PositionSettle
            | FinalRotationError
            | FinalPositionError
            | UnmeasuredSteps
            | FitFallbacks
    );
    let bounded = per_edge || matches!(spec.kind, L2Norm | FinalErrorNorm | MinDistance);
    let name = spec.kind.as_str();
    let given = |o: bool, f: &str| -> Result<(), (String, String, String)> {
        if o {
            Err(err(
                f,
                "(given)".into(),
                &format!("a `{name}` expectation takes no `{f}`"),
            ))
        } else {
            Ok(())
        }
    };
    if !per_edge {
        given(spec.edge.is_some(), "edge")?;
    }
    if !bounded {
        given(spec.min.is_some(), "min")?;
        given(spec.max.is_some(), "max")?;
        given(spec.approx.is_some(), "approx")?;
        given(spec.rel_tol.is_some(), "rel_tol")?;
    }
    given(spec.kind != L2Gain && spec.kappa.is_some(), "kappa")?;
    given(
        !matches!(spec.kind, Aborted | Diverged) && spec.value.is_some(),
        "value",
    )?;
    given(
        spec.kind != FinalStateSha256 && spec.sha256.is_some(),
        "sha256",
    )?;
    if matches!(spec.kind, PositionSettle | FinalPositionError) && model.law.is_attitude() {
        return Err(err(
            "kind",
            name.into(),
            "the attitude law has no position error (pose laws only)",
        ));
    }
    let edge = match spec.edge {
        Some(e) => Some(
            super::events::edge_index(model, e)
                .map_err(|r| err("edge", format!("[{}, {}]", e[0], e[1]), &r))?,
        ),
        None => None,
    };
    let mut bound = Bound {
        min: spec.min,
        max: spec.max,
        approx: spec.approx,
        rel_tol: spec.rel_tol.unwrap_or(0.01),
    };
    if bounded {
        for (f, v) in [
            ("min", spec.min),
            ("max", spec.max),
            ("approx", spec.approx),
            ("rel_tol", spec.rel_tol),
        ] {
            if let Some(v) = v.filter(|v| !v.is_finite()) {
                return Err(err(f, v.to_string(), "must be a finite number"));
            }
        }
        if spec.min.is_none() && spec.max.is_none() && spec.approx.is_none() {
            return Err(err(
                "max",
                "(missing)".into(),
                &format!("a `{name}` expectation needs `min`, `max` or `approx`"),
            ));
        }
        if spec.approx.is_some() && (spec.min.is_some() || spec.max.is_some()) {
            return Err(err(
                "approx",
                num(spec.approx.unwrap_or_default()),
                "give `approx` (with `rel_tol`) or `min`/`max`, not both",
            ));
        }
        if spec.rel_tol.is_some() && spec.approx.is_none() {
            return Err(err(
                "rel_tol",
                num(bound.rel_tol),
                "`rel_tol` needs `approx`",
            ));
        }
        if bound.rel_tol < 0.0 {
            return Err(err("rel_tol", num(bound.rel_tol), "must be ≥ 0"));
        }
        if let (Some(a), Some(b)) = (spec.min, spec.max) {
            if a > b {
                return Err(err("min", num(a), &format!("is above max = {}", num(b))));
            }
        }
    } else {
        bound = Bound::default();
    }
    if let Some(k) = spec.kappa {
        if !(k.is_finite() && k > 0.0) {
            return Err(err("kappa", k.to_string(), "must be a positive number"));
        }
    }
    let sha256 = match (spec.kind, &spec.sha256) {
        (FinalStateSha256, Some(s)) => {
            if s.len() != 64 || !s.chars().all(|c| c.is_ascii_hexdigit()) {
                return Err(err("sha256", s.clone(), "must be 64 hex digits"));
            }
            s.to_ascii_lowercase()
        }
        (FinalStateSha256, None) => {
            return Err(err(
                "sha256",
                "(missing)".into(),
                "a `final_state_sha256` expectation needs `sha256`",
            ))
        }
        _ => String::new(),
    };
    // Without a `kappa`, the gains tool certifies one for this very scenario
    // (docs/gains.md); a network it cannot certify leaves κ unavailable.
    let (kappa, kappa_source) = match (spec.kind, spec.kappa) {
        (L2Gain, None) => match visync_core::gains::Network::from_model(model) {
            Ok(net) => (
                visync_core::gains::analyse(&net, GAINS_EPSILON).kappa,
                format!("certified by `visync gains`, ε = {GAINS_EPSILON}"),
            ),
            Err(e) => (None, format!("`visync gains` cannot analyse it: {}", e.0)),
        },
        (L2Dissipation, _) => (None, String::new()),
        (_, k) => (k, "given".into()),
    };
    // The dissipation inequality needs κ and U(0) of one certificate, so κ
    // cannot be given: both come from `visync gains` and the initial state.
    let (storage, kappa_source) = match spec.kind {
        L2Dissipation => match dissipation_bounds(model) {
            Ok(b) => (
                b,
                format!("certified by `visync gains`, ε = {GAINS_EPSILON}"),
            ),
            Err(e) => (vec![], format!("`visync gains` cannot analyse it: {e}")),
        },
        _ => (vec![], kappa_source),
    };
    Ok(Expectation {
        kind: spec.kind,
        edge,
        bound,
        kappa,
        kappa_source,
        value: spec.value.unwrap_or(spec.kind == Diverged),
        sha256,
        storage,
        source: source.to_string(),
    })
}

/// The `(κ, U(0))` pairs of the certificates found for the scenario (its
/// initial poses and observer start give U(0)); none found is an error.
fn dissipation_bounds(model: &Model) -> Result<Vec<visync_core::gains::StorageBound>, String> {
    use visync_core::gains;
    let net = gains::Network::from_model(model).map_err(|e| e.0)?;
    let analysis = gains::analyse(&net, GAINS_EPSILON);
    let u0 = gains::initial_storage(model, &net).map_err(|e| e.0)?;
    let b = gains::storage_bounds(&analysis, &u0);
    if b.is_empty() {
        return Err("no certificate for these gains".into());
    }
    Ok(b)
}

/// Per-edge value of a per-edge expectation, and its unit.
fn edge_value(kind: ExpectKind, s: &Summary, e: usize) -> f64 {
    let ed = &s.edges[e];
    match kind {
        ExpectKind::RotationSettle => ed.rotation_settle_s,
        ExpectKind::PositionSettle => ed.position_settle_s.unwrap_or(f64::NAN),
        ExpectKind::FinalRotationError => ed.final_rotation_error_rad.to_degrees(),
        ExpectKind::FinalPositionError => ed.final_position_error_m.unwrap_or(f64::NAN),
        ExpectKind::FitFallbacks => ed.fit_fallbacks as f64,
        _ => ed.unmeasured_steps as f64,
    }
}

fn unit(kind: ExpectKind) -> &'static str {
    match kind {
        ExpectKind::RotationSettle | ExpectKind::PositionSettle => " s",
        ExpectKind::FinalRotationError => "°",
        ExpectKind::FinalPositionError | ExpectKind::MinDistance => " m",
        ExpectKind::UnmeasuredSteps | ExpectKind::FitFallbacks => " steps",
        _ => "",
    }
}

/// Evaluate against a finished case. `w_l2` is the disturbance's ‖w‖_L2.
pub fn evaluate(x: &Expectation, s: &Summary, w_l2: f64) -> Verdict {
    use ExpectKind::*;
    let u = unit(x.kind);
    let edge_name = |e: usize| format!("{}→{}", s.edges[e].observer, s.edges[e].target);
    let mut label = x.kind.as_str().to_string();
    let (expected, actual, status) = match x.kind {
        RotationSettle | PositionSettle | FinalRotationError | FinalPositionError
        | UnmeasuredSteps | FitFallbacks => {
            let edges: Vec<usize> = match x.edge {
                Some(e) => vec![e],
                None => (0..s.edges.len()).collect(),
            };
            label.push_str(&match x.edge {
                Some(e) => format!(" (edge {})", edge_name(e)),
                None => " (every edge)".to_string(),
            });
            // Report the first failing edge, else the worst (largest) value.
            let vals: Vec<(usize, f64)> = edges
                .iter()
                .map(|&e| (e, edge_value(x.kind, s, e)))
                .collect();
            let failing = vals.iter().find(|(_, v)| !x.bound.holds(*v));
            let shown = failing
                .copied()
                .or_else(|| vals.iter().copied().max_by(|a, b| a.1.total_cmp(&b.1)));
            let actual = shown.map_or("no edges".to_string(), |(e, v)| {
                format!("{}{u} (edge {})", num(v), edge_name(e))
            });
            let status = if failing.is_some() {
                Status::Fail
            } else {
                Status::Pass
            };
            (x.bound.describe(u), actual, status)
        }
        L2Norm | FinalErrorNorm | MinDistance => {
            let v = match x.kind {
                L2Norm => s.l2_error_norm,
                FinalErrorNorm => s.final_error_norm,
                _ => s.min_edge_distance_m,
            };
            (
                x.bound.describe(u),
                format!("{}{u}", num(v)),
                pass(x.bound.holds(v)),
            )
        }
        NoDivergence => (
            "no divergence".to_string(),
            s.divergence
                .clone()
                .unwrap_or_else(|| "no divergence".into()),
            pass(!s.diverged),
        ),
        Diverged => (
            format!("diverged = {}", x.value),
            match &s.divergence {
                Some(why) => format!("diverged = true ({why})"),
                None => "diverged = false".into(),
            },
            pass(s.diverged == x.value),
        ),
        Aborted => (
            format!("aborted = {}", x.value),
            match &s.aborted {
                Some(why) => format!("aborted = true ({why})"),
                None => "aborted = false".into(),
            },
            pass(s.aborted.is_some() == x.value),
        ),
        FinalStateSha256 => (
            x.sha256.clone(),
            s.final_state_sha256.clone(),
            pass(s.final_state_sha256 == x.sha256),
        ),
        L2Dissipation => {
            let actual = format!("‖x‖_L2 = {}", num(s.l2_error_norm));
            // Every pair is a valid bound: the smallest one is checked.
            let best = x
                .storage
                .iter()
                .min_by(|a, b| a.bound(w_l2).total_cmp(&b.bound(w_l2)));
            match best {
                None => (
                    "≤ √(κ²‖w‖²_L2 + U(0))".to_string(),
                    format!("{actual}; no certificate ({})", x.kappa_source),
                    Status::NotAvailable,
                ),
                Some(b) => {
                    let bound = b.bound(w_l2);
                    (
                        format!(
                            "≤ √(κ²‖w‖²_L2 + U(0)) = √({}² · {}² + {}) = {} ({})",
                            num(b.kappa),
                            num(w_l2),
                            num(b.storage),
                            num(bound),
                            x.kappa_source
                        ),
                        actual,
                        pass(s.l2_error_norm <= bound),
                    )
                }
            }
        }
        L2Gain => {
            let measured = s.l2_error_norm / w_l2;
            let actual = if w_l2 > 0.0 {
                format!(
                    "‖x‖_L2/‖w‖_L2 = {}/{} = {}",
                    num(s.l2_error_norm),
                    num(w_l2),
                    num(measured)
                )
            } else {
                "not available: the disturbance w is zero (‖w‖_L2 = 0)".into()
            };
            let src = &x.kappa_source;
            match x.kappa {
                None => (
                    "≤ certified κ".to_string(),
                    format!("{actual}; no certified κ ({src}; give `kappa` in the expectation)"),
                    Status::NotAvailable,
                ),
                Some(k) if w_l2 > 0.0 => (
                    format!("≤ κ = {} ({src})", num(k)),
                    actual,
                    pass(measured <= k),
                ),
                Some(k) => (
                    format!("≤ κ = {} ({src})", num(k)),
                    actual,
                    Status::NotAvailable,
                ),
            }
        }
    };
    Verdict {
        expectation: label,
        expected,
        actual,
        status,
        source: x.source.clone(),
    }
}

fn pass(ok: bool) -> Status {
    if ok {
        Status::Pass
    } else {
        Status::Fail
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounds_hold_inclusively_and_reject_nan() {
        let b = Bound {
            min: Some(1.0),
            max: Some(2.0),
            approx: None,
            rel_tol: 0.01,
        };
        assert!(b.holds(1.0) && b.holds(2.0) && !b.holds(2.0001) && !b.holds(f64::NAN));
        let a = Bound {
            approx: Some(0.0333),
            rel_tol: 0.05,
            ..Bound::default()
        };
        assert!(a.holds(0.0332) && !a.holds(0.04));
        assert_eq!(a.describe(" m"), "≈ 0.0333 m (±5%)");
    }
}
