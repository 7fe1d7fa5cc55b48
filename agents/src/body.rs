//! One body of a distributed run as a pure state machine: no network, no
//! clock. The async task in [`crate::agent`] feeds it the messages it
//! receives and publishes what it emits.
//!
//! Body j holds its plant (the truth) and its controller (measurements
//! only). Step k of SPEC §5, seen from j:
//! 1. j publishes its true pose `g_wj(k)` to the bodies j sees; for every
//!    observer i of j, on receipt of `g_wi(k)`, j renders itself into i's
//!    camera (`capture`, same noise key as `visync run`) and publishes the frame;
//! 2. once j holds its own step-k frames, its controller updates from them;
//! 3. (and 4.) j advances its observers and its plant, and goes on with k+1.
//!
//! A body never waits for anything but the inputs of its own step, so the
//! network runs in lockstep without a global barrier; an observer can be
//! at most one step ahead of a target, so the messages of step k+1 are
//! held and every other step is rejected and counted.

use crate::protocol::{command_to_wire, pose_to_wire, Action, Counters, EdgeTelemetry, Telemetry};
use std::sync::Arc;
use visync_core::features::Frame;
use visync_core::law::Controller;
use visync_core::plant::Plant;
use visync_core::se3::{Pose, Vec6};
use visync_core::sim::{build_controller, build_plant, capture, initial_estimates, SimError};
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
    /// Bodies that see me: (edge index, observer index), edge order.
    observers: Vec<(usize, usize)>,
    /// Bodies I see: (edge index, target index), my edge order.
    targets: Vec<(usize, usize)>,
    /// World poses of my observers, for steps k and k+1.
    world: [Vec<Option<Pose>>; 2],
    /// Which observers I have rendered myself for at step k.
    rendered: Vec<bool>,
    /// My own frames, for steps k and k+1.
    frames: [Vec<Option<Frame>>; 2],
    /// Dropped edges (global edge index): frames sent invalid.
    dropped: Vec<bool>,
    velocity_override: Option<Vec6>,
    events: Vec<Pending>,
    pub counters: Counters,
    started: bool,
    done: bool,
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
        BodyState {
            plant: build_plant(&model, i),
            controller: None,
            dropped: vec![false; model.edges.len()],
            k: 0,
            world: [vec![None; no], vec![None; no]],
            rendered: vec![false; no],
            frames: [vec![None; nt], vec![None; nt]],
            observers,
            targets,
            velocity_override: None,
            events: vec![],
            counters: Counters::default(),
            started: false,
            done: false,
            model,
            i,
        }
    }

    pub fn id(&self) -> u32 {
        self.model.bodies[self.i].id
    }

    pub fn step(&self) -> u64 {
        self.k
    }

    pub fn is_done(&self) -> bool {
        self.done
    }

    /// Ids of the bodies that see me (they send me their world pose).
    pub fn observer_ids(&self) -> Vec<u32> {
        self.observers
            .iter()
            .map(|&(_, o)| self.model.bodies[o].id)
            .collect()
    }

    /// Ids of the bodies I see (they send me my frames).
    pub fn target_ids(&self) -> Vec<u32> {
        self.targets
            .iter()
            .map(|&(_, t)| self.model.bodies[t].id)
            .collect()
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
        if let Action::EdgeDropped {
            observer, target, ..
        } = &action
        {
            if self.edge_index(*observer, *target).is_none() {
                return Err(format!(
                    "no edge: body {observer} does not see body {target}"
                ));
            }
        }
        self.events.push(Pending { step, action });
        self.events.sort_by_key(|e| e.step);
        Ok(())
    }

    fn edge_index(&self, observer: u32, target: u32) -> Option<usize> {
        let index = |id: u32| self.model.bodies.iter().position(|b| b.id == id);
        let (o, t) = (index(observer)?, index(target)?);
        self.model
            .edges
            .iter()
            .position(|e| e.observer == o && e.target == t)
    }

    /// Step 0: apply the step-0 events and publish the initial pose.
    pub fn start(&mut self, out: &mut Vec<Output>) {
        self.started = true;
        self.begin_step(out);
    }

    fn begin_step(&mut self, out: &mut Vec<Output>) {
        while self.events.first().is_some_and(|e| e.step <= self.k) {
            let ev = self.events.remove(0);
            match ev.action {
                Action::LeaderVelocity(v) => {
                    self.velocity_override = v.map(|a| Vec6::from_column_slice(&a))
                }
                Action::EdgeDropped {
                    observer,
                    target,
                    dropped,
                } => {
                    if let Some(e) = self.edge_index(observer, target) {
                        self.dropped[e] = dropped;
                    }
                }
                Action::PixelStd(s) => Arc::make_mut(&mut self.model).noise.pixel_std = s.max(0.0),
            }
        }
        if !self.targets.is_empty() {
            out.push(Output::World {
                step: self.k,
                pose: *self.plant.pose(),
            });
        }
    }

    fn slot(&mut self, step: u64) -> Option<usize> {
        if step == self.k && !self.done {
            Some(0)
        } else if step == self.k + 1 && !self.done {
            Some(1)
        } else {
            if step < self.k || self.done {
                self.counters.stale_step += 1;
            } else {
                self.counters.future_step += 1;
            }
            None
        }
    }

    /// `world/<from>` of `step` arrived.
    pub fn on_world(&mut self, from: u32, step: u64, pose: Pose) {
        let Some(p) = self
            .observers
            .iter()
            .position(|&(_, o)| self.model.bodies[o].id == from)
        else {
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
        let pos = self
            .targets
            .iter()
            .position(|&(_, t)| self.model.bodies[t].id == target);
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
        for (p, &(e, o)) in self.observers.iter().enumerate() {
            if self.rendered[p] {
                continue;
            }
            if let Some(g_wi) = &self.world[0][p] {
                let frame = if self.dropped[e] {
                    Frame::Invalid
                } else {
                    capture(&self.model, e, g_wi, self.plant.pose(), self.k)
                };
                out.push(Output::Camera {
                    observer: self.model.bodies[o].id,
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

    /// SPEC §5 steps 2–4 for this body (call when `pump` said `Ready`).
    pub fn complete_step(&mut self, out: &mut Vec<Output>) -> Result<(), SimError> {
        let frames: Vec<Frame> = self.frames[0]
            .iter()
            .map(|f| f.unwrap_or(Frame::Invalid))
            .collect();
        if self.controller.is_none() {
            // Step-0 poses of every body: what the scenario states a priori
            // (the `truth` observer start of the core uses them).
            let initial: Vec<Pose> = self.model.bodies.iter().map(|b| b.initial).collect();
            let est = initial_estimates(&self.model, self.i, &initial, &frames)?;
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
        let edges = self
            .targets
            .iter()
            .zip(c.estimates().iter().zip(c.signals()))
            .map(|(&(_, tg), (est, sig))| EdgeTelemetry::new(self.model.bodies[tg].id, est, sig))
            .collect();
        out.push(Output::Telemetry {
            step: self.k,
            telemetry: Telemetry {
                body: self.model.bodies[self.i].id,
                time: t,
                pose: pose_to_wire(self.plant.pose()),
                command: command_to_wire(&c.command()),
                edges,
            },
        });
        if self.k == self.model.steps {
            self.done = true;
            return Ok(());
        }
        let h = self.model.h;
        c.advance_observers(h);
        self.plant.advance(&c.command(), h);
        self.k += 1;
        let [w0, w1] = &mut self.world;
        std::mem::swap(w0, w1);
        w1.iter_mut().for_each(|w| *w = None);
        let [f0, f1] = &mut self.frames;
        std::mem::swap(f0, f1);
        f1.iter_mut().for_each(|f| *f = None);
        self.rendered.iter_mut().for_each(|r| *r = false);
        self.begin_step(out);
        Ok(())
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
        let mut m = model.clone();
        m.steps = steps;
        let mut bodies: Vec<BodyState> = (0..m.bodies.len())
            .map(|i| BodyState::new(m.clone(), i))
            .collect();
        let mut queue: Vec<(usize, Output)> = vec![];
        for (i, b) in bodies.iter_mut().enumerate() {
            let mut out = vec![];
            b.start(&mut out);
            queue.extend(out.into_iter().map(|o| (i, o)));
        }
        let mut guard = 0;
        while !bodies.iter().all(|b| b.is_done()) {
            guard += 1;
            assert!(guard < 1_000_000, "protocol deadlock");
            if let Some((from, msg)) = queue.pop() {
                let id = bodies[from].id();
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
                    Output::Telemetry { .. } => {}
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
        bodies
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
