//! Timed events: the one model of what can happen to a run while it goes
//! (design.md §5). The event script of `visync spawn --events` (JSON), the
//! `action` of a campaign event and the agents' wire messages are serde views
//! of [`Event`]; the simulator applies one with [`crate::Simulation::apply`].
//!
//! An event at step k acts before step k runs: the frames captured at k, the
//! leader's input at k and the noise added at k all see it. Bodies are named
//! by their scenario ids, edges by their index into `model.edges`.

use crate::se3::{Pose, Vec3, Vec6};
use crate::Model;
use serde::{Deserialize, Serialize};

/// What an event does. The serde shape is the event script's: externally
/// tagged, snake case, e.g. `{"edge_dropped": {"edge": 2, "dropped": true}}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Action {
    /// `Some(v)`: the leader moves with `v = [v; ω]`; `None`: its scenario profile again.
    LeaderVelocity(Option<[f64; 6]>),
    /// Frames of edge `edge` invalid (the observer coasts) or valid again.
    EdgeDropped {
        edge: usize,
        dropped: bool,
    },
    /// New pixel noise standard deviation.
    PixelStd(f64),
    /// Process faults on the agent process hosting body `body`: kill it /
    /// restart it (cold) / pause it / resume it (warm). The simulator takes
    /// the body down or up (`Simulation::set_body_down`); a front end that
    /// knows the process layout applies it to every body of the process.
    KillAgent {
        body: u32,
    },
    RestartAgent {
        body: u32,
    },
    PauseAgent {
        body: u32,
    },
    ResumeAgent {
        body: u32,
    },
    /// The estimate `ḡ` of edge `edge` becomes `ḡ · (e^{r̂}, p)` with
    /// `offset = [p; r]` (m, rotation vector in rad): an initial estimation
    /// error (`visync roa`). A test input of the in-process simulator only.
    EstimateError {
        edge: usize,
        offset: [f64; 6],
    },
}

/// An action scheduled for a step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Event {
    pub step: u64,
    pub action: Action,
}

/// What a process fault does to the process of its body.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultOp {
    Kill,
    Restart,
    Pause,
    Resume,
}

impl FaultOp {
    /// The event's name in campaign files and event scripts.
    pub fn name(self) -> &'static str {
        match self {
            FaultOp::Kill => "kill_agent",
            FaultOp::Restart => "restart_agent",
            FaultOp::Pause => "pause_agent",
            FaultOp::Resume => "resume_agent",
        }
    }

    /// The fault on the process hosting body `body` (id).
    pub fn on(self, body: u32) -> Action {
        match self {
            FaultOp::Kill => Action::KillAgent { body },
            FaultOp::Restart => Action::RestartAgent { body },
            FaultOp::Pause => Action::PauseAgent { body },
            FaultOp::Resume => Action::ResumeAgent { body },
        }
    }

    /// `(down, cold)` of `Simulation::set_body_down`: kill and pause take the
    /// body down, restart brings it up cold, resume warm.
    pub fn down_cold(self) -> (bool, bool) {
        match self {
            FaultOp::Kill | FaultOp::Pause => (true, false),
            FaultOp::Restart => (false, true),
            FaultOp::Resume => (false, false),
        }
    }
}

/// Why an action does not fit a model: the field (`edge_dropped.edge`),
/// the value given and the reason.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ActionError {
    pub field: String,
    pub value: String,
    pub reason: String,
}

impl std::fmt::Display for ActionError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} = {}: {}", self.field, self.value, self.reason)
    }
}

/// What an action changes, as a front holds it for the bodies it runs (the
/// simulator: every body; an agent: its own). [`Action::apply_to`] gives
/// every action its meaning once; a front implements these on its storage
/// and ignores what it does not hold.
pub trait EventTarget {
    /// The leader moves with `v` (`None`: its scenario profile again).
    fn leader_velocity(&mut self, v: Option<Vec6>);
    /// Frames of edge `e` (index into `model.edges`) invalid or valid again.
    fn edge_dropped(&mut self, e: usize, dropped: bool);
    /// New pixel noise standard deviation (≥ 0).
    fn pixel_std(&mut self, std: f64);
    /// The process of body `body` (id) down or up again, `cold`: without memory.
    fn body_down(&mut self, body: u32, down: bool, cold: bool);
    /// `ḡ ← ḡ · offset` on edge `e`.
    fn displace_estimate(&mut self, e: usize, offset: &Pose);
}

impl Action {
    /// Apply the action (design.md §5): the one place it gets its meaning.
    pub fn apply_to(&self, target: &mut impl EventTarget) {
        match self {
            Action::LeaderVelocity(v) => {
                target.leader_velocity(v.map(|a| Vec6::from_column_slice(&a)))
            }
            Action::EdgeDropped { edge, dropped } => target.edge_dropped(*edge, *dropped),
            Action::PixelStd(s) => target.pixel_std(s.max(0.0)),
            Action::EstimateError { edge, offset } => {
                target.displace_estimate(*edge, &Action::offset_pose(offset))
            }
            Action::KillAgent { body }
            | Action::RestartAgent { body }
            | Action::PauseAgent { body }
            | Action::ResumeAgent { body } => {
                if let Some((_, op)) = self.fault() {
                    let (down, cold) = op.down_cold();
                    target.body_down(*body, down, cold);
                }
            }
        }
    }

    /// The action's name in event scripts (its serde tag).
    pub fn name(&self) -> &'static str {
        match self {
            Action::LeaderVelocity(_) => "leader_velocity",
            Action::EdgeDropped { .. } => "edge_dropped",
            Action::PixelStd(_) => "pixel_std",
            Action::EstimateError { .. } => "estimate_error",
            Action::KillAgent { .. } => FaultOp::Kill.name(),
            Action::RestartAgent { .. } => FaultOp::Restart.name(),
            Action::PauseAgent { .. } => FaultOp::Pause.name(),
            Action::ResumeAgent { .. } => FaultOp::Resume.name(),
        }
    }

    /// The process fault of this action: (body id, op).
    pub fn fault(&self) -> Option<(u32, FaultOp)> {
        match *self {
            Action::KillAgent { body } => Some((body, FaultOp::Kill)),
            Action::RestartAgent { body } => Some((body, FaultOp::Restart)),
            Action::PauseAgent { body } => Some((body, FaultOp::Pause)),
            Action::ResumeAgent { body } => Some((body, FaultOp::Resume)),
            _ => None,
        }
    }

    /// Check the action against a validated model: finite numbers within
    /// the scenario bounds, known edges and bodies.
    pub fn check(&self, model: &Model) -> Result<(), ActionError> {
        use crate::scenario::MAX_MAGNITUDE;
        let err = |field: &str, value: String, reason: String| ActionError {
            field: field.into(),
            value,
            reason,
        };
        let edge = |field: &str, e: usize| {
            if e < model.edges.len() {
                Ok(())
            } else {
                Err(err(
                    field,
                    e.to_string(),
                    format!("the scenario has {} edges", model.edges.len()),
                ))
            }
        };
        match self {
            Action::LeaderVelocity(v) => {
                if let Some(x) = v
                    .iter()
                    .flatten()
                    .find(|x| !(x.is_finite() && x.abs() <= MAX_MAGNITUDE))
                {
                    return Err(err(
                        "leader_velocity",
                        format!("{x:e}"),
                        format!("must be finite, magnitude ≤ {MAX_MAGNITUDE:e}"),
                    ));
                }
            }
            Action::EdgeDropped { edge: e, .. } => edge("edge", *e)?,
            Action::PixelStd(s) => {
                if !(s.is_finite() && (0.0..=MAX_MAGNITUDE).contains(s)) {
                    return Err(err(
                        "pixel_std",
                        format!("{s:e}"),
                        format!("must be finite, in [0, {MAX_MAGNITUDE:e}]"),
                    ));
                }
            }
            Action::EstimateError { edge: e, offset } => {
                edge("estimate_error.edge", *e)?;
                if let Some(x) = offset.iter().find(|x| !x.is_finite()) {
                    return Err(err(
                        "estimate_error.offset",
                        x.to_string(),
                        "must be finite".into(),
                    ));
                }
            }
            Action::KillAgent { body }
            | Action::RestartAgent { body }
            | Action::PauseAgent { body }
            | Action::ResumeAgent { body } => {
                if model.body_index(*body).is_none() {
                    return Err(err(
                        &format!("{}.body", self.name()),
                        body.to_string(),
                        "the scenario has no such body".into(),
                    ));
                }
            }
        }
        Ok(())
    }

    /// The pose `(e^{r̂}, p)` of an `estimate_error` offset `[p; r]`.
    pub fn offset_pose(offset: &[f64; 6]) -> Pose {
        let o = offset;
        Pose::from_position_rotvec(Vec3::new(o[0], o[1], o[2]), Vec3::new(o[3], o[4], o[5]))
    }
}

impl Model {
    /// The index of the body with scenario id `id`.
    pub fn body_index(&self, id: u32) -> Option<usize> {
        self.bodies.iter().position(|b| b.id == id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Records what an action asks of its target.
    #[derive(Default)]
    struct Log(Vec<String>);

    impl EventTarget for Log {
        fn leader_velocity(&mut self, v: Option<Vec6>) {
            self.0.push(format!("leader {:?}", v.map(|v| v[5])));
        }
        fn edge_dropped(&mut self, e: usize, dropped: bool) {
            self.0.push(format!("edge {e} {dropped}"));
        }
        fn pixel_std(&mut self, std: f64) {
            self.0.push(format!("std {std}"));
        }
        fn body_down(&mut self, body: u32, down: bool, cold: bool) {
            self.0.push(format!("body {body} {down} {cold}"));
        }
        fn displace_estimate(&mut self, e: usize, offset: &Pose) {
            self.0.push(format!("estimate {e} {}", offset.p.x));
        }
    }

    #[test]
    fn every_action_asks_its_target_for_one_operation() {
        let mut log = Log::default();
        for a in [
            Action::LeaderVelocity(Some([0.0, 0.0, 0.0, 0.0, 0.0, 6.0])),
            Action::LeaderVelocity(None),
            Action::EdgeDropped {
                edge: 2,
                dropped: true,
            },
            Action::PixelStd(-1.0),
            FaultOp::Kill.on(3),
            FaultOp::Restart.on(3),
            FaultOp::Pause.on(3),
            FaultOp::Resume.on(3),
            Action::EstimateError {
                edge: 1,
                offset: [0.5, 0.0, 0.0, 0.0, 0.0, 0.0],
            },
        ] {
            a.apply_to(&mut log);
        }
        assert_eq!(
            log.0,
            [
                "leader Some(6.0)",
                "leader None",
                "edge 2 true",
                "std 0", // a negative deviation is none
                "body 3 true false",
                "body 3 false true", // a restart comes up without memory
                "body 3 true false",
                "body 3 false false",
                "estimate 1 0.5",
            ]
        );
    }

    #[test]
    fn the_script_format_is_the_serde_shape_of_the_event() {
        let evs = vec![
            Event {
                step: 0,
                action: Action::LeaderVelocity(Some([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])),
            },
            Event {
                step: 4,
                action: Action::EdgeDropped {
                    edge: 2,
                    dropped: true,
                },
            },
            Event {
                step: 4,
                action: Action::LeaderVelocity(None),
            },
            Event {
                step: 7,
                action: Action::PixelStd(0.5),
            },
            Event {
                step: 9,
                action: FaultOp::Kill.on(3),
            },
            Event {
                step: 10,
                action: FaultOp::Restart.on(3),
            },
            Event {
                step: 11,
                action: FaultOp::Pause.on(3),
            },
            Event {
                step: 12,
                action: FaultOp::Resume.on(3),
            },
        ];
        let json = serde_json::json!([
            {"step": 0, "action": {"leader_velocity": [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]}},
            {"step": 4, "action": {"edge_dropped": {"edge": 2, "dropped": true}}},
            {"step": 4, "action": {"leader_velocity": null}},
            {"step": 7, "action": {"pixel_std": 0.5}},
            {"step": 9, "action": {"kill_agent": {"body": 3}}},
            {"step": 10, "action": {"restart_agent": {"body": 3}}},
            {"step": 11, "action": {"pause_agent": {"body": 3}}},
            {"step": 12, "action": {"resume_agent": {"body": 3}}},
        ]);
        assert_eq!(serde_json::to_value(&evs).unwrap(), json);
        let back: Vec<Event> = serde_json::from_value(json).unwrap();
        assert_eq!(back, evs);
        for e in &evs {
            let tag = serde_json::to_value(&e.action).unwrap();
            assert!(tag.get(e.action.name()).is_some(), "{tag}");
        }
        let bad = serde_json::from_str::<Action>(r#"{"edge_dropped": {"edge": 1, "x": 2}}"#);
        assert!(bad.unwrap_err().to_string().contains("unknown field `x`"));
    }
}
