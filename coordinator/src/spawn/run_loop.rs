//! The run itself: a state struct ([`RunLoop`]) whose loop takes one
//! event at a time from the session's channel and hands it to the
//! handler of its kind (`on_*`), then checks what is due: process faults,
//! agent processes that exited, a lost agent, a stalled run. Then the
//! stop, the last reports, and the run's outputs (`summary.json`,
//! `agents.json`).

use super::faults::{apply_fault, FaultContext, FaultRunner};
use super::losses::Losses;
use super::processes::Agents;
use super::session::Event;
use super::SpawnArgs;
use crate::record::{Recorder, TelemetryFeed};
use crate::secure;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::mpsc;
use visync_agents::protocol::{
    decode, encode, AgentToCoordinator as FromAgent, CoordinatorToAgent as ToAgent, Counters, Keys,
    StepTelemetry, Telemetry, TelemetryBatch,
};
use visync_core::aggregate::{Aggregator, Cause};
use visync_core::Model;
use zenoh::qos::CongestionControl;

/// How long a lost agent may take to explain itself (its `Failed` report).
const LOSS_GRACE: Duration = Duration::from_millis(300);
/// No step completed for this long: ask for the telemetry lacking
/// (`ctl/resend`), again every this long while none completes.
const ASK_AFTER: Duration = Duration::from_millis(500);

/// Everything the run loop knows: the run's fixed context, and what it
/// has received and decided so far.
pub(super) struct RunLoop<'a> {
    pub(super) args: &'a SpawnArgs,
    pub(super) model: &'a Model,
    pub(super) run_id: &'a str,
    pub(super) keys: &'a Keys,
    pub(super) session: &'a zenoh::Session,
    /// Body ids per agent process.
    pub(super) blocks: &'a [Vec<u32>],
    pub(super) agents: &'a mut Agents,
    pub(super) fault_cx: FaultContext<'a>,
    pub(super) runner: FaultRunner,
    pub(super) recorder: Recorder,
    pub(super) feed: TelemetryFeed,
    pub(super) agg: Aggregator,
    /// Each body's final counters (its `Done` report).
    pub(super) counters: BTreeMap<u32, Counters>,
    /// What the coordinator itself dropped, by key and cause.
    pub(super) dropped: Counters,
    pub(super) last_telemetry: Instant,
    /// No telemetry for this long aborts the run.
    pub(super) stall: Duration,
    /// The last step completed or `ctl/resend` put, whichever came last.
    pub(super) last_ask: Instant,
    /// The step of the first `ctl/resend`: the copies of a folded step from
    /// then on are re-sent ones (`duplicate`, not `stale_step`).
    pub(super) resent_from: Option<u64>,
    pub(super) aborted: Option<String>,
    /// What the run lost (tokens, processes): the run aborts after
    /// [`LOSS_GRACE`] unless a `Failed` report explains it first, or after
    /// `--timeout` if only tokens went and they do not come back.
    pub(super) lost: Losses,
    /// The router, when the coordinator saw it go (asked at the first
    /// loss: a router restarted meanwhile would hide that it went).
    pub(super) router_gone: Option<String>,
    pub(super) last_child_check: Instant,
    /// Set by Ctrl-C ([`crate::cancel`]).
    pub(super) interrupted: Arc<AtomicBool>,
}

/// What `visync spawn` reports of the run when it is over.
pub(super) struct Outcome {
    pub(super) aborted: Option<String>,
    pub(super) steps: u64,
    pub(super) steps_per_second: f64,
    pub(super) ping_rtt_median_us: Option<f64>,
}

#[derive(serde::Serialize)]
struct AgentsReport {
    run_id: String,
    processes: Vec<Vec<u32>>,
    steps_per_second: f64,
    run_wall_time_s: f64,
    ping_round_trips: usize,
    ping_rtt_median_us: Option<f64>,
    ping_rtt_mean_us: Option<f64>,
    counters: BTreeMap<u32, Counters>,
    rejected_telemetry: u64,
    /// Messages the coordinator dropped (undecodable, out-of-step,
    /// duplicate, on the wrong key), by key and cause.
    coordinator: Counters,
    /// Plain TCP, no authentication, no access control (`--insecure`).
    insecure: bool,
    /// Bodies whose agent process exited or whose liveliness token went
    /// during the run (empty unless the run aborted for it).
    lost_bodies: Vec<u32>,
    /// Times every lost liveliness token came back and the run went on.
    links_recovered: u32,
}

/// The bodies of the process a per-process key (`.../<p>`) names; `None`
/// for a process index beyond the layout (agents started by hand).
fn hosted_by<'b>(blocks: &'b [Vec<u32>], key: &str) -> Option<&'b Vec<u32>> {
    Keys::last(key)
        .parse::<usize>()
        .ok()
        .and_then(|p| blocks.get(p))
}

impl RunLoop<'_> {
    /// Until the last step is complete or the run aborts.
    pub(super) async fn run(
        &mut self,
        rx: &mut mpsc::UnboundedReceiver<Event>,
    ) -> anyhow::Result<()> {
        while !self.agg.is_finished() {
            match tokio::time::timeout(Duration::from_millis(100), rx.recv()).await {
                Ok(Some(ev)) => self.on_event(ev).await?,
                Ok(None) => self.aborted = Some("event channel closed".into()),
                Err(_) => {}
            }
            self.on_interrupt();
            self.on_due_faults().await;
            self.check_children();
            self.on_lost_grace_over().await;
            self.check_stall();
            self.ask_for_lacking().await;
            if self.aborted.is_some() {
                break;
            }
        }
        Ok(())
    }

    /// No message aborts the run: what cannot be used is dropped and
    /// counted by key and cause (design.md §9).
    async fn on_event(&mut self, ev: Event) -> anyhow::Result<()> {
        match ev {
            Event::Telemetry(key, b) => self.on_telemetry(&key, &b)?,
            Event::TelemetryBatch(key, b) => self.on_telemetry_batch(&key, &b)?,
            Event::Alive(who, false) => self.on_token_lost(who).await,
            Event::Alive(who, true) => self.on_token_back(who),
            Event::Report(key, b) => self.on_report(&key, &b),
            Event::Done(key, b) => self.on_done(&key, &b),
            Event::Pong(_) => {}
        }
        Ok(())
    }

    /// One body's telemetry of several steps (`telemetry/<i>`): the key
    /// names the sender, so a record of another body is dropped.
    fn on_telemetry(&mut self, key: &str, b: &[u8]) -> anyhow::Result<()> {
        let body = Keys::last(key).parse::<u32>().ok();
        self.take_batch(key, b, |t| Some(t.body) == body)
    }

    /// One body's record of step k, from either key: folded in if the
    /// aggregator takes it, else dropped and counted by cause.
    fn accept_telemetry(&mut self, k: u64, t: Telemetry) -> anyhow::Result<()> {
        match self.agg.check(k, &t) {
            Ok(()) => {
                self.last_telemetry = Instant::now();
                self.runner.on_telemetry(t.body, k);
                self.take_telemetry(k, t)
            }
            // Asked for: a copy of a step folded since (the original was
            // late, not lost) is a duplicate, as the copies of a pending one.
            Err(Cause::StaleStep) if self.resent_from.is_some_and(|f| k >= f) => {
                self.dropped.count(Cause::Duplicate);
                Ok(())
            }
            Err(cause) => {
                self.dropped.count(cause);
                Ok(())
            }
        }
    }

    /// One process's telemetry of several steps (`telemetry/batch/<p>`):
    /// process p's batch carries only p's bodies.
    fn on_telemetry_batch(&mut self, key: &str, b: &[u8]) -> anyhow::Result<()> {
        let hosted = hosted_by(self.blocks, key);
        self.take_batch(key, b, |t| hosted.is_none_or(|h| h.contains(&t.body)))
    }

    /// A telemetry message (format 6: several steps): each record is
    /// judged on its own, so a bad one (another body's, a step twice, ...)
    /// is counted by cause and never costs the genuine ones around it.
    fn take_batch(
        &mut self,
        key: &str,
        b: &[u8],
        allowed: impl Fn(&Telemetry) -> bool,
    ) -> anyhow::Result<()> {
        let before = self.dropped.causes();
        match decode::<TelemetryBatch>(b, self.run_id) {
            Ok((_, batch)) => {
                for StepTelemetry { step, bodies } in batch {
                    for t in bodies {
                        if allowed(&t) {
                            self.accept_telemetry(step, t)?;
                        } else {
                            self.dropped.unexpected_key += 1;
                        }
                    }
                }
            }
            Err(_) => self.dropped.malformed += 1,
        }
        self.dropped.attribute(self.keys.relative(key), before);
        Ok(())
    }

    /// A liveliness token vanished: expected for a process killed to be
    /// restarted, else a loss that starts [`LOSS_GRACE`] (every loss in
    /// the grace is named together).
    async fn on_token_lost(&mut self, who: String) {
        if who.parse().is_ok_and(|b| self.runner.on_token_lost(b)) {
            return;
        }
        if who == "coordinator" {
            return;
        }
        if let Ok(b) = who.parse() {
            self.lost.token_lost(b);
        }
        // Asked now, not at the end of the grace: a router restarted
        // meanwhile would hide that it went.
        if self.router_gone.is_none() {
            self.router_gone = secure::router_lost(self.session, self.args.router.as_deref()).await;
        }
    }

    /// A liveliness token came back: when every lost one is back (the
    /// router restarted, a link reset), the run goes on; the bodies
    /// re-send what was in flight.
    fn on_token_back(&mut self, who: String) {
        if !self.lost.any() {
            return;
        }
        if let Ok(b) = who.parse() {
            self.lost.token_back(b);
        }
        if !self.lost.any() {
            self.router_gone = None;
            eprintln!(
                "visync spawn: every lost liveliness token is back after step {}; the run goes on",
                self.agg
                    .last_step()
                    .map_or("none".into(), |k| k.to_string())
            );
        }
    }

    /// A body's report (`ctl/report/<i>`).
    fn on_report(&mut self, key: &str, b: &[u8]) {
        let before = self.dropped.causes();
        // A report names its body in its key (`ctl/report/<i>`,
        // which only i's process may put in a secure run); pongs
        // come on `ctl/pong/<p>`, before the run.
        let of_key = |body: &u32| Keys::last(key) == body.to_string();
        match decode::<FromAgent>(b, self.run_id) {
            Ok((_, FromAgent::Failed { body, reason })) if of_key(&body) => {
                self.aborted = Some(format!("body {body} failed: {reason}"));
            }
            Ok((k, FromAgent::Halted { body, plant })) if of_key(&body) => {
                self.runner.on_halted(body, k, plant)
            }
            Ok(_) => self.dropped.unexpected_key += 1,
            Err(_) => self.dropped.malformed += 1,
        }
        self.dropped.attribute(self.keys.relative(key), before);
    }

    /// Process p's finished bodies (`ctl/done/<p>`): a body p does not
    /// host is counted, not taken.
    fn on_done(&mut self, key: &str, b: &[u8]) {
        let before = self.dropped.causes();
        let hosted = hosted_by(self.blocks, key);
        match decode::<FromAgent>(b, self.run_id) {
            Ok((_, FromAgent::Done { bodies })) => {
                for d in bodies {
                    if hosted.is_none_or(|h| h.contains(&d.body)) {
                        self.counters.insert(d.body, d.counters);
                    } else {
                        self.dropped.unexpected_key += 1;
                    }
                }
            }
            Ok(_) => self.dropped.unexpected_key += 1,
            Err(_) => self.dropped.malformed += 1,
        }
        self.dropped.attribute(self.keys.relative(key), before);
    }

    /// Ctrl-C: the run stops, its outputs are still written.
    fn on_interrupt(&mut self) {
        if self.aborted.is_none() && self.interrupted.load(Ordering::Relaxed) {
            self.aborted = Some("interrupted".into());
        }
    }

    /// Carry out the process faults due now.
    async fn on_due_faults(&mut self) {
        if self.aborted.is_some() {
            return;
        }
        for due in self.runner.poll(Instant::now()) {
            if let Err(e) = apply_fault(
                due,
                self.agents,
                &self.runner,
                self.session,
                self.keys,
                &self.fault_cx,
            )
            .await
            {
                self.aborted = Some(format!("process fault: {e:#}"));
            }
        }
    }

    /// An agent process that exited during the run is lost (checked every 100 ms).
    fn check_children(&mut self) {
        if self.aborted.is_none() && self.last_child_check.elapsed() > Duration::from_millis(100) {
            self.last_child_check = Instant::now();
            if let Some((ids, st)) = self.agents.exited() {
                self.lost.process_exited(ids, st);
            }
        }
    }

    /// A failing agent reports why before it goes: prefer that report
    /// to the bare loss when it arrives within LOSS_GRACE; what went in
    /// that time is named together. Tokens that went without a process
    /// exiting get `--timeout` to come back (broken links reconnect).
    async fn on_lost_grace_over(&mut self) {
        if self.aborted.is_none()
            && self
                .lost
                .due(LOSS_GRACE, Duration::from_secs_f64(self.args.timeout))
        {
            let step = self
                .agg
                .last_step()
                .map_or("none".into(), |k| k.to_string());
            if self.router_gone.is_none() {
                self.router_gone =
                    secure::router_lost(self.session, self.args.router.as_deref()).await;
            }
            self.aborted = Some(match &self.router_gone {
                Some(why) => format!("{why} after step {step}"),
                None => self.lost.describe(self.blocks, &step),
            });
        }
    }

    /// No telemetry for `stall`: the run is stuck.
    fn check_stall(&mut self) {
        if self.aborted.is_none() && self.last_telemetry.elapsed() > self.stall {
            self.aborted = Some(format!(
                "no telemetry for {:.0} s; step {} still lacks bodies {:?}",
                self.stall.as_secs_f64(),
                self.agg.last_step().map_or(0, |k| k + 1),
                self.agg.waiting_for()
            ));
        }
    }

    /// No step completed for [`ASK_AFTER`] (nor asked since), no token
    /// lost: a broken link may have swallowed records the bodies will never
    /// send again (the run does not wait for the coordinator). Ask every
    /// body lacking a pending step to re-send what it kept of the steps we
    /// lack of it (a few ranges and the steps after the newest we hold:
    /// `ctl/resend`, docs/protocol.md "Telemetry").
    async fn ask_for_lacking(&mut self) {
        if self.lost.any() {
            // The first ask comes ASK_AFTER after the tokens are back: a
            // body's own session may see its route to us only after its
            // process's session saw our token (an ask answered before that
            // is lost, and the next one re-sends the same steps again).
            self.last_ask = Instant::now();
            return;
        }
        if self.aborted.is_some() || self.agg.is_finished() || self.last_ask.elapsed() < ASK_AFTER {
            return;
        }
        self.last_ask = Instant::now();
        let step = self.agg.last_step().map_or(0, |k| k + 1);
        self.resent_from.get_or_insert(step);
        let ask = ToAgent::Resend {
            bodies: self.agg.lacking(),
        };
        let _ = self
            .session
            .put(self.keys.ctl("resend"), encode(self.run_id, step, &ask))
            .congestion_control(CongestionControl::Block)
            .await;
    }

    /// Fold one body's telemetry of step k into the summary; record the steps
    /// it completes.
    fn take_telemetry(&mut self, k: u64, t: Telemetry) -> anyhow::Result<()> {
        let done = self.agg.push(k, t);
        let n = done.len();
        if n > 0 {
            self.last_ask = Instant::now();
        }
        let (model, recorder) = (self.model, &mut self.recorder);
        for (m, rec) in done.into_iter().enumerate() {
            // Only the last step a push completes can have finished the run.
            let last = m + 1 == n && self.agg.is_finished();
            let keep =
                rec.step.is_multiple_of(self.args.record_every) || rec.step == model.steps || last;
            self.feed
                .push(model, rec, last, keep, |s| recorder.record(s))?;
        }
        Ok(())
    }

    /// Stop the agents, collect their last reports, and write the run's
    /// outputs into `out`: `run.mcap` closed, `summary.json`, `agents.json`.
    pub(super) async fn finish(
        mut self,
        rx: &mut mpsc::UnboundedReceiver<Event>,
        out: &Path,
        wall_time_s: impl Fn() -> f64,
        run_wall: f64,
        mut rtts: Vec<f64>,
    ) -> anyhow::Result<Outcome> {
        let reason = self.aborted.clone().unwrap_or_default();
        let _ = self
            .session
            .put(
                self.keys.ctl("stop"),
                encode(self.run_id, 0, &ToAgent::Stop { reason }),
            )
            .congestion_control(CongestionControl::Block)
            .await;
        // Collect the last reports while the agents wind down.
        let t_reports = Instant::now();
        while self.aborted.is_none()
            && self.counters.len() < self.model.bodies.len()
            && t_reports.elapsed().as_secs() < 2
        {
            if let Ok(Some(Event::Done(key, b))) =
                tokio::time::timeout(Duration::from_millis(50), rx.recv()).await
            {
                self.on_done(&key, &b);
            }
        }
        self.recorder.finish()?;
        let summary = self.agg.summary(wall_time_s(), self.aborted.clone());
        std::fs::write(
            out.join("summary.json"),
            serde_json::to_string_pretty(&summary)?,
        )?;
        let steps = self.agg.last_step().map_or(0, |k| k + 1);
        let report = AgentsReport {
            run_id: self.run_id.to_string(),
            processes: self.blocks.to_vec(),
            steps_per_second: steps as f64 / run_wall,
            run_wall_time_s: run_wall,
            ping_round_trips: rtts.len(),
            ping_rtt_median_us: median(&mut rtts),
            ping_rtt_mean_us: (!rtts.is_empty())
                .then(|| rtts.iter().sum::<f64>() / rtts.len() as f64),
            counters: self.counters,
            rejected_telemetry: self.agg.rejected,
            coordinator: self.dropped,
            insecure: self.args.insecure,
            lost_bodies: self.lost.bodies(),
            links_recovered: self.lost.recovered,
        };
        std::fs::write(
            out.join("agents.json"),
            serde_json::to_string_pretty(&report)?,
        )?;
        Ok(Outcome {
            aborted: self.aborted,
            steps,
            steps_per_second: report.steps_per_second,
            ping_rtt_median_us: report.ping_rtt_median_us,
        })
    }
}

fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}
