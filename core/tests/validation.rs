//! One test per validation rule: each error names the file, the field and the value.

mod common;
use visync_core::{Model, ScenarioError};

fn base() -> String {
    std::fs::read_to_string(common::models_dir().join("ch4_pose.toml")).unwrap()
}

fn attitude_base() -> String {
    std::fs::read_to_string(common::models_dir().join("ch3_attitude_gain_a.toml")).unwrap()
}

fn replaced(text: &str, from: &str, to: &str) -> String {
    assert!(text.contains(from), "fixture lacks {from:?}");
    text.replacen(from, to, 1)
}

fn error_of(text: &str) -> ScenarioError {
    Model::from_toml(text, "bad.toml").expect_err("scenario must be rejected")
}

fn assert_names(err: &ScenarioError, field: &str, value: &str) {
    let msg = err.to_string();
    assert_eq!(err.file, "bad.toml", "{msg}");
    assert!(msg.starts_with("bad.toml: "), "{msg}");
    assert!(
        err.field.contains(field),
        "field {:?} should name {field:?}: {msg}",
        err.field
    );
    assert!(
        err.value.contains(value),
        "value {:?} should contain {value:?}: {msg}",
        err.value
    );
}

#[test]
fn the_fixtures_are_valid() {
    Model::from_toml(&base(), "ok.toml").unwrap();
    Model::from_toml(&attitude_base(), "ok.toml").unwrap();
}

#[test]
fn unknown_body_id_in_an_edge() {
    let t = replaced(
        &base(),
        "observer = 5\ntarget = 3",
        "observer = 9\ntarget = 3",
    );
    let e = error_of(&t);
    assert_names(&e, "edges[3].observer", "9");
    assert!(e.reason.contains("unknown body id"));
}

#[test]
fn self_loop() {
    let t = replaced(
        &base(),
        "observer = 5\ntarget = 3",
        "observer = 5\ntarget = 5",
    );
    let e = error_of(&t);
    assert_names(&e, "edges[3].target", "5");
    assert!(e.reason.contains("self-loop"));
}

#[test]
fn duplicate_edge() {
    let t = format!("{}\n[[edges]]\nobserver = 5\ntarget = 3\n", base());
    let e = error_of(&t);
    assert_names(&e, "edges[4]", "5 sees 3");
    assert!(e.reason.contains("duplicate of edges[3]"));
}

#[test]
fn leader_that_observes_breaks_assumption_1() {
    let t = format!("{}\n[[edges]]\nobserver = 1\ntarget = 5\n", base());
    let e = error_of(&t);
    assert_names(&e, "edges", "1 sees 5");
    assert!(e.reason.contains("Assumption 1"));
}

#[test]
fn body_seeing_two_bodies_breaks_assumption_1() {
    let t = format!("{}\n[[edges]]\nobserver = 5\ntarget = 1\n", base());
    let e = error_of(&t);
    assert_names(&e, "edges", "5 sees 1");
    assert!(e.reason.contains("|N_i| = 1"));
}

#[test]
fn body_without_path_to_the_leader_breaks_assumption_1() {
    // 3 sees 2 and 2 sees 3: a cycle that never reaches body 1.
    let t = replaced(
        &base(),
        "observer = 2\ntarget = 1",
        "observer = 2\ntarget = 3",
    );
    let e = error_of(&t);
    assert_names(&e, "edges", "body");
    assert!(
        e.reason.contains("Assumption 1") && e.reason.contains("cycle"),
        "{e}"
    );
    // A body that sees nobody.
    let t = replaced(
        &base(),
        "[[edges]]\nobserver = 5\ntarget = 3\nd = [0.0, 5.0, 5.0]\n",
        "",
    );
    let e = error_of(&t);
    assert!(e.reason.contains("sees no body"), "{e}");
    assert_names(&e, "edges", "body 5");
}

#[test]
fn fewer_than_four_feature_points() {
    let t = replaced(
        &base(),
        "features = [[0.0, 0.0, 1.0], [0.9428, 0.0, -0.3333], [-0.4714, 0.8165, -0.3333], [-0.4714, -0.8165, -0.3333]]",
        "features = [[0.0, 0.0, 1.0], [0.9428, 0.0, -0.3333], [-0.4714, 0.8165, -0.3333]]",
    );
    let e = error_of(&t);
    assert_names(&e, "defaults.features", "3 points");
}

#[test]
fn more_feature_points_than_the_capacity_are_refused_and_the_capacity_loads() {
    use visync_core::features::MAX_FEATURES;
    // Distinct points on a circle (none collinear with two others).
    let points = |n: usize| {
        let p: Vec<String> = (0..n)
            .map(|k| {
                let a = k as f64 * std::f64::consts::TAU / n as f64;
                format!("[{:?}, {:?}, 0.1]", a.cos(), a.sin())
            })
            .collect();
        format!("features = [{}]", p.join(", "))
    };
    let tetra = "features = [[0.0, 0.0, 1.0], [0.9428, 0.0, -0.3333], [-0.4714, 0.8165, -0.3333], [-0.4714, -0.8165, -0.3333]]";
    let t = replaced(&base(), tetra, &points(MAX_FEATURES + 1));
    let e = error_of(&t);
    assert_names(
        &e,
        "defaults.features",
        &format!("{} points", MAX_FEATURES + 1),
    );
    assert!(
        e.to_string().contains(&format!("at most {MAX_FEATURES}")),
        "{e}"
    );
    let full = replaced(&base(), tetra, &points(MAX_FEATURES));
    let m = Model::from_toml(&full, "full.toml").expect("the capacity itself loads");
    assert_eq!(m.bodies[1].points.len(), MAX_FEATURES);
}

#[test]
fn collinear_feature_points_are_degenerate() {
    let t = replaced(
        &base(),
        "id = 3\n",
        "id = 3\nfeatures = [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]]\n",
    );
    let e = error_of(&t);
    assert_names(&e, "bodies[2].features", "4 points");
    assert!(e.reason.contains("collinear"));
}

#[test]
fn duplicate_feature_points_are_degenerate() {
    let t = replaced(
        &base(),
        "id = 3\n",
        "id = 3\nfeatures = [[0, 0, 1], [1, 0, 0], [0, 1, 0], [0, 0, 1]]\n",
    );
    let e = error_of(&t);
    assert_names(&e, "bodies[2].features[3]", "[0, 0, 1]");
}

#[test]
fn non_positive_gain() {
    let t = replaced(
        &base(),
        "gains = { k_c = 36.0, k_e = 30.0 }",
        "gains = { k_c = -36.0, k_e = 30.0 }",
    );
    let e = error_of(&t);
    assert_names(&e, "bodies[2].gains.k_c", "-36");
    assert!(e.reason.contains("positive"));
    let t = replaced(
        &base(),
        "gains = { k_c = 36.0, k_e = 30.0 }",
        "gains = { k_c = 36.0, k_e = 0.0 }",
    );
    assert_names(&error_of(&t), "bodies[2].gains.k_e", "0");
}

#[test]
fn non_positive_step() {
    let t = replaced(&base(), "h = 0.001", "h = 0.0");
    assert_names(&error_of(&t), "h", "0");
    let t = replaced(&base(), "duration = 5.0", "duration = -1.0");
    assert_names(&error_of(&t), "duration", "-1");
}

#[test]
fn non_finite_numbers() {
    let t = replaced(
        &base(),
        "position = [0.0, -10.0, 0.0]",
        "position = [0.0, nan, 0.0]",
    );
    let e = error_of(&t);
    assert_names(&e, "bodies[1].position[1]", "NaN");
    assert!(e.reason.contains("finite"));
    let t = replaced(&base(), "d = [0.0, 5.0, 0.0]", "d = [0.0, inf, 0.0]");
    assert_names(&error_of(&t), "edges[0].d[1]", "inf");
}

#[test]
fn unknown_keys() {
    let t = replaced(
        &base(),
        "gains = { k_c = 36.0, k_e = 30.0 }",
        "gains = { k_c = 36.0, k_e = 30.0, k_x = 1.0 }",
    );
    let e = error_of(&t);
    assert_names(&e, "bodies[2].gains", "k_x");
    assert!(e.reason.contains("unknown field"), "{e}");
    let t = format!("speed = 3\n{}", base());
    assert_names(&error_of(&t), "speed", "speed");
}

#[test]
fn body_ids_must_be_numbered_in_order() {
    let t = replaced(&base(), "id = 3\n", "id = 7\n");
    assert_names(&error_of(&t), "bodies[2].id", "7");
}

#[test]
fn law_parameters_must_match_the_law() {
    let t = replaced(
        &attitude_base(),
        "v = [0.0, 0.0, 1.0]",
        "v_d = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]",
    );
    assert_names(&error_of(&t), "law.v_d", "[0, 0, 1, 0, 0, 0]");
    let t = replaced(&attitude_base(), "v = [0.0, 0.0, 1.0]\n", "");
    assert_names(&error_of(&t), "law.v", "(missing)");
}

#[test]
fn camera_parameters_are_checked() {
    let t = replaced(&base(), "lambda = 400.0", "lambda = -400.0");
    assert_names(&error_of(&t), "defaults.camera.lambda", "-400");
    let t = replaced(&base(), "model = \"panoramic\"", "model = \"fisheye\"");
    let e = error_of(&t);
    assert_names(&e, "defaults.camera.model", "fisheye");
}

#[test]
fn follower_without_gains() {
    let t = replaced(
        &base(),
        "gains = { k_c = 15.0, k_e = 30.0 }\n\n[[bodies]]",
        "\n[[bodies]]",
    );
    let t = replaced(
        &t,
        "id = 2\nposition = [0.0, -10.0, 0.0]\ngains = { k_c = 15.0, k_e = 30.0 }",
        "id = 2\nposition = [0.0, -10.0, 0.0]",
    );
    assert_names(&error_of(&t), "bodies[1].gains", "(missing)");
}

#[test]
fn leader_segments_must_increase() {
    let t = replaced(&attitude_base(), "start = 5.0", "start = 0.0");
    assert_names(&error_of(&t), "leader[1].start", "0");
}

const THESIS_CAMERA: &str = r#"camera = { model = "panoramic", lambda = 400.0, a = 0.0281, b = 0.0234, mirror = "unbounded" }"#;

#[test]
fn the_removed_mirror_cone_option_names_its_replacement() {
    let t = replaced(
        &base(),
        THESIS_CAMERA,
        r#"camera = { model = "panoramic", mirror_cone = true }"#,
    );
    let e = error_of(&t);
    assert_names(&e, "defaults.camera.mirror_cone", "true");
    assert!(e.reason.contains(r#"mirror = "physical""#), "{e}");
    assert!(e.reason.contains(r#"mirror = "unbounded""#), "{e}");
}

#[test]
fn mirror_settings_belong_to_a_panoramic_physical_mirror() {
    let e = error_of(&replaced(
        &base(),
        THESIS_CAMERA,
        r#"camera = { model = "pinhole", mirror = "physical" }"#,
    ));
    assert_names(&e, "defaults.camera.mirror", "physical");
    let e = error_of(&replaced(
        &base(),
        THESIS_CAMERA,
        r#"camera = { model = "pinhole", rim_radius = 0.03 }"#,
    ));
    assert_names(&e, "defaults.camera.rim_radius", "0.03");
    let e = error_of(&replaced(
        &base(),
        THESIS_CAMERA,
        r#"camera = { model = "panoramic", mirror = "unbounded", rim_radius = 0.05 }"#,
    ));
    assert_names(&e, "defaults.camera.rim_radius", "0.05");
    assert!(e.reason.contains("no rim"), "{e}");
    let e = error_of(&replaced(
        &base(),
        THESIS_CAMERA,
        r#"camera = { model = "panoramic", rim_radius = -0.01 }"#,
    ));
    assert_names(&e, "defaults.camera.rim_radius", "-0.01");
}

#[test]
fn the_panoramic_mirror_is_physical_by_default() {
    let t = replaced(
        &base(),
        THESIS_CAMERA,
        r#"camera = { model = "panoramic" }"#,
    );
    let m = Model::from_toml(&t, "ok.toml").unwrap();
    assert!(m.bodies.iter().all(|b| b.camera.mirror
        == visync_core::camera::Mirror::Physical {
            rim_radius: visync_core::camera::DEFAULT_RIM_RADIUS
        }));
    assert_eq!(m.idealisations(), ["observer_start_truth"]);
}

#[test]
fn more_bodies_than_the_limit_are_refused_naming_the_count() {
    // The bound of README "Scenario files": the 10⁵-body benchmark tree
    // passes, one body more is refused before anything is allocated for it.
    let n = visync_core::scenario::MAX_BODIES;
    let ok = visync_core::tree::random_tree_toml(n, "pinhole", 3, 0.001);
    assert_eq!(Model::from_toml(&ok, "big.toml").unwrap().bodies.len(), n);
    let bad = visync_core::tree::random_tree_toml(n + 1, "pinhole", 3, 0.001);
    let err = Model::from_toml(&bad, "bad.toml").expect_err("one body too many");
    assert_names(&err, "bodies", &format!("{} entries", n + 1));
}
