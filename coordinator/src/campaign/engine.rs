//! Runs the cases with bounded parallelism (`--jobs` worker threads pulling
//! from one queue), evaluates their expectations and the comparisons.

use super::backend;
use super::events::disturbance_l2;
use super::expect::{self, num, Status, Verdict};
use super::plan::{Case, Compare, Plan};
use super::spec::{CompareMetric, CompareOp};
use serde::Serialize;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;
use visync_core::Summary;

#[derive(Debug, Clone, Serialize)]
pub struct CaseResult {
    pub name: String,
    pub group: String,
    pub backend: String,
    pub dir: String,
    pub params: Vec<(String, String)>,
    pub summary: Option<Summary>,
    /// The case could not run to the end (backend missing, I/O, interrupted).
    pub error: Option<String>,
    /// ‖w‖_L2 of the leader's disturbance (the L2 gain's denominator).
    pub disturbance_l2: f64,
    pub verdicts: Vec<Verdict>,
}

impl CaseResult {
    pub fn passed(&self) -> bool {
        self.error.is_none() && self.verdicts.iter().all(|v| v.status == Status::Pass)
    }
}

pub fn run_all(plan: &Plan, out: &Path, jobs: usize, stop: &AtomicBool) -> Vec<CaseResult> {
    let n = plan.cases.len();
    let bar = crate::run::progress_bar(
        n as u64,
        true,
        "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} cases {msg}",
    );
    if !bar.is_hidden() {
        bar.enable_steady_tick(std::time::Duration::from_millis(200));
    }
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<CaseResult>>> = Mutex::new(vec![None; n]);
    std::thread::scope(|scope| {
        for _ in 0..jobs.clamp(1, n.max(1)) {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                if i >= n {
                    break;
                }
                let case = &plan.cases[i];
                bar.set_message(case.name.clone());
                let r = run_case(case, out, stop);
                bar.inc(1);
                if !r.passed() {
                    bar.println(format!("FAIL {}", case.name));
                }
                results.lock().expect("no worker panics")[i] = Some(r);
            });
        }
    });
    bar.finish_and_clear();
    results
        .into_inner()
        .expect("no worker panics")
        .into_iter()
        .map(|r| r.expect("every case ran"))
        .collect()
}

fn run_case(case: &Case, out: &Path, stop: &AtomicBool) -> CaseResult {
    let w = disturbance_l2(&case.model, &case.events);
    let mut r = CaseResult {
        name: case.name.clone(),
        group: case.group.clone(),
        backend: case.backend.as_str().to_string(),
        dir: case.dir.display().to_string(),
        params: case
            .params
            .iter()
            .map(|p| (p.path.clone(), p.value.to_string()))
            .collect(),
        summary: None,
        error: None,
        disturbance_l2: w,
        verdicts: vec![],
    };
    if stop.load(Ordering::Relaxed) {
        r.error = Some("not run: the campaign was interrupted".into());
        return r;
    }
    let result = backend::backend(case.backend)
        .map_err(anyhow::Error::msg)
        .and_then(|b| b.run(case, &out.join(&case.dir), stop));
    match result {
        Ok(s) => {
            if let Some(why) = s.aborted.as_ref().filter(|_| stop.load(Ordering::Relaxed)) {
                r.error = Some(format!("interrupted: {why}"));
            }
            r.verdicts = case
                .expects
                .iter()
                .map(|x| expect::evaluate(x, &s, w))
                .collect();
            r.summary = Some(s);
        }
        Err(e) => r.error = Some(format!("{e:#}")),
    }
    r
}

/// A metric of a summary for comparisons: a number, or the fingerprint.
pub fn metric(s: &Summary, m: CompareMetric) -> Result<f64, String> {
    let max = |f: &dyn Fn(&visync_core::summary::EdgeSummary) -> Option<f64>| {
        s.edges
            .iter()
            .filter_map(f)
            .fold(f64::NEG_INFINITY, f64::max)
    };
    Ok(match m {
        CompareMetric::L2ErrorNorm => s.l2_error_norm,
        CompareMetric::FinalErrorNorm => s.final_error_norm,
        CompareMetric::MinEdgeDistanceM => s.min_edge_distance_m,
        CompareMetric::MaxRotationSettleS => max(&|e| Some(e.rotation_settle_s)),
        CompareMetric::MaxPositionSettleS => max(&|e| e.position_settle_s),
        CompareMetric::MaxFinalRotationErrorDeg => {
            max(&|e| Some(e.final_rotation_error_rad.to_degrees()))
        }
        CompareMetric::MaxFinalPositionErrorM => max(&|e| e.final_position_error_m),
        CompareMetric::FinalStateSha256 => return Err(s.final_state_sha256.clone()),
    })
}

#[derive(Debug, Clone, Serialize)]
pub struct CompareResult {
    pub name: String,
    pub verdict: Verdict,
}

pub fn compare(plan: &Plan, results: &[CaseResult], c: &Compare) -> CompareResult {
    let l = &plan.cases[c.left].name;
    let r = &plan.cases[c.right].name;
    let expected = format!("{l}.{m} {} {r}.{m}", c.op.as_str(), m = c.metric.as_str());
    let (actual, status) = match (&results[c.left].summary, &results[c.right].summary) {
        (Some(a), Some(b)) => match (metric(a, c.metric), metric(b, c.metric)) {
            (Ok(x), Ok(y)) => {
                let ok = match c.op {
                    CompareOp::Lt => x < y,
                    CompareOp::Le => x <= y,
                    CompareOp::Eq => x == y,
                    CompareOp::Ne => x != y,
                    CompareOp::Ge => x >= y,
                    CompareOp::Gt => x > y,
                };
                (
                    format!("{} vs {}", num(x), num(y)),
                    if ok { Status::Pass } else { Status::Fail },
                )
            }
            (Err(x), Err(y)) => {
                let ok = (x == y) == (c.op == CompareOp::Eq);
                (
                    format!("{x} vs {y}"),
                    if ok { Status::Pass } else { Status::Fail },
                )
            }
            _ => ("incomparable".into(), Status::Fail),
        },
        _ => (
            "not available: a compared case did not run".into(),
            Status::NotAvailable,
        ),
    };
    CompareResult {
        name: c.name.clone(),
        verdict: Verdict {
            expectation: format!("compare {}", c.metric.as_str()),
            expected,
            actual,
            status,
            source: "compare".into(),
        },
    }
}
