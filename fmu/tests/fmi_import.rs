//! Import both packaged FMUs the way a master does (unzip, read
//! `modelDescription.xml`, `dlopen` the binary, call the FMI 2.0 API) with
//! the campaign's importer (`visync_fmu::import`), and check them against
//! the core run in-process. A third-party importer (fmpy) checks the same
//! FMUs in tests/python/test_fmu.py; the Rust `fmi` crate is not used (its
//! dependencies would rebuild the workspace's with other features).

use std::path::{Path, PathBuf};
use visync_core::features::render;
use visync_core::se3::{exp_se3, Pose, Vec6};
use visync_core::sim::initial_estimates;
use visync_core::{Model, Simulation};
use visync_fmu::import::{unpack, Slave};
use visync_fmu::network::{model_identifier, SCENARIO_RESOURCE};
use visync_fmu::package::{write_fmu, FmuFiles};

fn ch4() -> (String, Model) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/ch4_pose.toml");
    let text = std::fs::read_to_string(&path).expect("scenario");
    let model = Model::from_toml(&text, "ch4_pose.toml").expect("valid");
    (text, model)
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
    panic!(
        "libvisync_fmu.so not found in {candidates:?}: cargo builds the cdylib with the lib target"
    );
}

fn write_agent(dir: &Path) -> PathBuf {
    let out = dir.join("VisyncAgent.fmu");
    let (xml, _) = visync_fmu::agent_description();
    write_fmu(
        &out,
        &FmuFiles {
            model_identifier: visync_fmu::agent::MODEL_NAME,
            model_description: &xml,
            library: &library(),
            resources: vec![],
        },
    )
    .expect("write agent");
    out
}

fn write_network(dir: &Path, text: &str, model: &Model) -> PathBuf {
    let out = dir.join("ch4_pose.fmu");
    let (xml, _) = visync_fmu::network_description(model);
    write_fmu(
        &out,
        &FmuFiles {
            model_identifier: &model_identifier(model),
            model_description: &xml,
            library: &library(),
            resources: vec![(SCENARIO_RESOURCE.into(), text.as_bytes().to_vec())],
        },
    )
    .expect("write network");
    out
}

#[test]
fn network_fmu_imported_through_the_fmi_api_equals_the_in_process_simulation() {
    let dir = tempfile::tempdir().expect("tmp");
    let (text, model) = ch4();
    let fmu = write_network(dir.path(), &text, &model);
    let unpacked = dir.path().join("net");
    let md = unpack(&fmu, &unpacked).expect("unpack network FMU");
    assert_eq!(md.guid, visync_fmu::network_description(&model).1);
    let mut inst = Slave::open(&unpacked, &md, "net").expect("instantiate");
    inst.setup_experiment(0.0, None).expect("setup");
    inst.enter_initialization_mode().expect("enter init");
    inst.exit_initialization_mode().expect("exit init");

    let (_, layout) = visync_fmu::network::table(&model);
    let n = model.bodies.len();
    let vrs: Vec<u32> = (0..6 * n as u32).map(|k| layout.bodies + k).collect();
    let mut sim = Simulation::new(model.clone()).expect("sim");
    let h = model.h;
    // 300 steps as 100 communication steps of 3 h.
    let mut k = 0u64;
    for _ in 0..100 {
        inst.do_step(k as f64 * h, 3.0 * h).expect("doStep");
        k += 3;
    }
    for _ in 0..300 {
        sim.step().expect("step");
    }
    let mut got = vec![0.0; vrs.len()];
    inst.get_real(&vrs, &mut got).expect("get");
    let want: Vec<f64> = sim
        .poses()
        .flat_map(|g| {
            let r = g.rotvec();
            [g.p.x, g.p.y, g.p.z, r.x, r.y, r.z]
        })
        .collect();
    // Bit for bit: the FMU runs the same Simulation::step. (The FMU state
    // round trip is checked by tests/hardening.rs and, through fmpy, by
    // tests/python/test_fmu.py.)
    assert_eq!(got, want);
    // The bodies moved: the comparison is not between two initial states.
    let initial: Vec<f64> = model
        .bodies
        .iter()
        .flat_map(|b| {
            let r = b.initial.rotvec();
            [b.initial.p.x, b.initial.p.y, b.initial.p.z, r.x, r.y, r.z]
        })
        .collect();
    assert_ne!(got, initial);
}

#[test]
fn agent_fmus_imported_through_the_fmi_api_close_the_ch4_loop() {
    let dir = tempfile::tempdir().expect("tmp");
    let (_, model) = ch4();
    let fmu = write_agent(dir.path());
    let unpacked = dir.path().join("agent");
    let md = unpack(&fmu, &unpacked).expect("unpack agent FMU");
    let (_, l) = visync_fmu::agent::table();
    let initial: Vec<Pose> = model.bodies.iter().map(|b| b.initial).collect();
    let (v_d, ff) = match model.law {
        visync_core::law::LawKind::Pose { v_d, feedforward } => (v_d, feedforward),
        _ => panic!("ch4 is a pose scenario"),
    };
    let mut agents = vec![];
    for (e, ed) in model.edges.iter().enumerate() {
        let i = ed.observer;
        let body = &model.bodies[i];
        let gains = body.gains.expect("follower");
        let est = initial_estimates(&model, i, &initial, &[])
            .expect("truth start")
            .remove(0);
        let rv = est.rotvec();
        let mut inst = Slave::open(&unpacked, &md, &format!("agent{e}")).expect("instantiate");
        inst.setup_experiment(0.0, None).expect("setup");
        inst.enter_initialization_mode().expect("enter");
        let visync_core::camera::CameraModel::Panoramic { lambda, a, b } = body.camera.model else {
            panic!("ch4 is panoramic")
        };
        let mut reals = vec![
            (l.lambda, lambda),
            (l.a, a),
            (l.b, b),
            (l.k_c, gains.k_c),
            (l.k_e, gains.k_e),
        ];
        for c in 0..3 {
            reals.push((l.d + c as u32, ed.bias[c]));
            reals.push((l.est0_p + c as u32, est.p[c]));
            reals.push((l.est0_r + c as u32, rv[c]));
        }
        for c in 0..6 {
            reals.push((l.v_d + c as u32, v_d[c]));
        }
        for (k, p) in model.bodies[ed.target].points.as_slice().iter().enumerate() {
            for c in 0..3 {
                reals.push((l.points + (3 * k + c) as u32, p[c]));
            }
        }
        let (vr, val): (Vec<u32>, Vec<f64>) = reals.into_iter().unzip();
        inst.set_real(&vr, &val).expect("set parameters");
        inst.set_integer(&[l.law, l.camera_model], &[2, 2])
            .expect("set ints");
        inst.set_boolean(&[l.feedforward, l.valid], &[ff, true])
            .expect("set bools");
        inst.exit_initialization_mode().expect("exit init");
        agents.push((e, inst));
    }

    let mut sim = Simulation::new(model.clone()).expect("sim");
    let mut poses = initial.clone();
    let h = model.h;
    let f_vrs: Vec<u32> = (0..8).map(|k| l.f + k).collect();
    let v_vrs: Vec<u32> = (0..6).map(|k| l.out_v + k).collect();
    for k in 0..1000u64 {
        let t = k as f64 * h;
        let mut commands = vec![v_d; poses.len()];
        for (e, inst) in agents.iter_mut() {
            let ed = model.edges[*e];
            let frame = render(
                &model.bodies[ed.observer].camera,
                &poses[ed.observer],
                &poses[ed.target],
                &model.bodies[ed.target].points,
            );
            let visync_core::features::Frame::Image(img) = frame else {
                panic!("target out of view")
            };
            inst.set_real(&f_vrs, img.as_slice()).expect("set image");
            inst.do_step(t, h).expect("agent doStep");
            let mut v = [0.0; 6];
            inst.get_real(&v_vrs, &mut v).expect("get V");
            commands[ed.observer] = Vec6::from_column_slice(&v);
        }
        for (g, v) in poses.iter_mut().zip(&commands) {
            *g = g.compose(&exp_se3(&(v * h)));
        }
        sim.step().expect("step");
    }
    for (g, s) in poses.iter().zip(sim.poses()) {
        // The initial estimates pass through a rotation vector: close, not bitwise.
        assert!((g.p - s.p).amax() < 1e-9, "{g:?} vs {s:?}");
        assert!((g.r - s.r).amax() < 1e-9);
    }
}
