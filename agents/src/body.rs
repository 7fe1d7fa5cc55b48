//! One body of a distributed run as a pure state machine: no network, no
//! clock. The async task of its group ([`crate::group`]) feeds it the
//! messages it receives and publishes the [`Output`]s it returns; events
//! act on it as `Simulation::apply` acts on the simulator.
//!
//! Body j holds its plant (the truth) and its controller (measurements
//! only). Step k of design.md §5, seen from j:
//! 1. j publishes its true pose `g_wj(k)` to the bodies j sees; for every
//!    observer i of j, on receipt of `g_wi(k)`, j renders itself into i's
//!    camera (`capture`, same noise key as `visync run`) and publishes the frame;
//! 2. once j holds its own step-k frames, its controller updates from them;
//! 3. (and 4.) j advances its observers and its plant, and goes on with k+1.
//!
//! A body never waits for anything but the inputs of its own step, so the
//! network runs in lockstep without a global barrier; an observer can be
//! at most one step ahead of a target, so the messages of step k+1 are
//! held and every other step is rejected and counted (with process faults:
//! of my next step up, see `next_live`).
//!
//! Process faults (docs/protocol.md): every body knows the down intervals
//! `[from, until)` of every body in advance (`Action::Down` in `ctl/start`).
//! A frame into or out of a down body is invalid without being sent, so
//! nobody waits for a down body. A body halts by itself at the start of its
//! own down interval: it publishes nothing of that step, only the telemetry
//! of its down steps (its plant coasting with zero input, its edges
//! unmeasured: the twin of `Simulation::set_body_down`), and waits to
//! `rejoin` at `until` (a resumed process) or to be killed (a restarted
//! process starts from [`BodyState::restore`], cold).

use crate::protocol::{Action, Counters, EdgeTelemetry, PlantState, Telemetry};
use std::sync::Arc;
use visync_core::events::Action as RunAction;
use visync_core::features::Frame;
use visync_core::law::{Controller, EdgeSignals};
use visync_core::plant::Plant;
use visync_core::se3::{Pose, Vec6};
use visync_core::sim::{
    build_controller, build_plant, capture, initial_estimates, restart_estimates, SimError,
};
use visync_core::Model;

/// What a body sends.
#[derive(Debug, Clone, PartialEq)]
pub enum Output {
    /// `world/<me>`: my true pose at `step`, for the bodies I see.
    World { step: u64, pose: Pose },
    /// `camera/<observer>/<me>`: my image in `observer`'s camera.
    Camera {
        observer: u32,
        step: u64,
        frame: Frame,
    },
    /// `telemetry/<me>`.
    Telemetry { step: u64, telemetry: Telemetry },
}

/// Where a body stands after consuming what it could.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// Waiting for inputs of the current step.
    Waiting,
    /// Every input of the current step is here: `complete_step` may run.
    Ready,
    /// Step K (the final x(K) evaluation) is done.
    Done,
    /// Halted at the start of a down interval or a crash: nothing to do
    /// until [`BodyState::rejoin`] (or the process is killed).
    Halted,
}

/// A scheduled event for this body (already filtered and resolved).
#[derive(Debug, Clone, PartialEq)]
struct Pending {
    step: u64,
    action: Action,
}

pub struct BodyState {
    /// Shared by the bodies of a process (copied on write by a noise event).
    model: Arc<Model>,
    i: usize,
    plant: Plant,
    controller: Option<Controller>,
    k: u64,
    /// My id, and those of `observers` and `targets`: kept here, since a
    /// body model is large and reading an id from it costs a cache miss
    /// per message (the 1 000-body tree: BENCHMARKS.md, session 8).
    id: u32,
    /// Bodies that see me: (edge index, observer index), edge order.
    observers: Vec<(usize, usize)>,
    observer_ids: Vec<u32>,
    /// Bodies I see: (edge index, target index), my edge order.
    targets: Vec<(usize, usize)>,
    target_ids: Vec<u32>,
    /// World poses of my observers, for steps k and k+1.
    world: [Vec<Option<Pose>>; 2],
    /// Which observers I have rendered myself for at step k.
    rendered: Vec<bool>,
    /// My own frames, for steps k and k+1.
    frames: [Vec<Option<Frame>>; 2],
    /// Dropped edges (global edge indices, sorted): frames sent invalid.
    /// A list, not a flag per edge of the scenario: it is empty but for
    /// `edge_dropped` events, and a body of a large network stays small.
    dropped: Vec<usize>,
    velocity_override: Option<Vec6>,
    events: Vec<Pending>,
    /// Down intervals `[from, until)` of bodies (body index, from, until),
    /// from `Down` events (none without process faults).
    outages: Vec<(usize, u64, u64)>,
    /// Unannounced crash: halt at this step (nobody else is told).
    crash_at: Option<u64>,
    /// Halted (see [`Status::Halted`]); `halted_at` is the step it halted at.
    halted: bool,
    halted_at: u64,
    /// A restarted process: build the controller cold at the next update.
    cold: bool,
    pub counters: Counters,
    started: bool,
    done: bool,
}

/// An agent's body holds the run inputs it uses (`Simulation::apply`'s
/// twin, [`RunAction::apply_to`]): process faults reach it as `Down`
/// intervals in advance and an estimate error is a test input of the
/// in-process simulator (`schedule` refuses both).
impl visync_core::events::EventTarget for BodyState {
    fn leader_velocity(&mut self, v: Option<Vec6>) {
        self.velocity_override = v;
    }
    fn edge_dropped(&mut self, e: usize, dropped: bool) {
        if e < self.model.edges.len() {
            match (self.dropped.binary_search(&e), dropped) {
                (Err(at), true) => self.dropped.insert(at, e),
                (Ok(at), false) => {
                    self.dropped.remove(at);
                }
                _ => {}
            }
        }
    }
    fn pixel_std(&mut self, std: f64) {
        Arc::make_mut(&mut self.model).noise.pixel_std = std;
    }
    fn body_down(&mut self, _body: u32, _down: bool, _cold: bool) {}
    fn displace_estimate(&mut self, _e: usize, _offset: &Pose) {}
}

impl BodyState {
    /// Body with 0-based index `i` of `model`.
    pub fn new(model: impl Into<Arc<Model>>, i: usize) -> Self {
        let model: Arc<Model> = model.into();
        let observers: Vec<(usize, usize)> = model
            .observers_of(i)
            .map(|(e, ed)| (e, ed.observer))
            .collect();
        let targets: Vec<(usize, usize)> =
            model.edges_of(i).map(|(e, ed)| (e, ed.target)).collect();
        let no = observers.len();
        let nt = targets.len();
        let id_of = |&(_, b): &(usize, usize)| model.bodies[b].id;
        let observer_ids = observers.iter().map(id_of).collect();
        let target_ids = targets.iter().map(id_of).collect();
        BodyState {
            plant: build_plant(&model, i),
            controller: None,
            dropped: vec![],
            k: 0,
            world: [vec![None; no], vec![None; no]],
            rendered: vec![false; no],
            frames: [vec![None; nt], vec![None; nt]],
            id: model.bodies[i].id,
            observers,
            observer_ids,
            targets,
            target_ids,
            velocity_override: None,
            events: vec![],
            outages: vec![],
            crash_at: None,
            halted: false,
            halted_at: 0,
            cold: false,
            counters: Counters::default(),
            started: false,
            done: false,
            model,
            i,
        }
    }

    pub fn id(&self) -> u32 {
        self.id
    }

    pub fn step(&self) -> u64 {
        self.k
    }

    pub fn is_done(&self) -> bool {
        self.done
    }

    /// Ids of the bodies that see me (they send me their world pose).
    pub fn observer_ids(&self) -> Vec<u32> {
        self.observer_ids.clone()
    }

    /// Ids of the bodies I see (they send me my frames).
    pub fn target_ids(&self) -> Vec<u32> {
        self.target_ids.clone()
    }

    /// Schedule an event; `Err` if its step has passed or it names unknown bodies.
    pub fn schedule(&mut self, step: u64, action: Action) -> Result<(), String> {
        if step < self.k || (step == self.k && self.started) {
            return Err(format!(
                "event for step {step} arrived at body {} at step {}",
                self.id(),
                self.k
            ));
        }
        if let Action::Event(a) = &action {
            match a {
                RunAction::EdgeDropped { edge, .. } if *edge >= self.model.edges.len() => {
                    return Err(format!(
                        "no edge {edge}: the scenario has {} edges",
                        self.model.edges.len()
                    ));
                }
                RunAction::EdgeDropped { .. }
                | RunAction::LeaderVelocity(_)
                | RunAction::PixelStd(_) => {}
                // Process faults arrive as `Down` intervals; moving an
                // estimate is a test of the in-process simulator.
                RunAction::KillAgent { .. }
                | RunAction::RestartAgent { .. }
                | RunAction::PauseAgent { .. }
                | RunAction::ResumeAgent { .. }
                | RunAction::EstimateError { .. } => {
                    return Err(format!("`{}` is not an agent event", a.name()));
                }
            }
        }
        if let Action::Down { bodies, until } = &action {
            // Bookkeeping known in advance, not an action at a step.
            if step == 0 || *until <= step {
                return Err(format!(
                    "down interval [{step}, {until}): needs 1 ≤ step < until"
                ));
            }
            for id in bodies {
                let b = self
                    .model
                    .body_index(*id)
                    .ok_or_else(|| format!("down interval of unknown body {id}"))?;
                self.outages.push((b, step, *until));
            }
            return Ok(());
        }
        self.events.push(Pending { step, action });
        self.events.sort_by_key(|e| e.step);
        Ok(())
    }

    /// Step 0: apply the step-0 events and publish the initial pose.
    pub fn start(&mut self, out: &mut Vec<Output>) {
        self.started = true;
        self.begin_step(out);
    }

    /// Halt at `step` without a down interval: an unannounced crash (the
    /// process is killed there; the others are not told and wait for it).
    pub fn crash_at(&mut self, step: u64) {
        self.crash_at = Some(step);
    }

    /// A restarted process: this body goes on at `step` with its plant in
    /// `plant` and a cold controller (observers re-initialised from the
    /// frames of `step`, `restart_estimates`). Call after `schedule`-ing
    /// the run's events; the ones before `step` act at once.
    pub fn restore(&mut self, step: u64, plant: &PlantState, out: &mut Vec<Output>) {
        self.plant = plant.apply(&self.plant);
        self.k = step;
        self.cold = true;
        self.started = true;
        self.begin_step(out);
    }

    /// A halted (paused) body goes on at the step its down interval ends.
    pub fn rejoin(&mut self, out: &mut Vec<Output>) {
        if self.halted && self.crash_at != Some(self.k) {
            self.halted = false;
            self.open_step(out);
        }
    }

    /// The step this body halted at (valid while halted).
    pub fn halted_at(&self) -> u64 {
        self.halted_at
    }

    /// The oldest step whose outputs may still have to be re-sent: the
    /// current one, or the one it halted at (its outputs of the step before
    /// must reach the others even while it is halted).
    pub fn resend_floor(&self) -> u64 {
        if self.halted {
            self.halted_at
        } else {
            self.k
        }
    }

    /// The state of my plant (reported when halting).
    pub fn plant_state(&self) -> PlantState {
        PlantState::of(&self.plant)
    }

    /// Whether body `b` (index) is down at step `s`.
    fn is_down(&self, b: usize, s: u64) -> bool {
        self.outages
            .iter()
            .any(|&(x, f, u)| x == b && f <= s && s < u)
    }

    fn begin_step(&mut self, out: &mut Vec<Output>) {
        loop {
            self.apply_events();
            let me = self.i;
            let Some(&(_, from, until)) = self
                .outages
                .iter()
                .find(|&&(x, f, u)| x == me && f <= self.k && self.k < u)
            else {
                break;
            };
            if !self.halted {
                self.halted = true;
                self.halted_at = from.max(self.k);
            }
            self.coast(until, out);
        }
        if self.crash_at == Some(self.k) {
            self.halted = true;
            self.halted_at = self.k;
        }
        if !self.halted {
            self.open_step(out);
        }
    }

    /// My down steps up to `until`: the telemetry of a motionless body
    /// (zero command, zero signals, unmeasured, estimates as held) and its
    /// plant advanced with zero input, as `Simulation::set_body_down` does.
    fn coast(&mut self, until: u64, out: &mut Vec<Output>) {
        let h = self.model.h;
        let estimates = match &self.controller {
            Some(c) => c.estimates().to_vec(),
            None => restart_estimates(&self.model, self.i, &[]),
        };
        let none = vec![EdgeSignals::default(); estimates.len()];
        while self.k < until {
            let telemetry = self.telemetry(&estimates, &none, &Vec6::zeros());
            out.push(Output::Telemetry {
                step: self.k,
                telemetry,
            });
            self.plant.advance(&Vec6::zeros(), h);
            self.k += 1;
        }
        // No slot rotation: slot 0 already holds the messages of `until`
        // (see `next_live`).
    }

    /// Telemetry of the current step.
    fn telemetry(&self, estimates: &[Pose], signals: &[EdgeSignals], command: &Vec6) -> Telemetry {
        let edges = self
            .target_ids
            .iter()
            .zip(estimates.iter().zip(signals))
            .map(|(&tg, (est, sig))| EdgeTelemetry::new(tg, est, sig))
            .collect();
        Telemetry::new(self.id, self.plant.pose(), command, edges)
    }

    /// Slots of step k+1 become those of step k.
    fn next_slots(&mut self) {
        let [w0, w1] = &mut self.world;
        std::mem::swap(w0, w1);
        w1.iter_mut().for_each(|w| *w = None);
        let [f0, f1] = &mut self.frames;
        std::mem::swap(f0, f1);
        f1.iter_mut().for_each(|f| *f = None);
        self.rendered.iter_mut().for_each(|r| *r = false);
    }

    /// Step k begins: a down observer needs no image of me, a down target's
    /// image is invalid (design.md §5: coast); my pose goes to the targets up.
    fn open_step(&mut self, out: &mut Vec<Output>) {
        let k = self.k;
        for p in 0..self.observers.len() {
            if self.is_down(self.observers[p].1, k) {
                self.rendered[p] = true;
            }
        }
        for p in 0..self.targets.len() {
            if self.is_down(self.targets[p].1, k) {
                self.frames[0][p] = Some(Frame::Invalid);
            }
        }
        if self.targets.iter().any(|&(_, t)| !self.is_down(t, k)) {
            out.push(Output::World {
                step: k,
                pose: *self.plant.pose(),
            });
        }
    }

    fn apply_events(&mut self) {
        while self.events.first().is_some_and(|e| e.step <= self.k) {
            let ev = self.events.remove(0);
            // `schedule` let only the actions this body holds in.
            let Action::Event(a) = ev.action else {
                continue; // `Down`: bookkeeping, see `schedule`
            };
            a.apply_to(self);
        }
    }

    /// Steps a sender keeps and re-sends while it waits: its current one
    /// and the one before (group.rs prunes what it sent by this).
    pub const RESENT_STEPS: u64 = 2;

    /// The step after `k` at which I am up: `k + 1`, or the end of my down
    /// interval starting at `k + 1` (the others run through my down steps
    /// without me, so their messages for my rejoin step can come early).
    fn next_live(&self, k: u64) -> u64 {
        let mut s = k + 1;
        let me = self.i;
        while let Some(&(_, _, u)) = self
            .outages
            .iter()
            .find(|&&(x, f, u)| x == me && f <= s && s < u)
        {
            s = u;
        }
        s
    }

    fn slot(&mut self, step: u64) -> Option<usize> {
        if step == self.k && !self.done {
            Some(0)
        } else if step == self.next_live(self.k) && !self.done {
            Some(1)
        } else if self.is_down(self.i, step) {
            // For one of my down steps (e.g. re-sent): expected, not an error.
            None
        } else {
            if !(step < self.k || self.done) {
                self.counters.future_step += 1;
            } else if step + Self::RESENT_STEPS >= self.k {
                // A sender re-publishes its last two steps: a late copy of
                // a message already used is a duplicate, not a stale one
                // (design.md §9: genuine messages are never blamed).
                self.counters.duplicates += 1;
            } else {
                self.counters.stale_step += 1;
            }
            None
        }
    }

    /// `world/<from>` of `step` arrived.
    pub fn on_world(&mut self, from: u32, step: u64, pose: Pose) {
        let Some(p) = self.observer_ids.iter().position(|&o| o == from) else {
            self.counters.unexpected_key += 1;
            return;
        };
        let Some(s) = self.slot(step) else { return };
        if self.world[s][p].is_some() {
            self.counters.duplicates += 1;
        } else {
            self.world[s][p] = Some(pose);
        }
    }

    /// `camera/<observer>/<target>` of `step` arrived.
    pub fn on_camera(&mut self, observer: u32, target: u32, step: u64, frame: Frame) {
        let me = self.id();
        let pos = self.target_ids.iter().position(|&t| t == target);
        let Some(p) = pos.filter(|_| observer == me) else {
            self.counters.unexpected_key += 1;
            return;
        };
        let Some(s) = self.slot(step) else { return };
        if self.frames[s][p].is_some() {
            self.counters.duplicates += 1;
        } else {
            self.frames[s][p] = Some(frame);
        }
    }

    /// Render myself for every observer whose pose arrived; report whether
    /// the step can complete.
    pub fn pump(&mut self, out: &mut Vec<Output>) -> Status {
        if self.done {
            return Status::Done;
        }
        if self.halted {
            return Status::Halted;
        }
        for (p, &(e, _)) in self.observers.iter().enumerate() {
            if self.rendered[p] {
                continue;
            }
            if let Some(g_wi) = &self.world[0][p] {
                let frame = if self.dropped.binary_search(&e).is_ok() {
                    Frame::Invalid
                } else {
                    capture(&self.model, e, g_wi, self.plant.pose(), self.k)
                };
                out.push(Output::Camera {
                    observer: self.observer_ids[p],
                    step: self.k,
                    frame,
                });
                self.rendered[p] = true;
            }
        }
        if self.rendered.iter().all(|&r| r) && self.frames[0].iter().all(Option::is_some) {
            Status::Ready
        } else {
            Status::Waiting
        }
    }

    /// design.md §5 steps 2–4 for this body (call when `pump` said `Ready`).
    pub fn complete_step(&mut self, out: &mut Vec<Output>) -> Result<(), SimError> {
        let frames: Vec<Frame> = self.frames[0]
            .iter()
            .map(|f| f.unwrap_or(Frame::Invalid))
            .collect();
        if self.controller.is_none() {
            let est = if std::mem::take(&mut self.cold) {
                restart_estimates(&self.model, self.i, &frames)
            } else {
                // Step-0 poses of every body: what the scenario states a
                // priori (the `truth` observer start of the core uses them).
                let initial: Vec<Pose> = self.model.bodies.iter().map(|b| b.initial).collect();
                initial_estimates(&self.model, self.i, &initial, &frames)?
            };
            self.controller = Some(build_controller(&self.model, self.i, est));
        }
        let c = self.controller.as_mut().expect("built above");
        c.set_velocity_override(self.velocity_override);
        // Dynamic plants: the body's own velocity is a proprioceptive measurement.
        if let Some(v) = self.plant.velocity() {
            c.measure_own_velocity(v);
        }
        let t = self.model.time(self.k);
        c.update(t, &frames);
        let telemetry = self.telemetry_now();
        out.push(Output::Telemetry {
            step: self.k,
            telemetry,
        });
        if self.k == self.model.steps {
            self.done = true;
            return Ok(());
        }
        let h = self.model.h;
        let c = self.controller.as_mut().expect("built above");
        c.advance_observers(h);
        self.plant.advance(&c.command(), h);
        self.k += 1;
        self.next_slots();
        self.begin_step(out);
        Ok(())
    }

    /// Telemetry of the controller's current signals.
    fn telemetry_now(&self) -> Telemetry {
        let c = self.controller.as_ref().expect("built before");
        self.telemetry(c.estimates(), c.signals(), &c.command())
    }

    /// The inputs of the current step still missing, as keys.
    pub fn missing(&self, run: &str) -> Vec<String> {
        let mut m = vec![];
        for (p, &(_, o)) in self.observers.iter().enumerate() {
            if self.world[0][p].is_none() {
                m.push(format!(
                    "visync/{run}/world/{} (step {})",
                    self.model.bodies[o].id, self.k
                ));
            }
        }
        for (p, &(_, t)) in self.targets.iter().enumerate() {
            if self.frames[0][p].is_none() {
                m.push(format!(
                    "visync/{run}/camera/{}/{} (step {})",
                    self.id(),
                    self.model.bodies[t].id,
                    self.k
                ));
            }
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use visync_core::Simulation;

    const MODEL: &str = include_str!("../../models/ch4_pose.toml");

    /// Deliver every output to its receivers until all bodies are done:
    /// the protocol without a network, in an adversarial order (bodies in
    /// reverse, messages delivered last-in first-out).
    fn run_local(model: &Model, steps: u64) -> Vec<BodyState> {
        run_local_faults(model, steps, &[]).0
    }

    /// A process fault of the local protocol: body index, `[from, until)`,
    /// cold (killed and restarted from its plant state) or warm (paused).
    type Fault = (usize, u64, u64, bool);

    /// [`run_local`] with process faults; also returns the aggregated summary.
    fn run_local_faults(
        model: &Model,
        steps: u64,
        faults: &[Fault],
    ) -> (Vec<BodyState>, visync_core::Summary) {
        let mut m = model.clone();
        m.steps = steps;
        let events: Vec<(u64, Action)> = faults
            .iter()
            .map(|&(b, from, until, _)| {
                let bodies = vec![m.bodies[b].id];
                (from, Action::Down { bodies, until })
            })
            .collect();
        let mut bodies: Vec<BodyState> = (0..m.bodies.len())
            .map(|i| BodyState::new(m.clone(), i))
            .collect();
        let mut agg = visync_core::aggregate::Aggregator::new(m.clone(), "agents");
        let mut queue: Vec<(usize, Output)> = vec![];
        let mut sent: Vec<(usize, Output)> = vec![];
        for (i, b) in bodies.iter_mut().enumerate() {
            for (k, a) in &events {
                b.schedule(*k, a.clone()).unwrap();
            }
            let mut out = vec![];
            b.start(&mut out);
            queue.extend(out.into_iter().map(|o| (i, o)));
        }
        let mut guard = 0;
        while !bodies.iter().all(|b| b.is_done()) {
            guard += 1;
            assert!(
                guard < 1_000_000,
                "protocol deadlock: {:?}",
                bodies
                    .iter()
                    .map(|b| (b.id(), b.step(), b.halted, b.missing("r")))
                    .collect::<Vec<_>>()
            );
            // A halted body rejoins once every other body that is up has
            // completed the step before its rejoin step (the coordinator's rule).
            for &(b, from, until, cold) in faults {
                let halted = bodies[b].halted && bodies[b].halted_at() == from;
                let others_ready = bodies
                    .iter()
                    .enumerate()
                    .all(|(j, o)| j == b || o.halted || o.is_done() || o.step() >= until);
                if halted && others_ready {
                    let mut out = vec![];
                    if cold {
                        let plant = bodies[b].plant_state();
                        let mut fresh = BodyState::new(m.clone(), b);
                        for (k, a) in &events {
                            fresh.schedule(*k, a.clone()).unwrap();
                        }
                        fresh.restore(until, &plant, &mut out);
                        // What the others sent it before it was up again
                        // (the agents' re-send on stall does this).
                        let me = fresh.id();
                        for (from, msg) in &sent {
                            let id = bodies[*from].id();
                            match msg {
                                Output::World { step, pose }
                                    if *step >= until && fresh.observer_ids().contains(&id) =>
                                {
                                    fresh.on_world(id, *step, *pose);
                                }
                                Output::Camera {
                                    observer,
                                    step,
                                    frame,
                                } if *observer == me && *step >= until => {
                                    fresh.on_camera(me, id, *step, *frame);
                                }
                                _ => {}
                            }
                        }
                        bodies[b] = fresh;
                    } else {
                        bodies[b].rejoin(&mut out);
                    }
                    queue.extend(out.into_iter().map(|o| (b, o)));
                }
            }
            if let Some((from, msg)) = queue.pop() {
                let id = bodies[from].id();
                if !matches!(msg, Output::Telemetry { .. }) {
                    sent.push((from, msg.clone()));
                }
                match msg {
                    Output::World { step, pose } => {
                        for b in bodies.iter_mut().rev() {
                            if b.observer_ids().contains(&id) {
                                b.on_world(id, step, pose);
                            }
                        }
                    }
                    Output::Camera {
                        observer,
                        step,
                        frame,
                    } => {
                        let b = bodies.iter_mut().find(|b| b.id() == observer).unwrap();
                        b.on_camera(observer, id, step, frame);
                    }
                    Output::Telemetry { step, telemetry } => {
                        agg.push(step, telemetry);
                    }
                }
            }
            for (i, b) in bodies.iter_mut().enumerate().rev() {
                let mut out = vec![];
                while b.pump(&mut out) == Status::Ready {
                    b.complete_step(&mut out).unwrap();
                }
                queue.extend(out.into_iter().map(|o| (i, o)));
            }
        }
        // Deliver the last telemetry.
        for (_, msg) in queue {
            if let Output::Telemetry { step, telemetry } = msg {
                agg.push(step, telemetry);
            }
        }
        (bodies, agg.summary(0.0, None))
    }

    fn simulate_faults(model: &Model, steps: u64, faults: &[Fault]) -> Simulation {
        let mut m = model.clone();
        m.steps = steps;
        let mut sim = Simulation::new(m).unwrap();
        while !sim.is_done() {
            let k = sim.step_index();
            for &(b, from, until, cold) in faults {
                if k == from {
                    sim.set_body_down(b, true, false);
                }
                if k == until {
                    sim.set_body_down(b, false, cold);
                }
            }
            sim.step().unwrap();
        }
        sim
    }

    #[test]
    fn local_protocol_with_process_faults_is_bit_identical_to_the_simulation() {
        let model = Model::from_toml(MODEL, "ch4_pose.toml").unwrap();
        let steps = 300;
        // Body 3 killed over [50, 90), body 2 paused over [60, 120), body 1
        // (the leader) killed over [200, 201).
        let faults = [(2, 50, 90, true), (1, 60, 120, false), (0, 200, 201, true)];
        let (bodies, summary) = run_local_faults(&model, steps, &faults);
        let sim = simulate_faults(&model, steps, &faults);
        for (b, g) in bodies.iter().zip(sim.poses()) {
            assert_eq!(b.plant.pose().to_array(), g.to_array());
        }
        for (b, c) in bodies.iter().zip(sim.controllers()) {
            assert_eq!(b.controller.as_ref().unwrap().estimates(), c.estimates());
        }
        let want = visync_core::Summary::of(&sim, "agents", 0.0);
        assert_eq!(summary.final_state_sha256, want.final_state_sha256);
        assert_eq!(
            summary.l2_error_norm.to_bits(),
            want.l2_error_norm.to_bits()
        );
        let unmeasured: Vec<u64> = summary.edges.iter().map(|e| e.unmeasured_steps).collect();
        // Edges 2→1, 3→2, 4→2, 5→3: 2 down 60 steps, 3 down 40 (overlapping
        // 60..90 on edge 3→2: 70 in all), 1 down 1 step.
        assert_eq!(unmeasured, [60 + 1, 70, 60, 40]);
        let want_unmeasured: Vec<u64> = want.edges.iter().map(|e| e.unmeasured_steps).collect();
        assert_eq!(unmeasured, want_unmeasured);
        // Without the faults the run ends elsewhere.
        assert_ne!(
            run_local_faults(&model, steps, &[]).1.final_state_sha256,
            summary.final_state_sha256
        );
        assert!(
            bodies.iter().all(|b| b.counters == Counters::default()),
            "{:?}",
            bodies
                .iter()
                .map(|b| b.counters.clone())
                .collect::<Vec<_>>()
        );
    }

    #[test]
    fn local_protocol_is_bit_identical_to_the_simulation() {
        let model = Model::from_toml(MODEL, "ch4_pose.toml").unwrap();
        let steps = 300;
        let bodies = run_local(&model, steps);
        let mut m = model.clone();
        m.steps = steps;
        let mut sim = Simulation::new(m).unwrap();
        sim.run().unwrap();
        for (b, g) in bodies.iter().zip(sim.poses()) {
            assert_eq!(b.plant.pose().to_array(), g.to_array());
        }
        for (b, c) in bodies.iter().zip(sim.controllers()) {
            assert_eq!(b.controller.as_ref().unwrap().estimates(), c.estimates());
        }
        assert!(bodies.iter().all(|b| b.counters == Counters::default()));
    }

    #[test]
    fn unexpected_keys_and_steps_are_counted() {
        let model = Model::from_toml(MODEL, "ch4_pose.toml").unwrap();
        // Body 2 (index 1) sees body 1 and is seen by bodies 3 and 4.
        let mut b = BodyState::new(model, 1);
        b.on_camera(2, 5, 0, Frame::Invalid); // 2 does not see 5
        b.on_camera(3, 1, 0, Frame::Invalid); // not my camera
        b.on_world(5, 0, Pose::identity()); // 5 does not see 2
        assert_eq!(b.counters.unexpected_key, 3);
        b.on_camera(2, 1, 7, Frame::Invalid);
        assert_eq!(b.counters.future_step, 1);
        b.on_world(3, 0, Pose::identity());
        b.on_world(3, 0, Pose::identity());
        assert_eq!(b.counters.duplicates, 1);
        let missing = b.missing("r");
        assert_eq!(
            missing,
            vec!["visync/r/world/4 (step 0)", "visync/r/camera/2/1 (step 0)"]
        );
    }
}
