//! Passivity identities of Lemmas 1–3 along short trajectories, with the
//! exact exponential steps the simulator uses.

use visync_core::se3::{error_vector, exp_se3, psi, sk_vee, Pose, Vec3, Vec6};

fn velocity(t: f64) -> Vec6 {
    Vec6::new(
        0.3 * t.cos(),
        -0.2,
        0.5 * t.sin(),
        0.4,
        -0.3 * t.cos(),
        0.2 + 0.1 * t,
    )
}

const H: f64 = 1e-5;

#[test]
fn lemma_1_rigid_body_motion_is_passive_from_v_to_e_i() {
    // ψ̇(g_wi) = V_wiᵀ e_i with e_i = [Rᵀp; sk(R)∨].
    let mut g = Pose::from_position_rotvec(Vec3::new(1.0, -2.0, 0.5), Vec3::new(0.3, 0.2, -0.4));
    for k in 0..2000 {
        let v = velocity(k as f64 * H);
        let e_i = {
            let p = g.r.transpose() * g.p;
            let s = sk_vee(&g.r);
            Vec6::new(p.x, p.y, p.z, s.x, s.y, s.z)
        };
        let next = g.compose(&exp_se3(&(v * H)));
        let rate = (psi(&next) - psi(&g)) / H;
        assert!(
            (rate - v.dot(&e_i)).abs() < 1e-4,
            "k {k}: {rate} vs {}",
            v.dot(&e_i)
        );
        g = next;
    }
}

#[test]
fn lemma_2_relative_motion_is_passive_from_v_to_minus_e_ij() {
    // With V_wj = 0: g_ij(k+1) = exp(−h V_wi) g_ij(k), ψ̇(g_ij) = −V_wiᵀ e_ij.
    let mut g_ij = Pose::from_position_rotvec(Vec3::new(2.0, 1.0, -1.0), Vec3::new(-0.2, 0.5, 0.1));
    for k in 0..2000 {
        let v = velocity(k as f64 * H);
        let next = exp_se3(&(v * -H)).compose(&g_ij);
        let rate = (psi(&next) - psi(&g_ij)) / H;
        let supply = -v.dot(&error_vector(&g_ij));
        assert!((rate - supply).abs() < 1e-4, "k {k}: {rate} vs {supply}");
        g_ij = next;
    }
}

#[test]
fn lemma_3_estimation_error_is_passive_from_u_to_minus_e_e() {
    // Observer step of design.md §5 with a static target: the left factor cancels
    // in g_ee = ḡ⁻¹ g and ψ̇(g_ee) = −u_eᵀ e_e.
    let mut truth = Pose::from_position_rotvec(Vec3::new(0.5, 0.2, 6.0), Vec3::new(0.1, -0.3, 0.2));
    let mut est = Pose::from_position_rotvec(Vec3::new(0.9, -0.1, 5.5), Vec3::new(0.3, -0.1, 0.0));
    let k_e = 3.0;
    let mut prev_psi = f64::INFINITY;
    for k in 0..2000 {
        let w = velocity(k as f64 * H);
        let g_ee = est.inv_compose(&truth);
        let e_e = error_vector(&g_ee);
        let u = e_e * k_e; // the passivity-based observer input
        let left = exp_se3(&(w * -H));
        let next_truth = left.compose(&truth);
        let next_est = left.compose(&est).compose(&exp_se3(&(u * H)));
        let next_ee = next_est.inv_compose(&next_truth);
        let rate = (psi(&next_ee) - psi(&g_ee)) / H;
        assert!((rate + u.dot(&e_e)).abs() < 1e-4, "k {k}");
        // With u = k_e e_e the storage strictly decreases (ψ̇ = −k_e‖e_e‖²).
        assert!(psi(&g_ee) < prev_psi);
        prev_psi = psi(&g_ee);
        truth = next_truth;
        est = next_est;
    }
}

#[test]
fn closed_loop_storage_decreases_for_a_static_leader() {
    // Pose law with V_d = 0 and oracle reconstruction: the thesis' storage
    // (proof of Theorem 5) Σ ψ(g_c) + ψ(g_ee), with the control error taken,
    // as in (4.1), on the ESTIMATE, g_c = g_dij⁻¹ g_is ḡ, and
    // g_ee = ḡ⁻¹ g_sj, must not increase along the run (checked step by
    // step up to O(h²)).
    let text = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/ch4_pose.toml"),
    )
    .unwrap();
    let mut m = visync_core::Model::from_toml(&text, "ch4_pose.toml").unwrap();
    m.law = visync_core::law::LawKind::Pose {
        v_d: Vec6::zeros(),
        feedforward: true,
    };
    m.leader = visync_core::motion::MotionProfile::constant(Vec6::zeros());
    m.reconstruction = visync_core::scenario::Reconstruction::Oracle;
    // Only the first edge: body 2 following the static leader.
    m.steps = 3000;
    let mut sim = visync_core::Simulation::new(m).unwrap();
    let storage = |sim: &visync_core::Simulation| {
        let poses: Vec<Pose> = sim.poses().copied().collect();
        let c = sim.controller(1);
        let e = &sim.model().edges[0];
        let g_ij = poses[1].inv_compose(&poses[0]);
        let est = c.estimates()[0];
        let g_c = Pose::translation(e.bias).inv_compose(&c.sensor_pose().compose(&est));
        let g_sj = c.sensor_pose().inv_compose(&g_ij);
        psi(&g_c) + psi(&est.inv_compose(&g_sj))
    };
    let mut prev = storage(&sim);
    for _ in 0..3000 {
        sim.step().unwrap();
        let now = storage(&sim);
        assert!(
            now <= prev + 1e-9,
            "storage rose from {prev} to {now} at step {}",
            sim.step_index()
        );
        prev = now;
    }
    assert!(prev < 1e-3);
}
