//! Random leader-following trees of any size: the networks of the scaling
//! benchmarks and of the thread-count and allocation tests.

use crate::Model;
use std::fmt::Write as _;

const TETRA: &str = "[[0.0, 0.0, 1.0], [0.9428, 0.0, -0.3333], [-0.4714, 0.8165, -0.3333], [-0.4714, -0.8165, -0.3333]]";

/// A random leader-following tree: body i sees a random earlier body,
/// placed 5 m behind it along the target's viewing direction, so the target
/// is in view (pinhole looks along z; panoramic sees it sideways).
/// Duration 1 s.
pub fn random_tree(n: usize, camera: &str, seed: u64) -> Model {
    Model::from_toml(&random_tree_toml(n, camera, seed, 1.0), "<random tree>")
        .expect("generated tree is valid")
}

/// The scenario text of [`random_tree`] lasting `duration` seconds (what
/// `gen_tree` prints for the benchmarks).
pub fn random_tree_toml(n: usize, camera: &str, seed: u64, duration: f64) -> String {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut rnd = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let (cam, offset) = match camera {
        "panoramic" => ("{ model = \"panoramic\" }", [0.0, 5.0, 0.0]),
        _ => ("{ model = \"pinhole\", lambda = 1.0 }", [0.0, 0.0, 5.0]),
    };
    let mut t = String::with_capacity(n * 160);
    let _ = write!(
        t,
        "name = \"tree_{n}_{camera}\"\nduration = {duration:?}\nh = 0.001\n[law]\nkind = \"pose\"\nv_d = [0.1, 0.0, 0.2, 0.0, 0.0, 0.0]\n\
         [defaults]\ncamera = {cam}\nfeatures = {TETRA}\ngains = {{ k_c = 2.0, k_e = 5.0 }}\n"
    );
    let mut pos = vec![[0.0f64; 3]; n];
    let mut edges = String::with_capacity(n * 64);
    for i in 0..n {
        if i > 0 {
            let j = (rnd() * i as f64) as usize;
            for a in 0..3 {
                pos[i][a] = pos[j][a] - offset[a] + (rnd() - 0.5) * 0.5;
            }
            let _ = write!(
                edges,
                "[[edges]]\nobserver = {}\ntarget = {}\nd = [{}, {}, {}]\n",
                i + 1,
                j + 1,
                offset[0],
                offset[1],
                offset[2]
            );
        }
        let r = [
            (rnd() - 0.5) * 0.2,
            (rnd() - 0.5) * 0.2,
            (rnd() - 0.5) * 0.2,
        ];
        let _ = write!(
            t,
            "[[bodies]]\nid = {}\nposition = [{}, {}, {}]\nrotation = [{}, {}, {}]\n",
            i + 1,
            pos[i][0],
            pos[i][1],
            pos[i][2],
            r[0],
            r[1],
            r[2]
        );
    }
    t.push_str(&edges);
    t
}
