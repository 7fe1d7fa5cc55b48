//! The certified κ against the thesis' figures (design.md §7).

use visync_core::gains::{analyse, certificate_conditions, certificate_kappa, Network};
use visync_core::Model;

fn net(name: &str) -> Network {
    let path = format!("{}/../models/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap();
    Network::from_model(&Model::from_toml(&text, &path).unwrap()).unwrap()
}

#[test]
fn chapter_3_gain_a_and_b_certify_at_most_the_thesis_values() {
    for (name, thesis) in [("ch3_attitude_gain_a", 2.00), ("ch3_attitude_gain_b", 0.49)] {
        let n = net(name);
        let a = analyse(&n, 0.5);
        let k = a.kappa.expect("certified");
        assert!(k <= thesis, "{name}: κ = {k} > thesis {thesis}");
        // The reported κ is the one its certificate gives, conditions re-checked.
        let c = a.certificate.unwrap();
        assert!(certificate_conditions(&n, &c)
            .iter()
            .flatten()
            .all(|c| c.holds()));
        assert_eq!(certificate_kappa(&n, &c), Some(k));
        // The printed (3.17) form is consistent with the thesis' numbers.
        assert!(a.thesis.kappa_printed.unwrap() <= thesis);
    }
}

#[test]
fn gain_b_tracks_better_than_gain_a_by_the_certificate() {
    let ka = analyse(&net("ch3_attitude_gain_a"), 0.5).kappa.unwrap();
    let kb = analyse(&net("ch3_attitude_gain_b"), 0.5).kappa.unwrap();
    assert!(kb < ka);
}

#[test]
fn chapter_4_experiment_values_are_reported() {
    let a = analyse(&net("ch4_experiment_gain_a"), 0.5);
    let b = analyse(&net("ch4_experiment_gain_b"), 0.5);
    // Gain A satisfies the decoded (4.16) at ε = 0.5; Gain B does not
    // (body 3: (k_c − ε) = 0), yet a weighted certificate exists.
    assert!(a.thesis.kappa_corrected.is_some());
    assert!(b.thesis.kappa_corrected.is_none());
    let (ka, kb) = (a.kappa.unwrap(), b.kappa.unwrap());
    assert!(ka <= 2.70 && ka < kb, "κ_A = {ka}, κ_B = {kb}");
}

#[test]
fn synthesised_gains_certify_the_target() {
    let n = net("ch3_attitude_gain_a");
    let (n2, c2, k2) = visync_core::gains::synthesize(&n, 0.5, 0.3).unwrap();
    assert!(k2 <= 0.3);
    assert_eq!(certificate_kappa(&n2, &c2), Some(k2));
}

// ------------------------------------------------ the bracket κ_lower ≤ κ ≤ κ_thesis

use visync_core::gains::{initial_storage, storage_bounds};
use visync_core::law::LawKind;
use visync_core::linearised::{kappa_lower, linearise, Linearised, Peak};
use visync_core::motion::{Harmonic, MotionProfile, Segment, Signal};
use visync_core::se3::Vec6;

fn model(name: &str) -> Model {
    let path = format!("{}/../models/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap();
    Model::from_toml(&text, &path).unwrap()
}

/// The models the analysis applies to: (3.1), or (4.1) with V_d = 0, one
/// edge per follower (Assumption 1), no potentials.
const ANALYSED: [&str; 6] = [
    "ch3_attitude_gain_a",
    "ch3_attitude_gain_b",
    "ch3_experiment",
    "ch4_experiment_gain_a",
    "ch4_experiment_gain_b",
    "ch5_fov_switching",
];

#[test]
fn every_model_is_bracketed_or_refused() {
    let dir = format!("{}/../models", env!("CARGO_MANIFEST_DIR"));
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| {
            let p = e.unwrap().path();
            (p.extension()? == "toml").then(|| p.file_stem().unwrap().to_string_lossy().into())
        })
        .collect();
    names.sort();
    let mut analysed = vec![];
    for name in &names {
        let m = model(name);
        match Network::from_model(&m) {
            Ok(n) => {
                let a = analyse(&n, 0.5);
                let lower = kappa_lower(&n).expect("a linearisation").gain;
                let k = a.kappa.unwrap_or_else(|| panic!("{name}: no certificate"));
                assert!(
                    lower > 0.0 && lower <= k,
                    "{name}: κ_lower = {lower} > κ = {k}"
                );
                if let Some(kt) = a.thesis.kappa_printed {
                    assert!(k <= kt, "{name}: κ = {k} > κ_thesis = {kt}");
                }
                if let Some(kq) = a.thesis.kappa_corrected {
                    assert!(k <= kq, "{name}: κ = {k} > κ_thesis_with_q = {kq}");
                }
                analysed.push(name.as_str());
            }
            Err(e) => assert!(!ANALYSED.contains(&name.as_str()), "{name}: {e}"),
        }
    }
    assert_eq!(analysed, ANALYSED);
}

#[test]
fn pose_scenarios_with_a_target_velocity_are_refused_not_misanalysed() {
    let e = Network::from_model(&model("ch4_pose")).unwrap_err().0;
    assert!(
        e.contains("law.v_d = [0.707, 0, 0.707") && e.contains("feed-forward"),
        "{e}"
    );
    let e = Network::from_model(&model("ch4_pose_literal"))
        .unwrap_err()
        .0;
    assert!(e.contains("as printed") && e.contains("‖V_d‖/k_e"), "{e}");
    // The refusal is about V_d alone: the same network with V_d = 0 is (4.1).
    let mut m = model("ch4_pose");
    m.law = LawKind::Pose {
        v_d: Vec6::zeros(),
        feedforward: true,
    };
    let n = Network::from_model(&m).unwrap();
    assert!(kappa_lower(&n).unwrap().gain <= analyse(&n, 0.5).kappa.unwrap());
}

#[test]
fn the_thesis_values_satisfy_the_decoded_conditions_except_ch4_gain_b() {
    // κ_i is free above its infimum, so the decoding gives the smallest
    // value the thesis could have reported; its figures must not be below.
    for (name, thesis) in [
        ("ch3_attitude_gain_a", 2.00),
        ("ch3_attitude_gain_b", 0.49),
        ("ch4_experiment_gain_a", 2.70),
    ] {
        let kt = analyse(&net(name), 0.5).thesis.kappa_printed.unwrap();
        assert!(kt <= thesis, "{name}: κ_thesis = {kt} > {thesis}");
    }
    // ch. 3: just below the thesis (κ_i a little above the infimum).
    let ka = analyse(&net("ch3_attitude_gain_a"), 0.5)
        .thesis
        .kappa_printed
        .unwrap();
    assert!(ka > 0.9 * 2.00, "{ka}");
    // 18.10: the decoded (4.16) fails for body 3 (k_c3 = ε) and body 2.
    let b = analyse(&net("ch4_experiment_gain_b"), 0.5);
    assert!(b.thesis.kappa_printed.is_none());
    let ids: Vec<u32> = b
        .thesis
        .violations()
        .iter()
        .map(|(i, _)| b.network.nodes[*i].id)
        .collect();
    assert!(ids.contains(&3) && ids.contains(&2), "{ids:?}");
}

#[test]
fn kappa_lower_is_the_hinf_norm_by_the_bounded_real_lemma() {
    // Above ‖G‖∞ the Hamiltonian has no imaginary eigenvalue, below it has:
    // the sweep found the supremum, not just some frequency.
    for name in ANALYSED {
        let n = net(name);
        let p = kappa_lower(&n).unwrap();
        let l = linearise(&n);
        assert!(
            l.hamiltonian_has_imaginary_eigenvalue(p.gain * (1.0 - 1e-3)),
            "{name}: nothing below {}",
            p.gain
        );
        assert!(
            !l.hamiltonian_has_imaginary_eigenvalue(p.gain * (1.0 + 1e-3)),
            "{name}: ‖G‖∞ above {}",
            p.gain
        );
    }
}

/// `‖x‖_L2/‖d‖_L2` of the linear system from x(0) = 0 with the peak's
/// sinusoid `d = Re(v e^{jωt})`, RK4 over [0, t_end].
fn linear_response_gain(l: &Linearised, p: &Peak, t_end: f64, dt: f64) -> f64 {
    use nalgebra::DVector;
    let d = |t: f64| -> DVector<f64> {
        let (c, s) = ((p.omega * t).cos(), (p.omega * t).sin());
        DVector::from_fn(l.m, |k, _| p.dir_re[k] * c - p.dir_im[k] * s)
    };
    let f = |t: f64, x: &DVector<f64>| &l.a * x + &l.b * d(t);
    let mut x = DVector::zeros(l.states());
    let (mut xx, mut dd) = (0.0, 0.0);
    let steps = (t_end / dt).ceil() as usize;
    for k in 0..steps {
        let t = k as f64 * dt;
        // Trapezoid on the sampled integrands.
        let k1 = f(t, &x);
        let k2 = f(t + dt / 2.0, &(&x + &k1 * (dt / 2.0)));
        let k3 = f(t + dt / 2.0, &(&x + &k2 * (dt / 2.0)));
        let k4 = f(t + dt, &(&x + &k3 * dt));
        let x1 = &x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (dt / 6.0);
        xx += 0.5 * (x.norm_squared() + x1.norm_squared()) * dt;
        dd += 0.5 * (d(t).norm_squared() + d(t + dt).norm_squared()) * dt;
        x = x1;
    }
    (xx / dd).sqrt()
}

#[test]
fn the_linearised_loop_driven_at_the_peak_approaches_kappa_lower_from_below() {
    for name in ["ch3_attitude_gain_a", "ch4_experiment_gain_a"] {
        let n = net(name);
        let p = kappa_lower(&n).unwrap();
        let l = linearise(&n);
        let (lo, hi) = visync_core::linearised::gains_scale(&n);
        // A peak at (or next to) ω = 0 is driven by a constant; else 20
        // periods average the oscillation of ‖x‖² to within 0.5 %. 200 slow
        // time constants make the transient's share small.
        let t_end = if p.omega < 0.1 * lo {
            200.0 / lo
        } else {
            (200.0 / lo).max(20.0 * 2.0 * std::f64::consts::PI / p.omega)
        };
        let g = linear_response_gain(&l, &p, t_end, 0.1 / hi);
        // From x(0) = 0 a causal system's truncated gain is at most ‖G‖∞;
        // over a long horizon it reaches it (the transient fades).
        assert!(g <= p.gain * (1.0 + 1e-6), "{name}: {g} > {}", p.gain);
        assert!(g >= 0.97 * p.gain, "{name}: {g} ≪ {}", p.gain);
    }
}

#[test]
fn the_simulated_loop_driven_at_the_peak_approaches_kappa_lower() {
    // The nonlinear, sampled, image-reconstructed loop the scenario runs,
    // started synchronised (x(0) = 0), with a small leader angular velocity
    // at the peak frequency and direction: the measured gain meets the
    // linearisation's, so κ_lower is a property of this loop.
    let mut m = model("ch3_attitude_gain_a");
    for b in &mut m.bodies {
        b.initial = visync_core::se3::Pose::new(visync_core::se3::Mat3::identity(), b.initial.p);
    }
    let n = Network::from_model(&m).unwrap();
    let p = kappa_lower(&n).unwrap();
    let amp = 0.02;
    let mut velocity: [Signal; 6] = std::array::from_fn(|_| Signal::constant(0.0));
    velocity[2] = Signal::constant(1.0);
    for (k, sig) in velocity[3..].iter_mut().enumerate() {
        *sig = Signal {
            c: 0.0,
            terms: vec![Harmonic {
                a: -amp * p.dir_im[k],
                b: amp * p.dir_re[k],
                w: p.omega,
            }],
        };
    }
    m.leader = MotionProfile {
        segments: vec![Segment {
            start: 0.0,
            velocity,
        }],
    };
    m.steps = 40_000;
    let mut sim = visync_core::Simulation::new(m.clone()).unwrap();
    sim.run().unwrap();
    let d2: f64 = (0..m.steps)
        .map(|k| {
            let v = m.leader.at(m.time(k));
            (v[3] * v[3] + v[4] * v[4] + v[5] * v[5]) * m.h
        })
        .sum();
    let g = sim.metrics().l2_error_norm() / d2.sqrt();
    assert!(
        g <= 1.01 * p.gain && g >= 0.95 * p.gain,
        "measured {g}, κ_lower {}",
        p.gain
    );
}

// ------------------------------------------ the dissipation inequality from x(0) ≠ 0

#[test]
fn the_thesis_initial_state_is_bounded_by_kappa_and_the_initial_storage() {
    // ‖x‖²_L2 ≤ κ²‖ω_w1‖²_L2 + U(0) (docs/gains.md §8), from the thesis'
    // initial attitudes; κ alone does not bound it (Gain B: 0.85 > 0.49).
    for name in ["ch3_attitude_gain_a", "ch3_attitude_gain_b"] {
        let m = model(name);
        let n = Network::from_model(&m).unwrap();
        let a = analyse(&n, 0.5);
        let u0 = initial_storage(&m, &n).unwrap();
        // The thesis starts the bodies at different attitudes: U(0) > 0.
        assert!(
            u0.iter().all(|u| *u >= 0.0) && u0.iter().any(|u| *u > 0.1),
            "{u0:?}"
        );
        let bounds = storage_bounds(&a, &u0);
        assert!(!bounds.is_empty());
        let mut sim = visync_core::Simulation::new(m.clone()).unwrap();
        sim.run().unwrap();
        let d2: f64 = (0..m.steps)
            .map(|k| {
                let v = m.leader.at(m.time(k));
                (v[3] * v[3] + v[4] * v[4] + v[5] * v[5]) * m.h
            })
            .sum();
        let x = sim.metrics().l2_error_norm();
        let best = bounds
            .iter()
            .map(|b| b.bound(d2.sqrt()))
            .fold(f64::INFINITY, f64::min);
        assert!(x <= best, "{name}: ‖x‖_L2 = {x} > {best}");
        // The storage term is what makes it hold: κ‖w‖ alone is below ‖x‖.
        assert!(x > a.kappa.unwrap() * d2.sqrt(), "{name}");
    }
}
