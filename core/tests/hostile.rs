//! Hostile inputs (issue 16): each finding of the review that found them,
//! as a test that failed before the fix. Error paths assert that the
//! message names the field and the value.

mod common;
use visync_core::aggregate::{Aggregator, EdgeTelemetry, Telemetry};
use visync_core::camera::CameraModel;
use visync_core::scenario::{decode_utf8, MAX_ECHO};
use visync_core::{Model, ScenarioError, SimError, Simulation};

fn model_text(file: &str) -> String {
    std::fs::read_to_string(common::models_dir().join(file)).unwrap()
}

fn replaced(text: &str, from: &str, to: &str) -> String {
    assert!(text.contains(from), "fixture lacks {from:?}");
    text.replacen(from, to, 1)
}

/// 1-based line of the `duration = ` key in a scenario text.
fn duration_line(text: &str) -> usize {
    1 + text
        .lines()
        .position(|l| l.starts_with("duration = "))
        .unwrap()
}

fn error_of(text: &str) -> ScenarioError {
    Model::from_toml(text, "bad.toml").expect_err("scenario must be rejected")
}

fn assert_names(err: &ScenarioError, field: &str, value: &str) {
    let msg = err.to_string();
    assert!(msg.starts_with("bad.toml: "), "{msg}");
    assert!(
        err.field.contains(field),
        "field should name {field:?}: {msg}"
    );
    assert!(
        err.value.contains(value),
        "value should contain {value:?}: {msg}"
    );
}

// ------------------------------------------------ 1. the infinite loop

#[test]
fn a_focal_length_that_overflows_the_image_is_refused_at_validation() {
    let t = replaced(
        &model_text("ch3_attitude_gain_a.toml"),
        "lambda = 1.0",
        "lambda = 1e308",
    );
    let e = error_of(&t);
    assert_names(&e, "defaults.camera.lambda", "1e308");
    assert!(e.reason.contains("1e6"), "{e}");
    let t = replaced(
        &model_text("ch4_pose.toml"),
        "lambda = 400.0",
        "lambda = 1e308",
    );
    assert_names(&error_of(&t), "defaults.camera.lambda", "1e308");
}

#[test]
fn a_feature_coordinate_out_of_range_is_refused() {
    let t = replaced(
        &model_text("ch4_pose.toml"),
        "[0.9428, 0.0, -0.3333]",
        "[1e308, 0.0, -0.3333]",
    );
    assert_names(&error_of(&t), "defaults.features[1][0]", "1e308");
}

/// Thesis model `file`, 50 steps, every camera's focal length set to
/// `lambda` past validation (which refuses such values).
fn with_focal_length(file: &str, lambda: f64) -> Model {
    let mut m = Model::from_toml(&model_text(file), file).unwrap();
    m.steps = 50;
    for b in &mut m.bodies {
        b.camera.model = match b.camera.model {
            CameraModel::Pinhole { .. } => CameraModel::Pinhole { lambda },
            CameraModel::Panoramic { a, b, .. } => CameraModel::Panoramic { lambda, a, b },
        };
    }
    m
}

/// The guard rail behind validation: a model whose image Jacobian is not
/// finite (λ set past validation) ends as `diverged` at step 0 naming the
/// body and the quantity, instead of spinning in the SVD fallback.
#[test]
fn a_non_finite_image_jacobian_ends_the_run_naming_step_body_and_quantity() {
    for (file, lambda) in [
        ("ch3_attitude_gain_a.toml", 1e308),
        ("ch4_pose.toml", 1e308),
        ("ch4_pose.toml", f64::INFINITY),
    ] {
        let m = with_focal_length(file, lambda);
        let mut sim = Simulation::new(m).expect("building never fails on a truth start");
        let err = sim.run().expect_err("the run must diverge");
        let SimError::Diverged { step, reason, .. } = &err else {
            panic!("{file}: {err}");
        };
        assert_eq!(*step, 0, "{file}: {err}");
        assert!(reason.starts_with("body 2: "), "{file}: {reason}");
        assert!(reason.contains("e_e"), "{file}: {reason}");
        assert!(reason.contains("not finite"), "{file}: {reason}");
        assert!(sim.is_done());
    }
}

/// The agents' coordinator (the core's `Aggregator`, fed the telemetry the
/// bodies send) reports a non-finite divergence in the same words as
/// `visync run`, naming the same body, edge and quantity (it said only "a
/// state or error became non-finite" before).
#[test]
fn the_agents_coordinator_names_the_same_non_finite_quantity_as_visync_run() {
    for (file, lambda) in [
        ("ch3_attitude_gain_a.toml", 1e308),
        ("ch4_pose.toml", f64::INFINITY),
    ] {
        let m = with_focal_length(file, lambda);
        let mut sim = Simulation::new(m.clone()).unwrap();
        let err = sim.run().expect_err("the run must diverge");
        // What every body sends for the failed step: its pose, its edges'
        // estimates and signals, its command.
        let poses: Vec<_> = sim.poses().copied().collect();
        let mut agg = Aggregator::new(m.clone(), "agents");
        let mut done = vec![];
        for (i, c) in sim.controllers().enumerate() {
            // The model names the targets (a controller's are the
            // simulator's slots).
            let targets = m.edges_of(i).map(|(_, e)| m.bodies[e.target].id);
            let edges = targets.zip(c.estimates()).zip(c.signals());
            let edges = edges
                .map(|((t, est), s)| EdgeTelemetry::new(t, est, s))
                .collect();
            let t = Telemetry::new(m.bodies[i].id, &poses[i], &c.command(), edges);
            done.extend(agg.push(0, t));
        }
        assert_eq!(done.len(), 1, "{file}: step 0 completes");
        let reported = agg.summary(0.0, None).divergence;
        assert_eq!(reported, Some(err.to_string()), "{file}");
        assert!(err.to_string().contains("e_e"), "{file}: {err}");
    }
}

/// The SVD fallback on a non-finite matrix returns instead of iterating for ever.
#[test]
fn the_svd_fallback_refuses_non_finite_input() {
    use visync_core::features::FeaturePoints;
    use visync_core::se3::{Pose, Vec3};
    let pts = FeaturePoints::new(&[
        Vec3::new(0.0, 0.0, 1.0),
        Vec3::new(1.0, 0.0, 0.0),
        Vec3::new(0.0, 1.0, 0.0),
        Vec3::new(-1.0, -1.0, 0.0),
    ])
    .unwrap();
    let est = Pose::translation(Vec3::new(0.0, 0.0, 5.0));
    let img = visync_core::features::Image::from_slice(&[0.0; 8]).unwrap();
    for lambda in [f64::INFINITY, f64::NAN] {
        let model = CameraModel::Pinhole { lambda };
        let e = visync_core::reconstruction::reconstruct_svd(&model, &est, &pts, &img)
            .expect("a value, not an endless loop");
        assert!(e.iter().all(|x| x.is_nan()), "{lambda}: {e}");
        let e = visync_core::reconstruction::reconstruct(&model, &est, &pts, &img).unwrap();
        assert!(e.iter().all(|x| x.is_nan()), "{lambda}: {e}");
    }
}

#[test]
fn magnitudes_beyond_the_documented_bounds_are_refused() {
    let base = model_text("ch4_pose.toml");
    for (from, to, field, value) in [
        ("k_c = 15.0", "k_c = 1e7", "defaults.gains.k_c", "10000000"),
        ("h = 0.001", "h = 1e-12", "h", "0.000000000001"),
        ("duration = 5.0", "duration = 1e7", "duration", "10000000"),
        (
            "lambda = 400.0, a = 0.0281",
            "lambda = 400.0, a = 1e300",
            "defaults.camera.a",
            "1e300",
        ),
        (
            "position = [10.0, 0.0, 10.0]",
            "position = [1e9, 0.0, 10.0]",
            "bodies[0].position[0]",
            "1000000000",
        ),
    ] {
        let e = error_of(&replaced(&base, from, to));
        assert_names(&e, field, value);
    }
    let e = error_of(&format!("{base}\n[metrics]\ndivergence_bound = 1e300\n"));
    assert_names(&e, "metrics.divergence_bound", "1e300");
}

// ------------------------------------------------ 2. output escapes

#[test]
fn a_name_that_is_not_a_file_name_is_refused() {
    let base = model_text("ch4_pose.toml");
    for bad in ["../../x", "/tmp/x", "..", ".", "a/b", "x\\\\y"] {
        let t = replaced(&base, "name = \"ch4_pose\"", &format!("name = \"{bad}\""));
        let e = error_of(&t);
        assert_eq!(e.field, "name", "{e}");
        assert!(e.reason.contains("file name"), "{e}");
    }
    let t = replaced(&base, "name = \"ch4_pose\"", "name = \"ok-name_1.2\"");
    Model::from_toml(&t, "ok.toml").unwrap();
}

// ------------------------------------------------ 3. silently accepted

#[test]
fn surplus_array_elements_are_refused() {
    let base = model_text("ch4_pose.toml");
    let t = replaced(
        &base,
        "position = [10.0, 0.0, 10.0]",
        "position = [10.0, 0.0, 10.0, 99.0, \"junk\", true]",
    );
    let e = error_of(&t);
    assert_names(&e, "bodies[0].position", "99.0, \"junk\", true");
    assert!(e.reason.contains("invalid length 6"), "{e}");
    let t = replaced(
        &base,
        "v_d = [0.707, 0.0, 0.707, 0.0, 0.0, 0.0]",
        "v_d = [0.707, 0.0, 0.707, 0.0, 0.0, 0.0, 1.0, 2.0]",
    );
    let e = error_of(&t);
    assert_names(&e, "law.v_d", "1.0, 2.0");
    assert!(e.reason.contains("invalid length 8"), "{e}");
    let t = format!(
        "{base}\n[[leader]]\nstart = 0.0\nvelocity = [0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 7.5]\n"
    );
    let e = error_of(&t);
    assert_names(&e, "leader[0].velocity", "7.5");
    assert!(e.reason.contains("invalid length 9"), "{e}");
    let t = replaced(&base, "d = [0.0, 5.0, 0.0]", "d = [0.0, 5.0]");
    let e = error_of(&t);
    assert_names(&e, "edges[0].d", "[0.0, 5.0]");
}

#[test]
fn defaults_are_validated_even_when_every_body_overrides_them() {
    let base = model_text("ch3_attitude_gain_a.toml");
    // Every follower of ch3 has its own gains: the defaults are unused.
    let t = replaced(
        &base,
        "[defaults]\n",
        "[defaults]\ngains = { k_c = nan, k_e = 1.0 }\n",
    );
    assert_names(&error_of(&t), "defaults.gains.k_c", "NaN");
}

#[test]
fn empty_tables_and_arrays_are_not_velocity_components() {
    let base = model_text("ch4_pose.toml");
    for comp in ["{}", "[]"] {
        let t = format!(
            "{base}\n[[leader]]\nstart = 0.0\nvelocity = [0.1, {comp}, 0.0, 0.0, 0.0, 0.0]\n"
        );
        let e = error_of(&t);
        assert!(e.field.contains("leader[0].velocity[1]"), "{comp}: {e}");
    }
    // An explicit zero is still a component.
    let t = format!(
        "{base}\n[[leader]]\nstart = 0.0\nvelocity = [0.1, {{ c = 0.0 }}, 0.0, 0.0, 0.0, 0.0]\n"
    );
    Model::from_toml(&t, "ok.toml").unwrap();
}

// ------------------------------------------------ 5. messages

#[test]
fn a_syntax_error_names_line_column_and_the_offending_text() {
    let t = replaced(
        &model_text("ch4_pose.toml"),
        "duration = 5.0",
        "duration = NaN",
    );
    let e = error_of(&t);
    let line = duration_line(&t);
    assert_eq!(e.field, format!("line {line}, column 12"), "{e}");
    assert!(e.value.contains("duration = NaN"), "{e}");
    assert!(e.reason.starts_with("TOML syntax"), "{e}");
}

#[test]
fn invalid_utf8_names_line_and_column() {
    let mut bytes = model_text("ch4_pose.toml").into_bytes();
    let at = bytes.windows(8).position(|w| w == b"duration").unwrap();
    bytes.insert(at + 2, 0xc3); // a lone lead byte inside "duration"
    let e = decode_utf8(&bytes, "bad.toml").unwrap_err();
    let line = duration_line(&model_text("ch4_pose.toml"));
    assert_eq!(e.field, format!("line {line}, column 3"), "{e}");
    assert_eq!(e.value, "byte 0xc3", "{e}");
}

#[test]
fn echoed_values_are_cut_to_80_characters() {
    let huge = "x".repeat(100_000);
    let base = model_text("ch4_pose.toml");
    for t in [
        replaced(&base, "name = \"ch4_pose\"", &format!("name = \"{huge}\"")),
        replaced(&base, "kind = \"pose\"", &format!("kind = \"{huge}\"")),
        format!("{base}\n{huge} = 1\n"),
    ] {
        let e = error_of(&t);
        assert!(e.value.chars().count() <= MAX_ECHO + 3, "{}", e.value.len());
        let msg = e.to_string();
        assert!(msg.len() < 1000, "{} bytes: {}", msg.len(), &msg[..200]);
    }
}
