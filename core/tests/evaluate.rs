//! `Simulation::evaluate_current_step` previews exactly what the coming
//! step computes (the network FMU reports these values at `t_k`).

mod common;
use common::load;
use visync_core::law::EdgeSignals;
use visync_core::se3::Vec6;
use visync_core::Simulation;

fn signals<'a>(
    cs: impl IntoIterator<Item = &'a visync_core::law::Controller> + Clone,
) -> (Vec<EdgeSignals>, Vec<Vec6>) {
    (
        cs.clone()
            .into_iter()
            .flat_map(|c| c.signals().to_vec())
            .collect(),
        cs.into_iter().map(|c| c.command()).collect(),
    )
}

fn check(name: &str, steps: u64) {
    let mut model = load(name);
    model.steps = steps;
    let mut sim = Simulation::new(model).unwrap();
    for k in 0..steps - 1 {
        // Events change what step k computes: the preview must see them.
        match k {
            10 => sim.set_edge_dropped(0, true),
            20 => sim.set_pixel_std(1e-3),
            30 => sim.set_leader_velocity(Some(Vec6::new(0.1, 0.0, 0.0, 0.0, 0.0, 0.2))),
            40 => sim.set_edge_dropped(0, false),
            _ => {}
        }
        let before = sim.fingerprint();
        let preview = signals(&sim.evaluate_current_step());
        assert_eq!(
            sim.fingerprint(),
            before,
            "{name}: the preview changed the state"
        );
        sim.step().unwrap();
        // Step k's signals stay in the controllers until step k + 1 (but the
        // last step re-evaluates x(K), hence `steps - 1`).
        assert_eq!(preview, signals(sim.controllers()), "{name}: step {k}");
    }
    sim.step().unwrap();
    assert!(sim.is_done());
    assert_eq!(
        signals(&sim.evaluate_current_step()),
        signals(sim.controllers()),
        "{name}: x(K)"
    );
}

#[test]
fn the_preview_equals_the_step_kinematic_pose_law() {
    check("ch4_pose.toml", 60);
}

#[test]
fn the_preview_equals_the_step_dynamic_law() {
    // The dynamic law keeps a backward difference across updates.
    check("ch5_dynamic_pose.toml", 60);
}

/// `Simulation::new` computes the signals at k = 0 by capturing the frames
/// of step 0 in its sensing blocks (the frames are a block's scratch, not
/// kept from the capture its initial estimates were fitted from): the
/// same signals, bit for bit, as the preview of step 0, on every model
/// (pixel noise included where a model has it) and on a pinhole and a
/// panoramic tree large enough to prefetch.
#[test]
fn the_initial_signals_are_those_of_step_0() {
    let mut models: Vec<(String, visync_core::Model)> = std::fs::read_dir(common::models_dir())
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.ends_with(".toml"))
        .map(|n| (n.clone(), load(&n)))
        .collect();
    assert!(models.len() >= 10, "the shipped models");
    for camera in ["pinhole", "panoramic"] {
        models.push((
            camera.into(),
            visync_core::tree::random_tree(600, camera, 11),
        ));
    }
    for (name, model) in models {
        let sim = Simulation::new(model).unwrap();
        let initial: Vec<EdgeSignals> = sim
            .controllers()
            .flat_map(|c| c.signals().to_vec())
            .collect();
        let (preview, _) = signals(&sim.evaluate_current_step());
        assert_eq!(initial.len(), preview.len(), "{name}");
        for (e, (a, b)) in initial.iter().zip(&preview).enumerate() {
            let bits = |s: &EdgeSignals| {
                let v = [s.e_e, s.e_c, s.u];
                v.iter()
                    .flat_map(|x| x.iter().map(|f| f.to_bits()))
                    .collect::<Vec<u64>>()
            };
            assert_eq!(bits(a), bits(b), "{name}, edge {e}");
            assert_eq!(a.measured, b.measured, "{name}, edge {e}");
        }
    }
}
