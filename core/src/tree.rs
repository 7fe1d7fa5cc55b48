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

/// [`random_tree`]'s network, numbered depth-first: the same bodies,
/// poses and edges (the same random draws), body ids in the tree's
/// preorder, so that every subtree is a contiguous run of bodies: the
/// order the simulator keeps any network in ([`crate::numbering`]), written
/// out as a scenario (the numbering's test checks the two agree).
pub fn random_tree_depth_first(n: usize, camera: &str, seed: u64) -> Model {
    Model::from_toml(&tree_toml(n, camera, seed, 1.0, true), "<random tree>")
        .expect("generated tree is valid")
}

/// The scenario text of [`random_tree`] lasting `duration` seconds (what
/// `gen_tree` prints for the benchmarks).
pub fn random_tree_toml(n: usize, camera: &str, seed: u64, duration: f64) -> String {
    tree_toml(n, camera, seed, duration, false)
}

/// The random tree's text: body i ≥ 1 sees body `parent[i]` < i, all drawn
/// in the order of i; `depth_first`: written with ids in preorder.
fn tree_toml(n: usize, camera: &str, seed: u64, duration: f64, depth_first: bool) -> String {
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
    let mut rot = vec![[0.0f64; 3]; n];
    let mut parent = vec![0usize; n];
    for i in 0..n {
        if i > 0 {
            let j = (rnd() * i as f64) as usize;
            parent[i] = j;
            for a in 0..3 {
                pos[i][a] = pos[j][a] - offset[a] + (rnd() - 0.5) * 0.5;
            }
        }
        rot[i] = [
            (rnd() - 0.5) * 0.2,
            (rnd() - 0.5) * 0.2,
            (rnd() - 0.5) * 0.2,
        ];
    }
    // `order[r]`: the body written r-th; `rank[i]`: where body i is written.
    let order = if depth_first {
        // A tree whose every body sees an earlier one: its preorder.
        crate::visibility::depth_first(n, (1..n).map(|i| (i, parent[i]))).0
    } else {
        (0..n).collect()
    };
    let mut rank = vec![0usize; n];
    for (r, &i) in order.iter().enumerate() {
        rank[i] = r;
    }
    let mut edges = String::with_capacity(n * 64);
    for &i in &order {
        if i > 0 {
            let _ = write!(
                edges,
                "[[edges]]\nobserver = {}\ntarget = {}\nd = [{}, {}, {}]\n",
                rank[i] + 1,
                rank[parent[i]] + 1,
                offset[0],
                offset[1],
                offset[2]
            );
        }
        let (p, r) = (pos[i], rot[i]);
        let _ = write!(
            t,
            "[[bodies]]\nid = {}\nposition = [{}, {}, {}]\nrotation = [{}, {}, {}]\n",
            rank[i] + 1,
            p[0],
            p[1],
            p[2],
            r[0],
            r[1],
            r[2]
        );
    }
    t.push_str(&edges);
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Body i's target in a tree model (none for the leader).
    fn parents(m: &Model) -> Vec<Option<usize>> {
        let mut p = vec![None; m.bodies.len()];
        for e in &m.edges {
            assert!(p[e.observer].replace(e.target).is_none(), "one edge a body");
        }
        p
    }

    #[test]
    fn the_depth_first_tree_is_the_random_tree_renumbered_with_every_subtree_contiguous() {
        for n in [1, 2, 3, 50, 1000] {
            let (a, b) = (
                random_tree(n, "pinhole", 3),
                random_tree_depth_first(n, "pinhole", 3),
            );
            let (pa, pb) = (parents(&a), parents(&b));
            // The leader first in both; body i of `a` is body rank[i] of `b`,
            // found by its initial pose (every pose is a distinct draw).
            let rank: Vec<usize> = a
                .bodies
                .iter()
                .map(|x| {
                    let r = b.bodies.iter().position(|y| y.initial == x.initial);
                    r.expect("the same body")
                })
                .collect();
            assert_eq!(rank[0], 0, "{n} bodies");
            for i in 0..n {
                assert_eq!(b.bodies[rank[i]].id as usize, rank[i] + 1);
                assert_eq!(pb[rank[i]], pa[i].map(|j| rank[j]), "{n} bodies, body {i}");
            }
            // Preorder: each body's descendants are the bodies right after
            // it, as many as its subtree holds.
            let mut size = vec![1usize; n];
            for i in (1..n).rev() {
                size[pb[i].unwrap()] += size[i];
            }
            for (i, &s) in size.iter().enumerate() {
                for d in i + 1..i + s {
                    let mut up = d;
                    while up > i {
                        up = pb[up].unwrap();
                    }
                    assert_eq!(up, i, "{n} bodies: {d} in the run of {i}'s subtree");
                }
            }
            // A random numbering is not depth-first (at 1 000 bodies).
            if n == 1000 {
                assert_ne!(pa, pb);
            }
        }
    }
}
