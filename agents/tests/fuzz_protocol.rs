//! Fuzzing the wire decoders (docs/protocol.md): mutated valid messages and
//! raw bytes through `decode` of every message type, then through the
//! conversions a body applies to what it received. The properties: nothing
//! panics or hangs; what decodes re-encodes to a message that decodes to
//! the same value (no silent reinterpretation).

#[path = "../../tests/fuzz_harness.rs"]
mod harness;

use harness::Check;
use proptest::prelude::*;
use serde::de::DeserializeOwned;
use serde::Serialize;
use std::fmt::Debug;
use std::sync::{Arc, OnceLock};
use visync_agents::protocol::*;

const RUN: &str = "fuzz";

/// One valid message of every type the agents and the coordinator decode.
fn seeds() -> &'static [&'static [u8]] {
    static SEEDS: OnceLock<Vec<&'static [u8]>> = OnceLock::new();
    SEEDS.get_or_init(|| {
        let pose = [1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        let edge = EdgeTelemetry {
            target: 1,
            estimate: pose,
            e_e2: 0.06,
            e_c2: 0.24,
            e_e_finite: true,
            e_c_finite: true,
            u_finite: true,
            measured: true,
            fit_fallback: false,
        };
        let tel = Telemetry {
            body: 2,
            pose,
            command_finite: true,
            edges: vec![edge],
        };
        let ev = Event {
            step: 7,
            action: Action::Down {
                bodies: vec![2, 3],
                until: 9,
            },
        };
        let all: Vec<Vec<u8>> = vec![
            encode(RUN, 3, &WorldPose { body: 1, pose }),
            encode(
                RUN,
                3,
                &CameraFrame {
                    observer: 2,
                    target: 1,
                    frame: WireFrame::Image(vec![0.5; 8]),
                },
            ),
            encode(
                RUN,
                3,
                &CameraFrame {
                    observer: 2,
                    target: 1,
                    frame: WireFrame::RelativePose(pose),
                },
            ),
            encode(RUN, 3, &tel),
            encode(RUN, 3, &vec![tel.clone(), tel]),
            encode(
                RUN,
                0,
                &CoordinatorToAgent::Start {
                    scenario_sha256: "ab".repeat(32),
                    realtime: false,
                    events: vec![ev.clone()],
                },
            ),
            encode(RUN, 4, &CoordinatorToAgent::Event(ev)),
            encode(
                RUN,
                5,
                &CoordinatorToAgent::Resend {
                    bodies: vec![
                        Lack {
                            body: 2,
                            ranges: vec![
                                StepRange { start: 5, end: 7 },
                                StepRange { start: 9, end: 300 },
                            ],
                            from: 301,
                        },
                        Lack {
                            body: 3,
                            ranges: vec![],
                            from: 5,
                        },
                    ],
                },
            ),
            encode(
                RUN,
                9,
                &AgentToCoordinator::Done {
                    bodies: vec![BodyDone {
                        body: 4,
                        counters: Counters::default(),
                    }],
                },
            ),
            encode(
                RUN,
                4,
                &AgentToCoordinator::Halted {
                    body: 3,
                    plant: PlantState {
                        pose,
                        velocity: Some([0.0; 6]),
                    },
                },
            ),
        ];
        all.into_iter()
            .map(|v| &*Box::leak(v.into_boxed_slice()))
            .collect()
    })
}

/// Decoded as `T`: re-encoding gives a message that decodes to the same.
fn roundtrip<T: Serialize + DeserializeOwned + PartialEq + Debug>(
    b: &[u8],
) -> Result<Option<T>, String> {
    match decode::<T>(b, RUN) {
        Err(e) => {
            let msg = e.to_string();
            if msg.len() > 2000 {
                return Err(format!("a {}-byte error", msg.len()));
            }
            Ok(None)
        }
        Ok((step, v)) => {
            let again = encode(RUN, step, &v);
            match decode::<T>(&again, RUN) {
                Ok((s2, v2)) if s2 == step && values_match(&v, &v2) => Ok(Some(v)),
                other => Err(format!("{v:?} re-decodes as {other:?}")),
            }
        }
    }
}

/// Equal, or both carry NaN in the same places (NaN != NaN).
fn values_match<T: Debug + PartialEq>(a: &T, b: &T) -> bool {
    a == b || format!("{a:?}") == format!("{b:?}")
}

fn check_message(b: &[u8]) -> Result<(), String> {
    if let Some(w) = roundtrip::<WorldPose>(b)? {
        let _ = pose_from_wire(&w.pose);
    }
    if let Some(c) = roundtrip::<CameraFrame>(b)? {
        // A body turns the wire frame into a core frame: odd or long
        // feature vectors are refused, not truncated.
        if let (WireFrame::Image(v), Some(visync_core::features::Frame::Image(img))) =
            (&c.frame, c.frame.to_frame())
        {
            if img.as_slice() != v.as_slice() {
                return Err(format!(
                    "{} features became {}",
                    v.len(),
                    img.as_slice().len()
                ));
            }
        }
    }
    if let Some(t) = roundtrip::<Telemetry>(b)? {
        for e in &t.edges {
            let _ = (e.term(), e.norms());
        }
    }
    roundtrip::<TelemetryBatch>(b)?;
    roundtrip::<CoordinatorToAgent>(b)?;
    roundtrip::<AgentToCoordinator>(b)?;
    roundtrip::<ResumeFile>(b)?;
    Ok(())
}

fn check() -> Check {
    Arc::new(check_message)
}

fn strategy() -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        // Byte-level edits of valid messages (the text mutations of the
        // harness act on bytes too).
        3 => harness::mutated(seeds(), 3),
        1 => (0..seeds().len(), proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6))
            .prop_map(|(k, flips)| {
                let mut m = seeds()[k].to_vec();
                for (at, b) in flips {
                    let n = m.len();
                    m[at % n] = b;
                }
                m
            }),
        1 => proptest::collection::vec(any::<u8>(), 0..64),
    ]
}

#[test]
fn fuzz_protocol_decoders() {
    harness::fuzz("protocol", 3000, strategy(), check());
}

#[test]
fn the_seeds_decode() {
    for s in seeds() {
        check_message(s).unwrap();
    }
    assert!(decode::<Telemetry>(seeds()[3], RUN).is_ok());
}

#[test]
fn replay_the_protocol_corpus() {
    harness::replay("protocol", check());
}
