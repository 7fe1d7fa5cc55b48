//! Fuzzing the scenario reader: mutated thesis scenarios through UTF-8
//! decoding, parsing, validation and the first steps of the simulation.
//! The properties: nothing panics or hangs; a refused file gets a short
//! message that names the file; an accepted one runs its first steps.

#[path = "../../tests/fuzz_harness.rs"]
mod harness;

use harness::Check;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use visync_core::scenario::decode_utf8;
use visync_core::{Model, Simulation};

const SEEDS: &[&[u8]] = &[
    include_bytes!("../../models/ch3_attitude_gain_a.toml"),
    include_bytes!("../../models/ch3_experiment.toml"),
    include_bytes!("../../models/ch4_pose.toml"),
    include_bytes!("../../models/ch4_experiment_gain_b.toml"),
    include_bytes!("../../models/ch5_collision.toml"),
    include_bytes!("../../models/ch5_dynamic_pose.toml"),
    include_bytes!("../../models/ch5_fov_switching.toml"),
    include_bytes!("../../models/ch5_ring.toml"),
    include_bytes!("../../models/ch5_velocity_observer.toml"),
];

/// Steps simulated per accepted input: the first frames, reconstructions
/// and observer updates, where a non-finite value would first show.
const STEPS: u64 = 3;

/// Inputs that validated and ran: the fuzzer must reach the simulation.
static RAN: AtomicUsize = AtomicUsize::new(0);

fn check_scenario(bytes: &[u8]) -> Result<(), String> {
    let text = match decode_utf8(bytes, "fuzz.toml") {
        Ok(t) => t,
        Err(e) => return message_ok(&e.to_string()),
    };
    let mut model = match Model::from_toml(text, "fuzz.toml") {
        Ok(m) => m,
        Err(e) => return message_ok(&e.to_string()),
    };
    model.steps = model.steps.min(STEPS);
    RAN.fetch_add(1, Ordering::Relaxed);
    if let Ok(mut sim) = Simulation::new(model.clone()) {
        // A divergence is a legitimate end: the run must end, that is all.
        let _ = sim.run();
        if !sim.is_done() {
            return Err("the run did not end".into());
        }
    }
    // The gain analysis reads the same model.
    if let Ok(net) = visync_core::gains::Network::from_model(&model) {
        let _ = visync_core::gains::analyse(&net, 0.5);
    }
    Ok(())
}

fn message_ok(msg: &str) -> Result<(), String> {
    if !msg.starts_with("fuzz.toml: ") {
        return Err(format!("the message does not name the file: {msg}"));
    }
    if msg.len() > 1200 {
        return Err(format!("a {}-byte message: {}", msg.len(), &msg[..200]));
    }
    Ok(())
}

fn check() -> Check {
    Arc::new(check_scenario)
}

#[test]
fn fuzz_scenario_files() {
    let cases = harness::fuzz("scenario", 2000, harness::mutated(SEEDS, 3), check());
    // Mutations must not only produce parse errors.
    let ran = RAN.load(Ordering::Relaxed);
    assert!(
        ran * 20 >= cases,
        "only {ran} of {cases} inputs reached the simulation"
    );
}

#[test]
fn replay_the_scenario_corpus() {
    harness::replay("scenario", check());
}
