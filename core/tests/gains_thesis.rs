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
