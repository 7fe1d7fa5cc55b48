//! Chapter 5 laws on the scenario files in models/ (design.md §4, §8).

use visync_core::se3::{Pose, Vec3};
use visync_core::{Model, Simulation};

fn model(name: &str) -> Model {
    let path = format!("{}/../models/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).expect("scenario file");
    Model::from_toml(&text, &path).expect("valid scenario")
}

fn run(m: Model) -> Simulation {
    let mut sim = Simulation::new(m).expect("builds");
    sim.run().expect("does not diverge");
    sim
}

#[test]
fn ch5_2_velocity_estimates_converge_to_the_leaders_and_attitudes_synchronise() {
    let m = model("ch5_velocity_observer");
    let t_end = m.time(m.steps);
    let sim = run(m);
    // Leader v(t) = (0.5 cos 2t, 0, 1).
    let v1 = Vec3::new(0.5 * (2.0 * t_end).cos(), 0.0, 1.0);
    for c in sim.controllers().skip(1) {
        let vbar = c.velocity_estimate().expect("followers run the observer");
        assert!((vbar - v1).norm() < 1e-2, "v̄ = {vbar:?}, leader {v1:?}");
    }
    for e in 0..sim.metrics().edge_count() {
        let f = sim.metrics().edge_final(e).unwrap();
        assert!(
            f.rotation < 1f64.to_radians(),
            "edge {e}: {} rad",
            f.rotation
        );
    }
}

#[test]
fn ring_synchronises_under_theorem_8s_conditions() {
    let mut sim = Simulation::new(model("ch5_ring")).unwrap();
    let mut max_rel = 0.0f64;
    let (mut max_est, mut max_re) = (0.0f64, 0.0f64);
    // R > 0 (positive definite symmetric part) ⇔ rotation angle < π/2.
    let angle = |r: &visync_core::se3::Mat3| ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos();
    while !sim.is_done() {
        // Theorem 8 needs R_ij > 0, R̄_ij > 0 and R_e > 0 along the run.
        for e in sim.edge_errors() {
            max_rel = max_rel.max(e.rotation);
        }
        let poses: Vec<Pose> = sim.poses().copied().collect();
        for (e, ed) in sim.model().edges.iter().enumerate() {
            let c = sim.controller(ed.observer);
            let k = sim
                .model()
                .edges_of(ed.observer)
                .position(|(idx, _)| idx == e)
                .unwrap();
            let est = c.estimates()[k];
            // R̄_ij: rotation of g_is ḡ; R_e: rotation of ḡ⁻¹ g_sj.
            max_est = max_est.max(angle(&c.sensor_pose().compose(&est).r));
            let g_sj = c
                .sensor_pose()
                .inv_compose(&poses[ed.observer].inv_compose(&poses[ed.target]));
            max_re = max_re.max(angle(&est.inv_compose(&g_sj).r));
        }
        sim.step().unwrap();
    }
    let half_pi = std::f64::consts::FRAC_PI_2;
    assert!(max_rel < half_pi, "max θ_ij = {max_rel}");
    assert!(max_est < half_pi, "max θ̄_ij = {max_est}");
    assert!(max_re < half_pi, "max θ_e = {max_re}");
    assert_eq!(
        (0..sim.metrics().edge_count())
            .map(|e| sim.metrics().unmeasured_steps(e))
            .sum::<u64>(),
        0,
        "every frame valid with the physical mirror"
    );
    for e in 0..sim.metrics().edge_count() {
        let f = sim.metrics().edge_final(e).unwrap();
        assert!(f.rotation < 1e-3, "edge {e}: {} rad", f.rotation);
    }
    // Leaderless: every body (body 1 too) runs the law.
    assert!(sim
        .controllers()
        .all(|c| matches!(c.role(), visync_core::law::Role::Follower { .. })));
}

#[test]
fn dynamic_law_reaches_pose_synchronisation_and_r_vanishes() {
    let sim = run(model("ch5_dynamic_pose"));
    for e in 0..sim.metrics().edge_count() {
        let f = sim.metrics().edge_final(e).unwrap();
        assert!(f.position < 1e-2 && f.rotation < 1e-2, "edge {e}: {f:?}");
    }
    for c in sim.controllers().skip(1) {
        let r = c.velocity_error().expect("dynamic followers report r_i");
        assert!(r.norm() < 1e-3, "r = {r:?}");
    }
    // The followers really are Newton–Euler bodies: they started at rest.
    assert!(sim.plant_velocities()[1..].iter().all(|v| v.is_some()));
}

#[test]
fn collision_potential_keeps_the_distance_above_r_c_and_is_needed() {
    let m = model("ch5_collision");
    let r_c = m.avoidance.expect("scenario sets avoidance").r_c;
    let with = run(m.clone());
    let mut bare = m;
    bare.avoidance = None;
    let without = run(bare);
    let d_with = with.metrics().min_edge_distance();
    let d_without = without.metrics().min_edge_distance();
    assert!(
        d_with > r_c,
        "with potentials: min distance {d_with} ≤ r_c = {r_c}"
    );
    assert!(
        d_without < r_c,
        "without: min distance {d_without} ≥ r_c = {r_c}"
    );
}

#[test]
fn fov_limited_camera_loses_and_regains_the_target() {
    let sim = run(model("ch5_fov_switching"));
    let m = sim.metrics();
    assert!(
        m.unmeasured_steps(0) > 100,
        "the target never left the view"
    );
    let c = sim.controller(1);
    assert!(c.signals()[0].measured, "target not re-acquired by the end");
    let f = m.edge_final(0).unwrap();
    assert!(f.position < 0.05 && f.rotation < 1e-2, "{f:?}");
}

#[test]
fn visibility_potential_keeps_the_target_in_view_and_is_needed() {
    // (5.21)/(5.22): the same run with and without the visibility potential.
    let m = model("ch5_visibility");
    assert!(m.avoidance.and_then(|a| a.chi_m).is_some());
    let half_fov = m.bodies[1].camera.fov_half_angle.unwrap();
    let mut sim = Simulation::new(m.clone()).unwrap();
    let mut max_chi = 0.0f64;
    while !sim.is_done() {
        let poses: Vec<Pose> = sim.poses().copied().collect();
        let c = sim.controller(1);
        let truth = c
            .sensor_pose()
            .inv_compose(&poses[1].inv_compose(&poses[0]));
        max_chi = max_chi.max(visync_core::potentials::view_angle(&truth.p));
        sim.step().unwrap();
    }
    assert_eq!(
        sim.metrics().unmeasured_steps(0),
        0,
        "target lost with (5.21)"
    );
    assert!(max_chi < half_fov, "max χ = {max_chi} rad");
    let f = sim.metrics().edge_final(0).unwrap();
    assert!(f.position < 0.05 && f.rotation < 1e-2, "{f:?}");
    let mut bare = m;
    bare.avoidance = None;
    let without = run(bare);
    assert!(
        without.metrics().unmeasured_steps(0) > 1000,
        "the target never left the view without (5.21)"
    );
}

#[test]
fn visibility_potential_is_refused_where_the_mirror_is_blind() {
    // (5.21) steers the target to the sensor z axis; for a panoramic camera
    // that is the mirror axis, which the physical mirror never images.
    let path = format!(
        "{}/../models/ch5_visibility.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    let text = std::fs::read_to_string(&path).unwrap().replace(
        r#"camera = { model = "pinhole", lambda = 1.0, fov_deg = 50.0 }"#,
        r#"camera = { model = "panoramic" }"#,
    );
    let err = Model::from_toml(&text, "vis.toml").unwrap_err();
    assert_eq!(err.field, "law.avoidance.chi_m_deg", "{err}");
    assert!(err.reason.contains("blind cone"), "{err}");
    assert!(err.reason.contains("body 2"), "{err}");
    // The unbounded (idealised) mirror images the axis region: accepted.
    let unbounded = text.replace(
        r#"model = "panoramic" }"#,
        r#"model = "panoramic", mirror = "unbounded" }"#,
    );
    assert!(Model::from_toml(&unbounded, "vis.toml").is_ok());
}

#[test]
fn scenario_validation_checks_assumption_2_for_the_ring() {
    let path = format!("{}/../models/ch5_ring.toml", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap();
    let bad = text.replacen("observer = 1\ntarget = 4", "observer = 1\ntarget = 3", 1);
    let err = Model::from_toml(&bad, "ring.toml").unwrap_err();
    assert_eq!(err.field, "edges");
    assert!(err.reason.contains("Assumption 2"), "{err}");
    let no_k = text.replacen("k = 3.0", "", 1);
    let err = Model::from_toml(&no_k, "ring.toml").unwrap_err();
    assert_eq!(err.field, "law.k");
}

#[test]
fn dynamic_law_requires_follower_dynamics() {
    let path = format!(
        "{}/../models/ch5_dynamic_pose.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    let text = std::fs::read_to_string(&path).unwrap();
    let bad = text.replacen(
        "dynamics = { mass = 2.0, inertia = [0.10, 0.12, 0.15] }",
        "",
        1,
    );
    let err = Model::from_toml(&bad, "dyn.toml").unwrap_err();
    assert_eq!(err.field, "bodies[1].dynamics");
    let neg = text.replacen("mass = 2.0", "mass = -2.0", 1);
    assert_eq!(
        Model::from_toml(&neg, "dyn.toml").unwrap_err().field,
        "bodies[1].dynamics.mass"
    );
}

/// Start synchronised (x(0) = 0, so δ = 0), disturb with the leader's
/// velocity profile, and compare ‖x‖_L2 / ‖d‖_L2 with the certified κ.
fn empirical_gain(mut m: Model, attitude: bool) -> (f64, f64) {
    let net = visync_core::gains::Network::from_model(&m).unwrap();
    let kappa = visync_core::gains::analyse(&net, 0.5)
        .kappa
        .expect("certified");
    // Synchronised start: every follower at its desired pose w.r.t. its target.
    let order: Vec<usize> = (1..m.bodies.len()).collect();
    for &i in &order {
        let (_, e) = m.edges_of(i).next().map(|(k, e)| (k, *e)).unwrap();
        let target = m.bodies[e.target].initial;
        m.bodies[i].initial = if attitude {
            Pose::new(target.r, m.bodies[i].initial.p)
        } else {
            target.compose(&Pose::translation(-e.bias))
        };
    }
    let h = m.h;
    let steps = m.steps;
    let leader = m.leader.clone();
    let sim = run(m);
    let d2: f64 = (0..steps)
        .map(|k| {
            let v = leader.at(k as f64 * h);
            let d = if attitude {
                Vec3::new(v[3], v[4], v[5]).norm_squared()
            } else {
                v.norm_squared()
            };
            d * h
        })
        .sum();
    let ratio = sim.metrics().l2_error_norm() / d2.sqrt();
    eprintln!(
        "{}: ‖x‖_L2/‖d‖_L2 = {ratio:.4}, certified κ = {kappa:.4}",
        sim.model().name
    );
    (ratio, kappa)
}

#[test]
fn empirical_l2_gain_of_the_attitude_law_is_below_the_certified_kappa() {
    let (ratio, kappa) = empirical_gain(model("ch3_attitude_gain_a"), true);
    assert!(
        ratio > 0.0 && ratio <= kappa,
        "‖x‖/‖ω_w1‖ = {ratio}, κ = {kappa}"
    );
}

#[test]
fn empirical_l2_gain_of_the_pose_law_is_below_the_certified_kappa() {
    let (ratio, kappa) = empirical_gain(model("ch4_experiment_gain_a"), false);
    assert!(
        ratio > 0.0 && ratio <= kappa,
        "‖x‖/‖V_w1‖ = {ratio}, κ = {kappa}"
    );
}
