//! `visync fmu`: archives are written with the layout FMI 2.0 prescribes,
//! and a missing shared library is reported with the command that builds it.

use std::process::Command;

const VISYNC: &str = env!("CARGO_BIN_EXE_visync");

#[test]
fn missing_library_names_the_build_command() {
    let out = Command::new(VISYNC)
        .args([
            "fmu",
            "agent",
            "--out",
            "/tmp/never.fmu",
            "--library",
            "/nonexistent/libvisync_fmu.so",
        ])
        .output()
        .expect("run visync");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("cargo build --release -p visync-fmu"), "{err}");
}

#[test]
fn network_fmu_embeds_the_scenario() {
    let dir = std::env::temp_dir().join(format!("visync-fmu-cli-{}", std::process::id()));
    let lib = dir.join("libvisync_fmu.so");
    std::fs::create_dir_all(&dir).expect("tmp");
    // Any bytes do for the packing step; the FMU is not loaded here.
    std::fs::write(&lib, b"not a library").expect("write");
    let fmu = dir.join("net.fmu");
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/ch4_pose.toml");
    let out = Command::new(VISYNC)
        .args(["fmu", "network", scenario, "--out"])
        .arg(&fmu)
        .arg("--library")
        .arg(&lib)
        .output()
        .expect("run visync");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::read(&fmu).expect("fmu written");
    let text = String::from_utf8_lossy(&bytes);
    for name in [
        "modelDescription.xml",
        "binaries/linux64/ch4_pose.so",
        "resources/scenario.toml",
    ] {
        assert!(text.contains(name), "{name} missing from the archive");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
