//! Body FMUs under a plain Jacobi master (every body steps from the
//! outputs of t_k, then all exchange): the lockstep of `visync run`, so the
//! same `final_state_sha256`, bit for bit.

mod common;

use common::*;
use fmi_sys::fmi2::*;
use std::path::Path;
use visync_core::{Model, Simulation};
use visync_fmu::api::*;
use visync_fmu::body::{self, BODY_RESOURCE, POSE_LEN};
use visync_fmu::network::SCENARIO_RESOURCE;

fn scenario(name: &str, duration: Option<f64>) -> (String, Model) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../models/{name}.toml"));
    let mut text = std::fs::read_to_string(&path).expect("scenario");
    if let Some(d) = duration {
        text = text
            .lines()
            .map(|l| {
                if l.starts_with("duration =") {
                    format!("duration = {d:?}")
                } else {
                    l.to_string()
                }
            })
            .collect::<Vec<_>>()
            .join("\n");
    }
    let model = Model::from_toml(&text, name).expect("valid");
    (text, model)
}

struct BodyInst {
    c: fmi2Component,
    layout: body::Layout,
    _dir: tempfile::TempDir,
}

fn instantiate_bodies(text: &str, model: &Model, tag: &str) -> Vec<BodyInst> {
    (0..model.bodies.len())
        .map(|i| {
            let dir = tempfile::tempdir().expect("tmp");
            std::fs::write(dir.path().join(SCENARIO_RESOURCE), text).expect("write");
            std::fs::write(
                dir.path().join(BODY_RESOURCE),
                model.bodies[i].id.to_string(),
            )
            .expect("write");
            let uri = format!("file://{}", dir.path().display());
            let guid = body::description(model, i).1;
            let c = instantiate(&format!("{tag}{i}"), &guid, Some(&uri));
            assert!(!c.is_null(), "instantiate body {i}");
            initialise(c, Some(model.time(model.steps)));
            BodyInst {
                c,
                layout: body::table(model, i).1,
                _dir: dir,
            }
        })
        .collect()
}

fn vrs(first: u32, n: usize) -> Vec<u32> {
    (first..first + n as u32).collect()
}

/// Run every step with a Jacobi master; returns the digest of the outputs.
fn jacobi(model: &Model, bodies: &[BodyInst]) -> String {
    let h = model.h;
    for k in 0..model.steps {
        let poses: Vec<Vec<f64>> = bodies
            .iter()
            .map(|b| get_reals(b.c, &vrs(b.layout.pose, POSE_LEN)).1)
            .collect();
        for (i, b) in bodies.iter().enumerate() {
            for (n, (_, e)) in model.edges_of(i).enumerate() {
                let first = b.layout.targets + (POSE_LEN * n) as u32;
                assert_eq!(set_reals(b.c, &vrs(first, POSE_LEN), &poses[e.target]), OK);
            }
        }
        for b in bodies {
            assert_eq!(
                unsafe { fmi2DoStep(b.c, model.time(k), h, 1) },
                OK,
                "step {k}"
            );
        }
    }
    let mut vals = vec![];
    for b in bodies {
        vals.extend(get_reals(b.c, &vrs(b.layout.pose, POSE_LEN)).1);
    }
    for (i, b) in bodies.iter().enumerate() {
        let n = model.edges_of(i).count();
        vals.extend(get_reals(b.c, &vrs(b.layout.estimates, POSE_LEN * n)).1);
    }
    let poses: Vec<visync_core::se3::Pose> = vals
        .chunks(POSE_LEN)
        .map(|c| visync_core::se3::Pose::from_array(c.try_into().expect("12")))
        .collect();
    let nb = model.bodies.len();
    visync_core::sim::state_fingerprint(&poses[..nb], &poses[nb..])
}

fn check(name: &str, duration: Option<f64>) {
    let (text, model) = scenario(name, duration);
    let mut sim = Simulation::new(model.clone()).expect("sim");
    sim.run().expect("run");
    let bodies = instantiate_bodies(&text, &model, name);
    assert_eq!(jacobi(&model, &bodies), sim.fingerprint(), "{name}");
    for b in bodies {
        unsafe { fmi2FreeInstance(b.c) };
    }
}

#[test]
fn jacobi_over_body_fmus_equals_visync_run_ch4_pose() {
    check("ch4_pose", None);
}

#[test]
fn jacobi_over_body_fmus_equals_visync_run_ch3_gain_a() {
    check("ch3_attitude_gain_a", Some(3.0));
}

#[test]
fn body_fmu_refuses_other_step_sizes_and_a_wrong_body_guid() {
    let (text, model) = scenario("ch4_pose", Some(0.01));
    let bodies = instantiate_bodies(&text, &model, "body_refuse");
    let c = bodies[1].c;
    unsafe {
        assert_eq!(fmi2DoStep(c, 0.0, 2.0 * model.h, 1), ERROR);
        assert_eq!(fmi2DoStep(c, 0.0, model.h, 1), OK);
    }
    assert!(lines("body_refuse1")
        .iter()
        .any(|l| l.contains("steps exactly the scenario's h")));
    // Body 2's resources with body 3's GUID: refused at instantiation.
    let dir = tempfile::tempdir().expect("tmp");
    std::fs::write(dir.path().join(SCENARIO_RESOURCE), &text).expect("write");
    std::fs::write(dir.path().join(BODY_RESOURCE), "2").expect("write");
    let uri = format!("file://{}", dir.path().display());
    let c3 = instantiate("body_wrong", &body::description(&model, 2).1, Some(&uri));
    assert!(c3.is_null());
    assert!(lines("body_wrong")
        .iter()
        .any(|l| l.contains("GUID mismatch")));
    for b in bodies {
        unsafe { fmi2FreeInstance(b.c) };
    }
}
