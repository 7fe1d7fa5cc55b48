//! Bit-identical results: the final-state digest of every shipped model is
//! pinned (a change of any operation's order changes it), and the thread
//! count of a step changes no bit (design.md §5).

mod common;
use common::{load, models_dir};
use visync_core::metrics::Metrics;
use visync_core::{Model, Simulation};

/// `final_state_sha256` of every model in models/, as of the commit that
/// introduced the fused reconstruction (which had to leave them unchanged).
const PINNED: [(&str, &str); 14] = [
    (
        "ch3_attitude_gain_a.toml",
        "6c664cabe05d2881af06f32f8458a10fbd40624cbc81d13c4ff758e8318d4a80",
    ),
    (
        "ch3_attitude_gain_b.toml",
        "b92a7821ec8ad303eaf4bf233f0fc860fa07db57916ac785a66b830704db88a7",
    ),
    (
        "ch3_experiment.toml",
        "28ff53a0bb16517136c40d1bf684b348de365d4976e8637402a1f9ac709aca14",
    ),
    (
        "ch4_experiment_gain_a.toml",
        "1a1867ffbb303d263bf0aac0802583ca5839e2ce46c106b0fb43f673f1c71cfe",
    ),
    (
        "ch4_experiment_gain_b.toml",
        "97e6b2466329a6e13b4b8da71532c5d829dc21edf286cc4dafccd07f0a9171e3",
    ),
    (
        "ch4_pose.toml",
        "66581173a0c8b8c8ef75667ce4057f9481118a3edb973f4cfa91e38532bb6cea",
    ),
    (
        "ch4_pose_literal.toml",
        "e9e16c89153f20371e3ff307fd2d14ad24f2484df6956fd963f602c454125379",
    ),
    (
        "ch4_pose_physical.toml",
        "48325252d272412bfa258ffea50a6af203ba3daacda95bfd42cc434000a534a6",
    ),
    (
        "ch5_collision.toml",
        "96be9a9b4073270a0221085a0b33db27cfe72c12ff4cf8b3afe4d871775d839f",
    ),
    (
        "ch5_dynamic_pose.toml",
        "bd6fd885f40175cf38e8773f6a94b0793807f6068ee1a3177a3e37c1c47740d7",
    ),
    (
        "ch5_fov_switching.toml",
        "3229b09d04c141819bbbcad594e73d49f24cabd1e0a34bc5627cd46b71a4f62b",
    ),
    (
        "ch5_ring.toml",
        "3d2db479c04476a1333f00245f2345665c8f90f1c8da0deb80e4c630ddfa53aa",
    ),
    (
        "ch5_velocity_observer.toml",
        "02ffb62d3f3f878b793dd65d349a92ef2bae38799831c0688c8513da5cc265ef",
    ),
    (
        "ch5_visibility.toml",
        "1fb40c73a642c4a7049889d4302436f062a4f7cfd26fb0f802388b892ae11aba",
    ),
];

fn run_with(model: Model, threads: usize) -> String {
    let mut sim = Simulation::new(model).unwrap();
    sim.set_threads(threads);
    // A divergence is part of the result too: the digest is of the state it stopped in.
    let _ = sim.run();
    sim.fingerprint()
}

#[test]
fn every_model_is_pinned() {
    let mut files: Vec<String> = std::fs::read_dir(models_dir())
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.ends_with(".toml"))
        .collect();
    files.sort();
    let pinned: Vec<&str> = PINNED.iter().map(|(n, _)| *n).collect();
    assert_eq!(files, pinned, "a model without a pinned digest");
}

#[test]
fn every_model_keeps_its_digest_on_1_and_2_threads() {
    for (name, digest) in PINNED {
        for threads in [1, 2] {
            assert_eq!(
                run_with(load(name), threads),
                digest,
                "{name} on {threads} thread(s)"
            );
        }
    }
}

/// 1 000 bodies: a step prefetches the next blocks' data (from 512 bodies,
/// `sim.rs`), at 64 threads in runs shorter than a block.
#[test]
fn a_1000_body_tree_is_bit_identical_on_every_thread_count() {
    for camera in ["pinhole", "panoramic"] {
        let mut model = visync_core::tree::random_tree(1000, camera, 3);
        model.steps = 30;
        let one = run_with(model.clone(), 1);
        for threads in [2, 3, 4, 7, 64] {
            assert_eq!(
                run_with(model.clone(), threads),
                one,
                "{camera}, {threads} threads"
            );
        }
        // The digest sees the state: one step more changes it.
        model.steps = 31;
        assert_ne!(run_with(model, 1), one);
    }
}

/// From 16 384 bodies a fused step writes the log of the estimates and
/// the poses at k+1 with non-temporal stores (`sim.rs`, `stream_poses`):
/// a 16 500-body tree steps to the digest the plain stores gave (pinned
/// from the commit before the streams, `2b157fc`), on 1, 2 and 3 threads.
#[test]
fn a_16_500_body_tree_streams_the_bits_of_plain_stores() {
    let model = visync_core::tree::random_tree(16_500, "pinhole", 7);
    for threads in [1, 2, 3] {
        let mut sim = Simulation::new(model.clone()).unwrap();
        sim.set_threads(threads);
        for _ in 0..20 {
            sim.step().unwrap();
        }
        assert_eq!(
            sim.fingerprint(),
            "c4bd53a5248a3d8383eaf3b6f49292a571be556e0ec5ed544a46ab48d6df7bf0",
            "{threads} threads"
        );
    }
}

/// The step's workers record each edge's metrics (design.md §5): the same
/// `Metrics`, bit for bit, on every thread count, and the same as the
/// serial record (`Metrics::record_signals`, what the agents' aggregator
/// calls) of each step's signals and true errors. A dropped edge makes the
/// unmeasured counts non-zero.
#[test]
fn the_metrics_are_the_serial_record_on_every_thread_count() {
    let mut model = visync_core::tree::random_tree(300, "pinhole", 3);
    model.steps = 12;
    let run = |threads: usize| {
        let mut sim = Simulation::new(model.clone()).unwrap();
        sim.set_threads(threads);
        sim.set_edge_dropped(150, true);
        let mut serial = Metrics::new(&model);
        let mut record = |sim: &Simulation| {
            // Step k's signals as `step` computes them, on a copy.
            let signals: Vec<_> = sim
                .evaluate_current_step()
                .iter()
                .flat_map(|c| c.signals().to_vec())
                .collect();
            serial.record_signals(sim.step_index(), signals.iter(), &sim.edge_error_terms());
        };
        while !sim.is_done() {
            record(&sim);
            sim.step().unwrap();
        }
        record(&sim); // x(K), recorded by the last step
        (sim.metrics().clone(), serial)
    };
    let (one, serial) = run(1);
    assert_eq!(one, serial);
    assert!(one.unmeasured_steps(150) == 12 && one.unmeasured_steps(149) == 0);
    for threads in [2, 3, 7] {
        assert_eq!(run(threads).0, one, "{threads} threads");
    }
}

/// The divergence test runs per worker (design.md §6): a run that
/// diverges stops at the same step with the same message on every
/// thread count, whether a pose leaves the bound or an estimate goes
/// non-finite, and a healthy run does not stop.
#[test]
fn a_divergence_is_the_same_on_every_thread_count() {
    let first_error = |model: &Model, threads: usize, nan_edge: Option<usize>| {
        let mut sim = Simulation::new(model.clone()).unwrap();
        sim.set_threads(threads);
        if let Some(e) = nan_edge {
            let bad = visync_core::se3::Pose::translation(visync_core::se3::Vec3::new(
                f64::NAN,
                0.0,
                0.0,
            ));
            sim.displace_estimate(e, &bad);
        }
        sim.run().err()
    };
    let mut model = visync_core::tree::random_tree(1000, "pinhole", 3);
    model.steps = 5;
    assert_eq!(first_error(&model, 2, None), None);
    // A late edge (the second worker's bodies) goes non-finite.
    let nan = first_error(&model, 1, Some(900)).expect("a NaN estimate diverges");
    assert!(nan.to_string().contains("not finite"), "{nan}");
    // Bodies of the tree lie tens of metres from the leader.
    let mut far = model.clone();
    far.metrics.divergence_bound = 10.0;
    let bound = first_error(&far, 1, None).expect("a pose beyond the bound diverges");
    assert!(
        bound.to_string().contains("exceeds the divergence bound"),
        "{bound}"
    );
    for threads in [2, 3, 64] {
        assert_eq!(first_error(&model, threads, Some(900)).as_ref(), Some(&nan));
        assert_eq!(first_error(&far, threads, None).as_ref(), Some(&bound));
    }
}

/// A step that diverges leaves the state it started from (design.md §6):
/// the fused step (design.md §5.1), which advances each block of bodies
/// before the divergence test of the whole step has run, puts every
/// plant and estimate back to step k. Checked on every failure the test
/// knows (a non-finite estimate, a pose beyond the bound, ‖x‖ beyond the
/// bound), mid-run, on 1 and 2 threads, against a copy taken before the
/// step.
#[test]
fn a_diverged_step_leaves_the_state_it_started_from() {
    use visync_core::se3::{Pose, Vec3, Vec6};
    // Bit patterns (a NaN estimate equals itself here).
    let bits = |g: &Pose| g.to_array().map(f64::to_bits);
    let state = |sim: &Simulation| {
        let est: Vec<_> = sim
            .controllers()
            .flat_map(|c| c.estimates().iter().map(bits))
            .collect();
        let poses: Vec<_> = sim.poses().map(bits).collect();
        (sim.step_index(), sim.fingerprint(), poses, est)
    };
    let mut tree = visync_core::tree::random_tree(300, "pinhole", 5);
    tree.steps = 20;
    let mut pose_bound = tree.clone();
    pose_bound.metrics.divergence_bound = 200.0;
    // From 16 384 bodies the log of the estimates is written with
    // non-temporal stores (`sim.rs`, `stream_poses`): the restore reads it.
    let mut streamed = visync_core::tree::random_tree(16_500, "pinhole", 5);
    streamed.steps = 20;
    let mut streamed_bound = streamed.clone();
    streamed_bound.metrics.divergence_bound = 200.0;
    let ch4 = load("ch4_pose.toml");
    let mut x_bound = ch4.clone();
    // ch4_pose's ‖x(0)‖ is below 40; a leader thrown far off makes it grow.
    x_bound.metrics.divergence_bound = 40.0;
    type Fault = fn(&mut Simulation);
    let nan: Fault = |s| {
        let bad = Pose::translation(Vec3::new(f64::NAN, 0.0, 0.0));
        s.displace_estimate(250, &bad);
    };
    let fling: Fault = |s| s.set_leader_velocity(Some(Vec6::new(4e4, 0.0, 0.0, 0.0, 0.0, 0.0)));
    for (name, model, fault) in [
        ("tree, NaN estimate", &tree, nan),
        ("tree, leader flung", &pose_bound, fling),
        ("16 500-body tree, NaN estimate", &streamed, nan),
        ("16 500-body tree, leader flung", &streamed_bound, fling),
        ("ch4_pose, x bound", &x_bound, fling),
    ] {
        for threads in [1, 2] {
            let mut sim = Simulation::new(model.clone()).unwrap();
            sim.set_threads(threads);
            for _ in 0..3 {
                sim.step().unwrap();
            }
            fault(&mut sim);
            let mut steps = 0;
            let err = loop {
                let before = state(&sim);
                match sim.step() {
                    Ok(()) => steps += 1,
                    Err(e) => break (e, before),
                }
                assert!(steps < 10, "{name}: does not diverge");
            };
            let (e, before) = err;
            assert!(
                steps <= 5,
                "{name}: diverged {steps} steps after the fault: {e}"
            );
            assert_eq!(state(&sim), before, "{name}, {threads} threads: {e}");
            // And the run stays there.
            assert_eq!(sim.step().unwrap_err(), e);
            assert_eq!(state(&sim), before, "{name}, {threads} threads");
        }
    }
}

/// A fused step of kinematic plants keeps the true poses in the
/// simulation's pose array alone (it writes no plant, design.md §5
/// "Fused step"): the serialised state (the FMU's) must carry those poses,
/// and a state restored from it must step on to the bits of the run that
/// never stopped, on 1 and 2 threads, for the tree and ch4_pose (a leader,
/// the pose law). It fails if the plants' own poses are serialised.
#[test]
fn a_restored_state_carries_the_poses_and_steps_on_to_the_same_bits() {
    let tree = visync_core::tree::random_tree(300, "pinhole", 7);
    for model in [tree, load("ch4_pose.toml")] {
        for threads in [1, 2] {
            let mut a = Simulation::new(model.clone()).unwrap();
            a.set_threads(threads);
            let initial: Vec<_> = a.poses().copied().collect();
            for _ in 0..7 {
                a.step().unwrap();
            }
            let bytes = postcard::to_stdvec(&a).unwrap();
            let mut b: Simulation = postcard::from_bytes(&bytes).unwrap();
            b.set_threads(threads);
            let (pa, pb): (Vec<_>, Vec<_>) = (a.poses().collect(), b.poses().collect());
            assert_eq!(pb, pa);
            assert!(pa.iter().zip(&initial).any(|(g, g0)| *g != g0));
            assert_eq!(b.edge_errors(), a.edge_errors());
            assert_eq!(b.fingerprint(), a.fingerprint());
            for _ in 0..5 {
                a.step().unwrap();
                b.step().unwrap();
            }
            assert_eq!(b.fingerprint(), a.fingerprint());
            assert_eq!(
                postcard::to_stdvec(&b).unwrap(),
                postcard::to_stdvec(&a).unwrap()
            );
        }
    }
}

/// `reset_to` takes the start's whole state: the same steps again give the
/// same bits (on 2 threads, whose workers it keeps), and the thread count
/// stays the caller's.
#[test]
fn a_reset_simulation_steps_the_same_window_again_to_the_same_bits() {
    let start = Simulation::new(visync_core::tree::random_tree(300, "pinhole", 7)).unwrap();
    let mut sim = start.clone();
    sim.set_threads(2);
    let window = |sim: &mut Simulation| {
        for _ in 0..6 {
            sim.step().unwrap();
        }
        (sim.step_index(), sim.fingerprint(), sim.edge_errors())
    };
    let first = window(&mut sim);
    assert_ne!(first.1, start.fingerprint());
    sim.reset_to(&start);
    assert_eq!(sim.step_index(), 0);
    assert_eq!(sim.fingerprint(), start.fingerprint());
    assert_eq!(sim.threads(), 2);
    assert_eq!(window(&mut sim), first);
}

/// A split step cuts its bodies into pieces of about 256 edges that the
/// threads claim as they come free (design.md §5.1): which thread senses
/// and advances a piece depends on the scheduling, never a bit. A
/// 4000-body tree (16 pieces on 2 threads, 16 on 3, 16 on 7) steps
/// through bodies going down (some to rejoin cold, restarted from their
/// frames) and coming back, on the fused step (the pose law) and the
/// unfused one (the dynamic law: sense, then advance); and a NaN
/// estimate makes it diverge at the same step with the same message on
/// every thread count. Metrics (as bits), digests and errors compared whole.
#[test]
fn a_tree_in_many_claimed_pieces_is_bit_identical_on_every_thread_count() {
    use visync_core::se3::{Pose, Vec3};
    let n = 4000;
    let pose = visync_core::tree::random_tree_toml(n, "pinhole", 11, 0.012);
    let dynamic = pose
        .replace("kind = \"pose\"", "kind = \"dynamic_pose\"\nk_a = 6.0")
        .replace(
            "[defaults]\n",
            "[defaults]\ndynamics = { mass = 2.0, inertia = [0.1, 0.12, 0.15] }\n",
        );
    let models = [pose, dynamic].map(|t| Model::from_toml(&t, "<tree>").unwrap());
    let run = |model: &Model, threads: usize, nan_at: Option<u64>| {
        let mut sim = Simulation::new(model.clone()).unwrap();
        sim.set_threads(threads);
        let mut down_seen = false;
        let err = loop {
            if sim.is_done() {
                break None;
            }
            let k = sim.step_index();
            // Every 397th body down at step 2, back at 5 (odd ones cold).
            for i in (7..n).step_by(397) {
                match k {
                    2 => sim.set_body_down(i, true, false),
                    5 => sim.set_body_down(i, false, i % 2 == 1),
                    _ => {}
                }
            }
            if nan_at == Some(k) {
                let bad = Pose::translation(Vec3::new(f64::NAN, 0.0, 0.0));
                sim.displace_estimate(3 * n / 4, &bad);
            }
            if k == 3 {
                // Down: a kinematic body motionless (a Newton–Euler one
                // coasts), while the others move.
                let before: Vec<_> = sim.poses().copied().collect();
                sim.step().unwrap();
                let kinematic = matches!(model.law, visync_core::law::LawKind::Pose { .. });
                down_seen = sim.poses().zip(&before).any(|(a, b)| a != b)
                    && (sim.poses().nth(7) == before.get(7)) == kinematic;
                continue;
            }
            if let Err(e) = sim.step() {
                break Some(e);
            }
        };
        assert!(down_seen, "a down body stays, the others move");
        // The metrics as bits (a diverged step records a NaN, unequal to itself).
        let metrics = postcard::to_stdvec(sim.metrics()).unwrap();
        (sim.fingerprint(), sim.step_index(), err, metrics)
    };
    for model in &models {
        let law = format!("{:?}", model.law);
        let one = run(model, 1, None);
        assert_eq!(one.2, None, "{law}: a healthy run");
        let diverged = run(model, 1, Some(8));
        let e = diverged.2.as_ref().expect("a NaN estimate diverges");
        assert!(e.to_string().contains("not finite"), "{law}: {e}");
        assert_eq!(diverged.1, 8, "{law}: stops at the NaN's step");
        for threads in [2, 3, 7] {
            assert!(run(model, threads, None) == one, "{law}, {threads} threads");
            assert!(
                run(model, threads, Some(8)) == diverged,
                "{law}, {threads} threads, diverging"
            );
        }
        // The faults count: without them the digest differs.
        let mut quiet = Simulation::new(model.clone()).unwrap();
        quiet.run().unwrap();
        assert_ne!(quiet.fingerprint(), one.0, "{law}");
    }
}
