//! The thesis' simulation results, reproduced (design.md §8).

mod common;
use common::{load, run};
use visync_core::camera::Mirror;
use visync_core::scenario::Reconstruction;
use visync_core::Summary;

#[test]
fn ch4_pose_forms_by_1_5_s_and_aligns_by_2_s() {
    let sim = run(load("ch4_pose.toml"));
    let s = Summary::of(&sim, "inproc", 0.0);
    assert!(!s.diverged);
    assert_eq!(s.edges.len(), 4);
    for e in &s.edges {
        let p_settle = e.position_settle_s.unwrap();
        assert!(
            p_settle <= 1.5,
            "edge {}→{} position settles at {p_settle}",
            e.observer,
            e.target
        );
        assert!(
            e.rotation_settle_s <= 2.0,
            "edge {}→{} rotation settles at {}",
            e.observer,
            e.target,
            e.rotation_settle_s
        );
        assert!(e.final_position_error_m.unwrap() < 1e-6);
        assert!(e.final_rotation_error_rad < 1e-6);
        assert_eq!(e.unmeasured_steps, 0, "every frame is valid");
    }
}

#[test]
fn ch4_pose_is_marked_idealised_and_needs_the_unbounded_mirror() {
    let m = load("ch4_pose.toml");
    assert_eq!(
        m.idealisations(),
        ["unbounded_mirror", "observer_start_truth"]
    );
    // With the physical mirror the thesis' biases are not seen: at t = 0
    // edge 4→2 has feature points in the upward blind cone.
    let mut phys = m;
    for b in &mut phys.bodies {
        b.camera.mirror = Mirror::default();
    }
    let mut sim = visync_core::Simulation::new(phys).unwrap();
    sim.step().unwrap();
    // Edges by observer: 2→1, 3→2, 4→2, 5→3; 4→2 is the third.
    assert_eq!(
        sim.metrics().unmeasured_steps(2),
        1,
        "edge 4→2 imaged at t = 0"
    );
}

#[test]
fn ch4_pose_physical_converges_with_a_real_mirror() {
    let m = load("ch4_pose_physical.toml");
    assert!(m
        .bodies
        .iter()
        .all(|b| b.camera.mirror == Mirror::default()));
    // Nothing idealised: physical mirror, image reconstruction, observers
    // started from a pose fit on the first image.
    assert!(m.idealisations().is_empty(), "{:?}", m.idealisations());
    let s = Summary::of(&run(m), "inproc", 0.0);
    assert!(!s.diverged);
    assert_eq!(s.edges.len(), 4);
    for e in &s.edges {
        // Every frame valid: the physical mirror sees the whole run.
        assert_eq!(e.unmeasured_steps, 0, "edge {}→{}", e.observer, e.target);
        // Within the thesis' claims (formation near 1.5 s, orientations near 2 s).
        assert!(e.position_settle_s.unwrap() <= 1.5, "{e:?}");
        assert!(e.rotation_settle_s <= 2.0, "{e:?}");
        assert!(e.final_position_error_m.unwrap() < 1e-6, "{e:?}");
        assert!(e.final_rotation_error_rad < 1e-6, "{e:?}");
    }
}

/// Two bodies, the target static at `q` (m) in the follower's mirror frame,
/// the bias equal to the initial relative position (nothing moves).
fn two_bodies_with_target_at(q: [f64; 3]) -> visync_core::Model {
    let d2 = 2.0 * (0.0281f64.powi(2) + 0.0234f64.powi(2)).sqrt();
    let p = [q[0], q[1], q[2] + d2];
    let text = format!(
        r#"
name = "blind"
duration = 1.0
[law]
kind = "pose"
v_d = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
[defaults]
camera = {{ model = "panoramic" }}
features = [[0.0, 0.0, 0.1], [0.09428, 0.0, -0.03333], [-0.04714, 0.08165, -0.03333], [-0.04714, -0.08165, -0.03333]]
gains = {{ k_c = 1.0, k_e = 3.0 }}
[[bodies]]
id = 1
position = [{}, {}, {}]
[[bodies]]
id = 2
position = [0.0, 0.0, 0.0]
[[edges]]
observer = 2
target = 1
d = [{}, {}, {}]
"#,
        p[0], p[1], p[2], p[0], p[1], p[2]
    );
    visync_core::Model::from_toml(&text, "blind.toml").unwrap()
}

#[test]
fn by_default_the_blind_cone_is_never_imaged_and_the_horizon_always_is() {
    let (s25, c25) = 25f64.to_radians().sin_cos();
    // 25° off the mirror axis, 5 m away: every frame invalid, the observer coasts.
    let blind = run(two_bodies_with_target_at([5.0 * s25, 0.0, 5.0 * c25]));
    assert_eq!(blind.metrics().unmeasured_steps(0), blind.model().steps);
    // Near the horizon (5° above and below): every frame valid.
    for elev in [5f64, -5.0] {
        let (se, ce) = elev.to_radians().sin_cos();
        let seen = run(two_bodies_with_target_at([5.0 * ce, 0.0, 5.0 * se]));
        assert_eq!(seen.metrics().unmeasured_steps(0), 0, "{elev}°");
    }
}

#[test]
fn ch4_pose_literal_has_the_printed_laws_velocity_bias() {
    // The printed (4.6b) lacks the target-motion term: the estimate lags by
    // e_e = V_d / k_e in steady state (design.md §4). Oracle reconstruction
    // isolates the law from image effects.
    let mut model = load("ch4_pose_literal.toml");
    model.reconstruction = Reconstruction::Oracle;
    let v_d = match model.law {
        visync_core::law::LawKind::Pose { v_d, feedforward } => {
            assert!(!feedforward);
            v_d
        }
        _ => panic!("pose law expected"),
    };
    let k_e = model.bodies[1].gains.unwrap().k_e;
    let expected = v_d.norm() / k_e;
    let sim = run(model);
    let s = Summary::of(&sim, "inproc", 0.0);
    for e in &s.edges {
        let err = e.final_position_error_m.unwrap();
        assert!(
            (err - expected).abs() <= 0.02 * expected,
            "edge {}→{}: {err} vs ‖V_d‖/k_e = {expected}",
            e.observer,
            e.target
        );
    }
    // And the corrected observer removes it.
    let mut ff = load("ch4_pose.toml");
    ff.reconstruction = Reconstruction::Oracle;
    let s = Summary::of(&run(ff), "inproc", 0.0);
    assert!(s
        .edges
        .iter()
        .all(|e| e.final_position_error_m.unwrap() < 1e-6));
}

#[test]
fn ch3_both_gains_synchronise_by_25_s_and_gain_b_tracks_better() {
    let a = Summary::of(&run(load("ch3_attitude_gain_a.toml")), "inproc", 0.0);
    let b = Summary::of(&run(load("ch3_attitude_gain_b.toml")), "inproc", 0.0);
    for s in [&a, &b] {
        assert!(!s.diverged);
        for e in &s.edges {
            assert!(
                e.rotation_settle_s <= 25.0,
                "{}: edge {}→{} settles at {}",
                s.scenario,
                e.observer,
                e.target,
                e.rotation_settle_s
            );
            assert!(e.final_position_error_m.is_none());
        }
    }
    assert!(
        b.l2_error_norm < a.l2_error_norm,
        "Gain B {} vs Gain A {}",
        b.l2_error_norm,
        a.l2_error_norm
    );
}

#[test]
fn ch4_experiment_gain_a_tracks_better_than_gain_b() {
    let a = Summary::of(&run(load("ch4_experiment_gain_a.toml")), "inproc", 0.0);
    let b = Summary::of(&run(load("ch4_experiment_gain_b.toml")), "inproc", 0.0);
    assert!(a.l2_error_norm < b.l2_error_norm);
    // Planar projection: everything stays in the plane z = 0 and rotates about z only.
    for body in &a.bodies {
        assert!(body.position[2].abs() < 1e-12);
        assert!(body.rotation_vector[0].abs() < 1e-12 && body.rotation_vector[1].abs() < 1e-12);
    }
}

#[test]
fn ch3_experiment_synchronises_in_the_plane() {
    let s = Summary::of(&run(load("ch3_experiment.toml")), "inproc", 0.0);
    assert!(!s.diverged);
    for e in &s.edges {
        assert!(e.final_rotation_error_rad < 1f64.to_radians());
    }
}

#[test]
fn runs_are_deterministic() {
    let a = run(load("ch4_pose.toml")).fingerprint();
    let b = run(load("ch4_pose.toml")).fingerprint();
    assert_eq!(a, b);
    assert_eq!(a.len(), 64);
    // And the fingerprint does see the state: a different gain changes it.
    let mut m = load("ch4_pose.toml");
    m.bodies[2].gains.as_mut().unwrap().k_c += 1e-9;
    assert_ne!(run(m).fingerprint(), a);
}

#[test]
fn pixel_noise_is_reproducible_and_seed_dependent() {
    let mut m = load("ch4_pose.toml");
    m.noise.pixel_std = 0.01;
    m.noise.seed = 7;
    let a = run(m.clone()).fingerprint();
    assert_eq!(a, run(m.clone()).fingerprint());
    m.noise.seed = 8;
    assert_ne!(a, run(m).fingerprint());
}

#[test]
fn pose_fit_start_matches_truth_start_on_noise_free_images() {
    let mut m = load("ch4_pose.toml");
    m.observer_start = visync_core::scenario::ObserverStart::PoseFit;
    let sim = visync_core::Simulation::new(m).unwrap();
    let truth = visync_core::Simulation::new(load("ch4_pose.toml")).unwrap();
    for (a, b) in sim.controllers().zip(truth.controllers()) {
        for (ga, gb) in a.estimates().iter().zip(b.estimates()) {
            assert!((ga.p - gb.p).norm() < 1e-7 && (ga.r - gb.r).norm() < 1e-7);
        }
    }
}

#[test]
fn divergence_is_detected_and_reported() {
    let mut m = load("ch4_pose.toml");
    m.metrics.divergence_bound = 5.0; // the initial ‖x‖ exceeds it
    let mut sim = visync_core::Simulation::new(m).unwrap();
    let err = sim.run().unwrap_err();
    assert!(err.to_string().contains("divergence bound"), "{err}");
    assert!(Summary::of(&sim, "inproc", 0.0).diverged);
}
