//! Issue 16, finding 1 in the network FMU: `fmi2Instantiate` on an embedded
//! scenario whose focal length overflows the image used to spin for ever in
//! the SVD fallback. Now the scenario is refused when the instance reads it
//! (the error names the field and the value), and a scenario that passes
//! validation but goes non-finite later still returns from every call.

use std::path::{Path, PathBuf};
use visync_core::Model;
use visync_fmu::import::{unpack, Slave};
use visync_fmu::network::{model_identifier, SCENARIO_RESOURCE};
use visync_fmu::package::{write_fmu, FmuFiles};

fn ch3() -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/ch3_attitude_gain_a.toml");
    std::fs::read_to_string(path).expect("scenario")
}

/// The cdylib cargo built with this test (`deps/` or the profile dir).
fn library() -> Vec<u8> {
    let exe = std::env::current_exe().expect("exe");
    let deps = exe.parent().expect("deps dir");
    let candidates: Vec<PathBuf> = vec![
        deps.join("libvisync_fmu.so"),
        deps.parent().expect("profile dir").join("libvisync_fmu.so"),
    ];
    for c in &candidates {
        if let Ok(b) = std::fs::read(c) {
            return b;
        }
    }
    panic!("libvisync_fmu.so not found in {candidates:?}");
}

/// A network FMU described from `valid` but embedding `embedded` (what a
/// hand-edited or hostile resources/ directory gives the importer).
fn network_fmu(dir: &Path, valid: &str, embedded: &str) -> PathBuf {
    let model = Model::from_toml(valid, "ch3.toml").expect("valid");
    let out = dir.join("ch3.fmu");
    let (xml, _) = visync_fmu::network_description(&model);
    write_fmu(
        &out,
        &FmuFiles {
            model_identifier: &model_identifier(&model),
            model_description: &xml,
            library: &library(),
            resources: vec![(SCENARIO_RESOURCE.into(), embedded.as_bytes().to_vec())],
        },
    )
    .expect("write network");
    out
}

#[test]
fn instantiate_refuses_an_embedded_scenario_whose_image_overflows() {
    let dir = tempfile::tempdir().expect("tmp");
    let valid = ch3().replace("duration = 30.0", "duration = 0.05");
    let hostile = valid.replacen("lambda = 1.0", "lambda = 1e308", 1);
    assert_ne!(valid, hostile, "fixture lacks `lambda = 1.0`");
    let unpacked = dir.path().join("hostile");
    let md = unpack(&network_fmu(dir.path(), &valid, &hostile), &unpacked).expect("unpack");
    // Returning at all is the fix: before, this call never came back.
    let err = Slave::open(&unpacked, &md, "net")
        .err()
        .expect("the hostile scenario is refused");
    assert!(err.0.contains("fmi2Instantiate"), "{err}");
    // The same FMU with the valid scenario instantiates and steps: the
    // refusal above is the scenario's, not the packaging's.
    let unpacked = dir.path().join("valid");
    let md = unpack(&network_fmu(dir.path(), &valid, &valid), &unpacked).expect("unpack");
    let mut inst = Slave::open(&unpacked, &md, "net").expect("instantiate");
    inst.setup_experiment(0.0, None).expect("setup");
    inst.enter_initialization_mode().expect("enter init");
    inst.exit_initialization_mode().expect("exit init");
    inst.do_step(0.0, 0.01).expect("doStep");
}
