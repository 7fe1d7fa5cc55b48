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
    for c in &sim.controllers()[1..] {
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
    while !sim.is_done() {
        // Theorem 8 needs every R_ij > 0 (|θ_ij| < π/2) along the run.
        for e in sim.edge_errors() {
            max_rel = max_rel.max(e.rotation);
        }
        sim.step().unwrap();
    }
    assert!(
        max_rel < std::f64::consts::FRAC_PI_2,
        "max θ_ij = {max_rel}"
    );
    for e in 0..sim.metrics().edge_count() {
        let f = sim.metrics().edge_final(e).unwrap();
        assert!(f.rotation < 1e-3, "edge {e}: {} rad", f.rotation);
    }
    // Leaderless: every body (body 1 too) runs the law.
    assert!(sim
        .controllers()
        .iter()
        .all(|c| matches!(c.role(), visync_core::law::Role::Follower { .. })));
}

#[test]
fn dynamic_law_reaches_pose_synchronisation_and_r_vanishes() {
    let sim = run(model("ch5_dynamic_pose"));
    for e in 0..sim.metrics().edge_count() {
        let f = sim.metrics().edge_final(e).unwrap();
        assert!(f.position < 1e-2 && f.rotation < 1e-2, "edge {e}: {f:?}");
    }
    for c in &sim.controllers()[1..] {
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
    let c = &sim.controllers()[1];
    assert!(c.signals()[0].measured, "target not re-acquired by the end");
    let f = m.edge_final(0).unwrap();
    assert!(f.position < 0.05 && f.rotation < 1e-2, "{f:?}");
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
