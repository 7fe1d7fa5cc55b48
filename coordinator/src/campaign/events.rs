//! Campaign events (`[[cases.events]]`), resolved to the core's
//! [`Event`] at exact step indices (`visync_core::events`: an event at
//! step k acts before step k runs).

use super::spec::{BackendName, EventKind, EventSpec};
use visync_core::se3::Vec6;
use visync_core::Model;

pub use visync_core::events::{Action, Event, FaultOp as AgentOp};

/// Relative tolerance of "`at` is a multiple of h".
const MULTIPLE_TOL: f64 = 1e-9;

/// Step of time `t` in steps of `h`; `Err` when `t` is not a multiple of `h`.
pub fn step_of(t: f64, h: f64) -> Result<u64, String> {
    if !t.is_finite() || t < 0.0 {
        return Err("must be a finite time ≥ 0 (s)".into());
    }
    let k = t / h;
    let r = k.round();
    if (k - r).abs() > MULTIPLE_TOL * r.max(1.0) {
        return Err(format!(
            "is not a multiple of the scenario's h = {h} s (between steps {} and {}); \
             give a multiple of h or `step = N`",
            k.floor(),
            k.ceil()
        ));
    }
    Ok(r as u64)
}

/// Index of the edge where body `observer` sees body `target` (ids).
pub fn edge_index(model: &Model, [i, j]: [u32; 2]) -> Result<usize, String> {
    model
        .edges
        .iter()
        .position(|e| model.bodies[e.observer].id == i && model.bodies[e.target].id == j)
        .ok_or_else(|| {
            let have: Vec<String> = model
                .edges
                .iter()
                .map(|e| {
                    format!(
                        "[{}, {}]",
                        model.bodies[e.observer].id, model.bodies[e.target].id
                    )
                })
                .collect();
            format!(
                "the scenario has no edge where {i} sees {j} (edges: {})",
                have.join(", ")
            )
        })
}

/// Resolve one event against a validated model. `Err((field, value, reason))`.
pub fn resolve(
    model: &Model,
    spec: &EventSpec,
    backend: BackendName,
) -> Result<Event, (String, String, String)> {
    let err = |f: &str, v: String, r: String| (f.to_string(), v, r);
    let step = match (spec.at, spec.step) {
        (Some(t), None) => step_of(t, model.h).map_err(|r| err("at", t.to_string(), r))?,
        (None, Some(k)) => k,
        (Some(t), Some(_)) => {
            return Err(err(
                "at",
                t.to_string(),
                "give either `at` (s) or `step`, not both".into(),
            ))
        }
        (None, None) => {
            return Err(err(
                "at",
                "(missing)".into(),
                "an event needs `at` (s) or `step`".into(),
            ))
        }
    };
    if step >= model.steps {
        return Err(err(
            if spec.at.is_some() { "at" } else { "step" },
            spec.at.map_or(step.to_string(), |t| t.to_string()),
            format!(
                "step {step} is not before the end of the run ({} steps)",
                model.steps
            ),
        ));
    }
    let kind = match (spec.kind, &spec.action) {
        (Some(k), None) => k,
        (None, Some(a)) => {
            return resolve_action(model, spec, a, backend).map(|action| Event { step, action })
        }
        (Some(k), Some(_)) => {
            return Err(err(
                "action",
                "(given)".into(),
                format!(
                    "give either `kind` ({}) or `action`, not both",
                    snake(&format!("{k:?}"))
                ),
            ))
        }
        (None, None) => return Err(err(
            "kind",
            "(missing)".into(),
            "an event needs `kind` (a campaign event name) or `action` (an event script action)"
                .into(),
        )),
    };
    // Which payload fields this kind takes.
    let (velocity, edge, std, body, offset) = match kind {
        EventKind::LeaderVelocity => (true, false, false, false, false),
        EventKind::LeaderProfile => (false, false, false, false, false),
        EventKind::DropEdge | EventKind::RestoreEdge => (false, true, false, false, false),
        EventKind::PixelNoise => (false, false, true, false, false),
        EventKind::KillAgent
        | EventKind::RestartAgent
        | EventKind::PauseAgent
        | EventKind::ResumeAgent => (false, false, false, true, false),
        EventKind::EstimateError => (false, true, false, false, true),
    };
    let kind_name = format!("{kind:?}");
    for (name, takes, given) in [
        ("velocity", velocity, spec.velocity.is_some()),
        ("edge", edge, spec.edge.is_some()),
        ("std", std, spec.std.is_some()),
        ("body", body, spec.body.is_some()),
        ("offset", offset, spec.offset.is_some()),
    ] {
        if given && !takes {
            return Err(err(
                name,
                "(given)".into(),
                format!("a `{}` event takes no `{name}`", snake(&kind_name)),
            ));
        }
        if takes && !given {
            return Err(err(
                name,
                "(missing)".into(),
                format!("a `{}` event needs `{name}`", snake(&kind_name)),
            ));
        }
    }
    let action =
        match kind {
            EventKind::LeaderVelocity => {
                let v = spec.velocity.expect("checked");
                let max = visync_core::scenario::MAX_MAGNITUDE;
                if let Some(x) = v.iter().find(|x| !(x.is_finite() && x.abs() <= max)) {
                    return Err(err(
                        "velocity",
                        format!("{x:e}"),
                        format!("must be finite, magnitude ≤ {max:e}"),
                    ));
                }
                Action::LeaderVelocity(Some(v))
            }
            EventKind::LeaderProfile => Action::LeaderVelocity(None),
            EventKind::DropEdge | EventKind::RestoreEdge => {
                let e = spec.edge.expect("checked");
                let edge = edge_index(model, e)
                    .map_err(|r| err("edge", format!("[{}, {}]", e[0], e[1]), r))?;
                Action::EdgeDropped {
                    edge,
                    dropped: kind == EventKind::DropEdge,
                }
            }
            EventKind::EstimateError => {
                if backend != BackendName::Inproc {
                    return Err(err(
                        "kind",
                        snake(&kind_name),
                        "moving an observer's estimate is a test of the in-process \
                         simulator: `backend = \"inproc\"` only"
                            .into(),
                    ));
                }
                let e = spec.edge.expect("checked");
                let edge = edge_index(model, e)
                    .map_err(|r| err("edge", format!("[{}, {}]", e[0], e[1]), r))?;
                let o = spec.offset.expect("checked");
                if let Some(x) = o.iter().find(|x| !x.is_finite()) {
                    return Err(err("offset", x.to_string(), "must be finite".into()));
                }
                Action::EstimateError { edge, offset: o }
            }
            EventKind::PixelNoise => {
                let s = spec.std.expect("checked");
                if !(s.is_finite() && (0.0..=visync_core::scenario::MAX_MAGNITUDE).contains(&s)) {
                    return Err(err(
                        "std",
                        s.to_string(),
                        "must be finite, ≥ 0 and ≤ 1e6".into(),
                    ));
                }
                Action::PixelStd(s)
            }
            k => {
                match backend {
                    // `inproc` runs process faults as `Simulation::set_body_down`
                    // (the crash case is rejected in plan.rs).
                    BackendName::Agents | BackendName::Inproc => {}
                    // A co-simulation master reaches the FMU through its inputs only.
                    BackendName::Fmu | BackendName::Ssp => return Err(err(
                        "kind",
                        snake(&kind_name),
                        "the `fmu` backend injects faults through FMU inputs (leader_velocity, \
                         leader_profile, drop_edge, restore_edge, pixel_noise); agent process \
                         events need `backend = \"agents\"`"
                            .into(),
                    )),
                }
                let b = spec.body.expect("checked");
                if b == 0 || b as usize > model.bodies.len() {
                    return Err(err(
                        "body",
                        b.to_string(),
                        format!("unknown body id (bodies are 1..{})", model.bodies.len()),
                    ));
                }
                let op = match k {
                    EventKind::KillAgent => AgentOp::Kill,
                    EventKind::RestartAgent => AgentOp::Restart,
                    EventKind::PauseAgent => AgentOp::Pause,
                    _ => AgentOp::Resume,
                };
                op.on(model.bodies[b as usize - 1].id)
            }
        };
    Ok(Event { step, action })
}

/// The `action = {..}` form: the core's own check, then what the backend can deliver.
fn resolve_action(
    model: &Model,
    spec: &EventSpec,
    action: &Action,
    backend: BackendName,
) -> Result<Action, (String, String, String)> {
    for (name, given) in [
        ("velocity", spec.velocity.is_some()),
        ("edge", spec.edge.is_some()),
        ("std", spec.std.is_some()),
        ("body", spec.body.is_some()),
        ("offset", spec.offset.is_some()),
    ] {
        if given {
            return Err((
                name.into(),
                "(given)".into(),
                format!("an `action` event carries its payload in the action, not in `{name}`"),
            ));
        }
    }
    action
        .check(model)
        .map_err(|e| (format!("action.{}", e.field), e.value, e.reason))?;
    let delivered = match backend {
        BackendName::Inproc => true,
        // The agents get every run event but the in-process test input.
        BackendName::Agents => !matches!(action, Action::EstimateError { .. }),
        // A co-simulation master reaches the FMU through its inputs only.
        BackendName::Fmu => matches!(
            action,
            Action::LeaderVelocity(_) | Action::EdgeDropped { .. } | Action::PixelStd(_)
        ),
        // The body FMUs expose edge dropouts only (`target[j].dropped`).
        BackendName::Ssp => matches!(action, Action::EdgeDropped { .. }),
    };
    if !delivered {
        return Err((
            "action".into(),
            action.name().into(),
            format!(
                "the `{}` backend cannot deliver this event",
                backend.as_str()
            ),
        ));
    }
    Ok(action.clone())
}

fn snake(camel: &str) -> String {
    let mut s = String::new();
    for (n, c) in camel.chars().enumerate() {
        if c.is_uppercase() {
            if n > 0 {
                s.push('_');
            }
            s.extend(c.to_lowercase());
        } else {
            s.push(c);
        }
    }
    s
}

/// Disturbance `w(k)` the leader injects: its input minus the motion the
/// followers are told (`[v; 0]` attitude, `V_d` pose), after the events.
/// `‖w‖_L2 = √(Σ_k ‖w(k)‖² h)`: the denominator of the measured L2 gain.
/// It depends on the model and the events only, so every backend shares it.
pub fn disturbance_l2(model: &Model, events: &[Event]) -> f64 {
    use visync_core::law::LawKind;
    let nominal = match model.law {
        LawKind::Attitude { v } | LawKind::RingAttitude { v } => {
            Vec6::new(v.x, v.y, v.z, 0.0, 0.0, 0.0)
        }
        LawKind::Pose { v_d, .. } | LawKind::DynamicPose { v_d, .. } => v_d,
        // The velocity observer is told nothing: the whole leader motion is the disturbance.
        LawKind::VelocityObserver { .. } => Vec6::zeros(),
    };
    let mut overridden: Option<Vec6> = None;
    let mut next = 0;
    let mut sum = 0.0;
    for k in 0..model.steps {
        while next < events.len() && events[next].step == k {
            if let Action::LeaderVelocity(v) = &events[next].action {
                overridden = v.map(|a| Vec6::from_column_slice(&a));
            }
            next += 1;
        }
        let t = model.time(k);
        let v = overridden.unwrap_or_else(|| model.leader.at(t));
        let v = if model.planar {
            visync_core::law::project_planar(&v)
        } else {
            v
        };
        sum += (v - nominal).norm_squared() * model.h;
    }
    sum.sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_convert_to_exact_steps() {
        assert_eq!(step_of(1.5, 1e-3), Ok(1500));
        assert_eq!(step_of(0.0, 1e-3), Ok(0));
        assert_eq!(step_of(0.66, 0.033), Ok(20));
        assert!(step_of(0.0015, 1e-3).unwrap_err().contains("steps 1 and 2"));
        assert!(step_of(-1.0, 1e-3).is_err());
        assert_eq!(snake("KillAgent"), "kill_agent");
    }

    #[test]
    fn an_action_event_is_the_core_event_and_the_backend_decides_what_it_takes() {
        let text = include_str!("../../../models/ch4_pose.toml");
        let model = Model::from_toml(text, "ch4_pose.toml").unwrap();
        let spec = |t: &str| -> EventSpec { toml::from_str(t).unwrap() };
        let inproc = BackendName::Inproc;
        let legacy = resolve(
            &model,
            &spec("kind = \"pixel_noise\"\nstep = 3\nstd = 0.5"),
            inproc,
        );
        let action = resolve(
            &model,
            &spec("action = { pixel_std = 0.5 }\nstep = 3"),
            inproc,
        );
        assert_eq!(legacy, action);
        assert_eq!(
            action.unwrap(),
            Event {
                step: 3,
                action: Action::PixelStd(0.5)
            }
        );
        let drop = "at = 0.002\naction = { edge_dropped = { edge = 1, dropped = true } }";
        let legacy = "at = 0.002\nkind = \"drop_edge\"\nedge = [3, 2]";
        assert_eq!(
            resolve(&model, &spec(drop), BackendName::Fmu),
            resolve(&model, &spec(legacy), BackendName::Fmu)
        );
        for (t, backend, field, why) in [
            ("step = 1\naction = { kill_agent = { body = 2 } }", BackendName::Fmu, "action", "cannot deliver"),
            ("step = 0\naction = { estimate_error = { edge = 0, offset = [0.1, 0, 0, 0, 0, 0] } }", BackendName::Agents, "action", "cannot deliver"),
            ("step = 1\naction = { kill_agent = { body = 9 } }", inproc, "action.kill_agent.body", "no such body"),
            ("step = 1\naction = { edge_dropped = { edge = 4, dropped = true } }", inproc, "action.edge", "has 4 edges"),
            ("step = 1\naction = { pixel_std = 0.1 }\nstd = 0.1", inproc, "std", "not in `std`"),
            ("step = 1\naction = { pixel_std = 0.1 }\nkind = \"pixel_noise\"", inproc, "action", "not both"),
            ("step = 1", inproc, "kind", "needs `kind`"),
        ] {
            let (f, _, r) = resolve(&model, &spec(t), backend).unwrap_err();
            assert_eq!(f, field, "{t}: {r}");
            assert!(r.contains(why), "{t}: {r}");
        }
    }
}
