//! Import both FMUs with the Rust `fmi` crate (the importer side of the
//! same C API) and check them against the core run in-process.

use fmi::fmi2::import::Fmi2Import;
use fmi::fmi2::instance::{CoSimulation, Common};
use fmi::traits::FmiImport;
use std::path::{Path, PathBuf};
use visync_core::features::render;
use visync_core::se3::{exp_se3, Pose, Vec6};
use visync_core::sim::initial_estimates;
use visync_core::{Model, Simulation};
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
fn network_fmu_imported_with_fmi_crate_equals_the_in_process_simulation() {
    let dir = tempfile::tempdir().expect("tmp");
    let (text, model) = ch4();
    let import: Fmi2Import = fmi::import::from_path(write_network(dir.path(), &text, &model))
        .expect("import network FMU");
    assert_eq!(
        import.model_description().guid,
        visync_fmu::network_description(&model).1
    );
    let mut inst = import
        .instantiate_cs("net", false, true)
        .expect("instantiate");
    inst.setup_experiment(None, 0.0, None).expect("setup");
    inst.enter_initialization_mode().expect("enter init");
    inst.exit_initialization_mode().expect("exit init");

    let (_, layout) = visync_fmu::network::table(&model);
    let n = model.bodies.len();
    let vrs: Vec<u32> = (0..6 * n as u32).map(|k| layout.bodies + k).collect();
    let mut sim = Simulation::new(model.clone()).expect("sim");
    let h = model.h;
    // 300 steps as 100 communication steps of 3 h, then a state round trip.
    let mut k = 0u64;
    for _ in 0..100 {
        inst.do_step(k as f64 * h, 3.0 * h, true).expect("doStep");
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
    // Bit for bit: the FMU runs the same Simulation::step.
    assert_eq!(got, want);

    let state = inst.get_fmu_state().expect("get state");
    let bytes = inst.serialize_fmu_state(&state).expect("serialize");
    inst.do_step(k as f64 * h, 10.0 * h, true).expect("doStep");
    let mut after = vec![0.0; vrs.len()];
    inst.get_real(&vrs, &mut after).expect("get");
    let restored = inst.deserialize_fmu_state(&bytes).expect("deserialize");
    let _ = inst.set_fmu_state(&restored);
    inst.do_step(k as f64 * h, 10.0 * h, true)
        .expect("doStep after restore");
    let mut again = vec![0.0; vrs.len()];
    inst.get_real(&vrs, &mut again).expect("get");
    assert_eq!(after, again);
    assert_ne!(after, got);
}

#[test]
fn agent_fmus_imported_with_fmi_crate_close_the_ch4_loop() {
    let dir = tempfile::tempdir().expect("tmp");
    let (_, model) = ch4();
    let import: Fmi2Import =
        fmi::import::from_path(write_agent(dir.path())).expect("import agent FMU");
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
        let mut inst = import
            .instantiate_cs(&format!("agent{e}"), false, true)
            .expect("instantiate");
        inst.setup_experiment(None, 0.0, None).expect("setup");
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
        inst.set_boolean(&[l.feedforward, l.valid], &[ff as i32, 1])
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
            inst.do_step(t, h, true).expect("agent doStep");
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
