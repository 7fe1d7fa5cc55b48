//! What the co-simulation masters (`fmu_master`, `ssp_master`) share once
//! they have one step's telemetry: fold it into the core's `Aggregator`
//! (the same metrics and fingerprint as `visync run`), record it with
//! `visync run`'s convention, and at the end write `summary.json`, close
//! `run.mcap` and draw the figures.

use super::plan::Case;
use crate::plots::{self, Series};
use crate::record::{RecordOptions, Recorder, TelemetryFeed};
use anyhow::{bail, Context};
use std::path::Path;
use std::time::Instant;
use visync_agents::protocol::Telemetry;
use visync_core::aggregate::Aggregator;
use visync_core::Summary;

pub(super) struct Fold {
    recorder: Recorder,
    series: Series,
    stride: u64,
    agg: Aggregator,
    feed: TelemetryFeed,
    t0: Instant,
}

impl Fold {
    /// Start recording `case` into `out` for the front `front` (the run's
    /// wall time counts from here: the export and unzip are not the run).
    pub fn new(case: &Case, out: &Path, front: &'static str) -> anyhow::Result<Self> {
        let model = &case.model;
        Ok(Fold {
            recorder: Recorder::create(&out.join("run.mcap"), model, &RecordOptions::default())?,
            series: Series::new(model),
            stride: crate::run::sample_stride(model.steps, case.samples),
            agg: Aggregator::new(model.clone(), front),
            feed: TelemetryFeed::default(),
            t0: Instant::now(),
        })
    }

    /// Fold step `k`'s telemetry of every body; `true` when the run is over
    /// (its end, or a divergence at `k`).
    pub fn push(&mut self, case: &Case, k: u64, telemetry: Vec<Telemetry>) -> anyhow::Result<bool> {
        let model = &case.model;
        let mut done = vec![];
        for t in telemetry {
            done.extend(self.agg.push(k, t));
        }
        let Ok([rec]) = <[_; 1]>::try_from(done) else {
            bail!("step {k}: the FMU outputs did not complete one step record");
        };
        let last = self.agg.is_finished();
        let keep = k.is_multiple_of(self.stride) || k == model.steps || last;
        let (series, recorder) = (&mut self.series, &mut self.recorder);
        self.feed.push(model, rec, last, keep, |snap| {
            series.push(snap);
            recorder.record(snap)
        })?;
        Ok(last)
    }

    /// Close the run: `summary.json` is written even when `result` failed
    /// (its error becomes `aborted`), then the error, then the figures.
    pub fn finish(
        self,
        case: &Case,
        out: &Path,
        mut aborted: Option<String>,
        result: anyhow::Result<()>,
    ) -> anyhow::Result<Summary> {
        let finished = self.recorder.finish();
        if let Err(e) = &result {
            aborted = Some(format!("{e:#}"));
        }
        let summary = self.agg.summary(self.t0.elapsed().as_secs_f64(), aborted);
        let path = out.join("summary.json");
        std::fs::write(&path, serde_json::to_string_pretty(&summary)?)
            .with_context(|| format!("cannot write {}", path.display()))?;
        result?;
        finished.context("closing run.mcap")?;
        if case.figures {
            if let Err(e) = plots::write_all(out, &case.model, &self.series) {
                eprintln!("warning: figures not written: {e:#}");
            }
        }
        Ok(summary)
    }
}

/// The `aborted` reason of a run stopped by Ctrl-C before step `k`.
pub(super) fn interrupted(case: &Case, k: u64) -> String {
    format!("interrupted at step {k} (t = {:.3} s)", case.model.time(k))
}
