//! Process faults in the core's twin (`Simulation::set_body_down`): a down
//! body is motionless and invisible, its controller frozen; a cold restart
//! rebuilds the observers from the frames of the rejoin step, never from
//! the truth (docs/protocol.md, "Process faults").

use visync_core::features::{relative_sensor_pose, Frame};
use visync_core::se3::{error_vector, Pose, Vec6};
use visync_core::sim::{capture, restart_estimates};
use visync_core::{Model, Simulation};

/// ch4_pose (5 bodies, 2 sees 1, 3 sees 2, 4 sees 2, 5 sees 3; observers
/// start at the truth) cut to `steps`.
fn ch4(steps: u64) -> Model {
    let path = format!("{}/../models/ch4_pose.toml", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).expect("scenario file");
    let mut m = Model::from_toml(&text, &path).expect("valid scenario");
    m.steps = steps;
    m
}

fn pose(sim: &Simulation, i: usize) -> [f64; 12] {
    sim.poses().nth(i).unwrap().to_array()
}

fn unmeasured(sim: &Simulation) -> Vec<u64> {
    (0..sim.metrics().edge_count())
        .map(|e| sim.metrics().unmeasured_steps(e))
        .collect()
}

#[test]
fn a_down_body_is_motionless_invisible_and_frozen_then_resumes_warm() {
    let mut sim = Simulation::new(ch4(300)).unwrap();
    for _ in 0..100 {
        sim.step().unwrap();
    }
    // Body 3 (index 2): edge 1 (3 sees 2) is its own, edge 3 (5 sees 3) looks at it.
    sim.set_body_down(2, true, false);
    let (p0, est0) = (pose(&sim, 2), sim.controller(2).estimates().to_vec());
    let others0: Vec<[f64; 12]> = [0, 1, 3, 4].iter().map(|&i| pose(&sim, i)).collect();
    for _ in 0..50 {
        sim.step().unwrap();
        assert_eq!(pose(&sim, 2), p0, "a down kinematic body does not move");
        assert_eq!(sim.controller(2).estimates(), &est0[..], "frozen observers");
        let s = sim.edge_signals();
        assert!(!s[1].measured && s[1].e_c == Vec6::zeros() && s[1].u == Vec6::zeros());
        assert!(!s[3].measured, "5 cannot see the down body 3");
        assert!(s[0].measured && s[2].measured);
    }
    // The others went on moving.
    let others: Vec<[f64; 12]> = [0, 1, 3, 4].iter().map(|&i| pose(&sim, i)).collect();
    assert!(others.iter().zip(&others0).all(|(a, b)| a != b));
    sim.set_body_down(2, false, false);
    sim.step().unwrap();
    assert_ne!(pose(&sim, 2), p0, "up again, it moves");
    assert_ne!(sim.controller(2).estimates(), &est0[..]);
    sim.run().unwrap();
    assert_eq!(unmeasured(&sim), [0, 50, 0, 50]);
}

#[test]
fn a_cold_restart_without_a_valid_frame_starts_from_the_desired_pose_not_the_truth() {
    let model = ch4(300);
    let mut sim = Simulation::new(model.clone()).unwrap();
    for _ in 0..100 {
        sim.step().unwrap();
    }
    // Bodies 2 and 3 down; 3 (which sees 2) comes back cold while 2 is still down.
    sim.set_body_down(1, true, false);
    sim.set_body_down(2, true, false);
    for _ in 0..20 {
        sim.step().unwrap();
    }
    sim.set_body_down(2, false, true);
    let g: Vec<Pose> = sim.poses().copied().collect();
    let cam = &model.bodies[2].camera;
    let truth = relative_sensor_pose(cam, &g[2], &g[1]);
    let desired = cam
        .sensor_pose()
        .inv_compose(&Pose::translation(model.edges[1].bias));
    // The scenario starts observers at the truth, which is far from desired here.
    assert!((truth.p - desired.p).norm() > 0.1);
    assert_eq!(
        restart_estimates(&model, 2, &[Frame::Invalid]),
        vec![desired]
    );
    sim.step().unwrap();
    let s = sim.controller(2).signals()[0];
    assert!(!s.measured);
    // g_c = g_d⁻¹ g_is ḡ = I at the desired pose: no control error.
    assert!(s.e_c.norm() < 1e-12, "e_c = {:?}", s.e_c);
}

#[test]
fn a_cold_restart_fits_the_pose_on_the_rejoin_frame() {
    let model = ch4(300);
    let mut sim = Simulation::new(model.clone()).unwrap();
    for _ in 0..100 {
        sim.step().unwrap();
    }
    sim.set_body_down(2, true, false);
    for _ in 0..20 {
        sim.step().unwrap();
    }
    sim.set_body_down(2, false, true);
    let k = sim.step_index();
    let g: Vec<Pose> = sim.poses().copied().collect();
    // The frame body 3 gets at the rejoin step, and the estimate fitted on it.
    let frame = capture(&model, 1, &g[2], &g[1], k);
    assert!(matches!(frame, Frame::Image(_)));
    let fitted = restart_estimates(&model, 2, &[frame])[0];
    let truth = relative_sensor_pose(&model.bodies[2].camera, &g[2], &g[1]);
    assert!((fitted.p - truth.p).norm() < 1e-6, "the fit converged");
    sim.step().unwrap();
    let s = sim.controller(2).signals()[0];
    assert!(s.measured);
    let sensor = model.bodies[2].camera.sensor_pose();
    let e_c =
        error_vector(&Pose::translation(model.edges[1].bias).inv_compose(&sensor.compose(&fitted)));
    assert!((s.e_c - e_c).norm() < 1e-12, "{:?} vs {:?}", s.e_c, e_c);
    // Warm (kept) estimates would have given another control error.
    let mut warm = Simulation::new(model).unwrap();
    for _ in 0..100 {
        warm.step().unwrap();
    }
    warm.set_body_down(2, true, false);
    for _ in 0..20 {
        warm.step().unwrap();
    }
    warm.set_body_down(2, false, false);
    warm.step().unwrap();
    assert!((warm.controller(2).signals()[0].e_c - s.e_c).norm() > 1e-6);
    assert_ne!(warm.fingerprint(), sim.fingerprint());
}
