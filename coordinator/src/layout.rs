//! The process layout of a distributed run: which agent process hosts
//! which bodies. `visync spawn` starts processes after it, `visync acl`
//! and the secure configuration issue one certificate per process of it,
//! and the campaign pairs process faults over it (design.md §9).

use anyhow::{bail, Context};
use std::collections::HashSet;
use visync_core::Model;

/// Bodies in depth-first order over the visibility graph, with the body
/// each was reached from ([`visync_core::visibility::depth_first`]).
fn visibility_order(model: &Model) -> (Vec<usize>, Vec<Option<usize>>) {
    let edges = model.edges.iter().map(|e| (e.observer, e.target));
    visync_core::visibility::depth_first(model.bodies.len(), edges)
}

/// Edges whose observer and target are in different blocks (`block` of a
/// body index): each costs two messages per step between processes.
fn crossing(model: &Model, block: &[usize]) -> usize {
    model
        .edges
        .iter()
        .filter(|e| block[e.observer] != block[e.target])
        .count()
}

/// Blocks of whole subtrees of the depth-first spanning forest, of the
/// sizes in `sizes` (the last block takes what is left): a subtree taken
/// whole costs one crossing edge (to its parent), a whole component none.
/// Per block, the largest free subtree that fits the block's room goes in
/// first, then the next largest that fits what room is left, and so on
/// (a body alone always fits). Returns the block of each body index.
fn subtree_blocks(order: &[usize], parent: &[Option<usize>], sizes: &[usize]) -> Vec<usize> {
    use std::cmp::Reverse;
    use std::collections::BTreeSet;
    let n = parent.len();
    let mut children = vec![vec![]; n];
    for &v in order {
        if let Some(p) = parent[v] {
            children[p].push(v);
        }
    }
    // Position in `order`: the tie-break, so equal sizes go in a fixed order.
    let mut rank = vec![0; n];
    for (r, &v) in order.iter().enumerate() {
        rank[v] = r;
    }
    let last = sizes.len() - 1;
    let mut block = vec![last; n];
    let mut free = vec![true; n];
    // Free subtree sizes (children come after their parent in `order`).
    let mut size = vec![1usize; n];
    for &v in order.iter().rev() {
        if let Some(p) = parent[v] {
            size[p] += size[v];
        }
    }
    // The free subtrees by (size, earliest first).
    let mut by_size: BTreeSet<(usize, Reverse<usize>, usize)> =
        (0..n).map(|v| (size[v], Reverse(rank[v]), v)).collect();
    for (b, &want) in sizes[..last].iter().enumerate() {
        let mut need = want;
        while need > 0 {
            let Some(&(s, _, v)) = by_size
                .range(..(need + 1, Reverse(usize::MAX), 0))
                .next_back()
            else {
                break;
            };
            need -= s;
            let mut stack = vec![v];
            while let Some(u) = stack.pop() {
                free[u] = false;
                block[u] = b;
                by_size.remove(&(size[u], Reverse(rank[u]), u));
                stack.extend(children[u].iter().copied().filter(|&c| free[c]));
            }
            // The ancestors' free subtrees shrink.
            let mut a = parent[v];
            while let Some(u) = a {
                by_size.remove(&(size[u], Reverse(rank[u]), u));
                size[u] -= s;
                by_size.insert((size[u], Reverse(rank[u]), u));
                a = parent[u];
            }
        }
    }
    block
}

/// Blocks of body ids, one per process, of equal sizes (± 1), ids sorted
/// within a block: whole subtrees of the visibility graph's depth-first
/// spanning forest ([`subtree_blocks`]), or contiguous runs of the
/// depth-first order when those cross no more edges (ties: the runs). Few
/// frames cross processes either way; for a random 1 000-body tree in 4
/// processes the subtrees cross 7 edges instead of 57 (BENCHMARKS.md,
/// session 8).
fn spread(model: &Model, processes: usize) -> Vec<Vec<u32>> {
    let (order, parent) = visibility_order(model);
    let n = processes.clamp(1, order.len());
    let bounds: Vec<usize> = (0..=n).map(|p| p * order.len() / n).collect();
    let mut runs = vec![0; order.len()];
    for p in 0..n {
        for &i in &order[bounds[p]..bounds[p + 1]] {
            runs[i] = p;
        }
    }
    let sizes: Vec<usize> = bounds.windows(2).map(|w| w[1] - w[0]).collect();
    let subtrees = subtree_blocks(&order, &parent, &sizes);
    let block = if crossing(model, &subtrees) < crossing(model, &runs) {
        subtrees
    } else {
        runs
    };
    // Blocks in the order of their first body in the depth-first order
    // (the first body's process first).
    let mut first = vec![usize::MAX; n];
    for (r, &i) in order.iter().enumerate() {
        first[block[i]] = first[block[i]].min(r);
    }
    let mut ranked: Vec<usize> = (0..n).collect();
    ranked.sort_by_key(|&b| first[b]);
    ranked
        .into_iter()
        .map(|b| {
            let mut ids: Vec<u32> = (0..order.len())
                .filter(|&i| block[i] == b)
                .map(|i| model.bodies[i].id)
                .collect();
            ids.sort_unstable();
            ids
        })
        .collect()
}

/// `--partition 1,2;3,4,5` into process blocks of body ids.
fn partition(model: &Model, text: &str) -> anyhow::Result<Vec<Vec<u32>>> {
    let ids: Vec<u32> = model.bodies.iter().map(|b| b.id).collect();
    let mut seen = HashSet::new();
    let mut out = vec![];
    for group in text.split(';') {
        let mut block = vec![];
        for id in group.split(',').map(str::trim) {
            let b: u32 = id
                .parse()
                .ok()
                .filter(|b| ids.contains(b))
                .with_context(|| {
                    format!("--partition = {text}: `{id}` is not a body id of the scenario (ids: {ids:?})")
                })?;
            if !seen.insert(b) {
                bail!("--partition = {text}: body {b} is in two groups");
            }
            block.push(b);
        }
        out.push(block);
    }
    if let Some(b) = ids.iter().find(|b| !seen.contains(b)) {
        bail!("--partition = {text}: body {b} is in no group");
    }
    Ok(out)
}

/// The process layout of `--processes N` / `--partition P` (none for 0).
pub fn layout(
    model: &Model,
    processes: Option<usize>,
    partition_text: Option<&str>,
) -> anyhow::Result<Vec<Vec<u32>>> {
    Ok(match (partition_text, processes) {
        (Some(p), _) => partition(model, p)?,
        (None, Some(0)) => vec![],
        (None, Some(n)) => spread(model, n),
        (None, None) => default_blocks(model),
    })
}

/// The default process layout of `visync spawn`: one process per body
/// (blocks of the visibility order when there are more than 16 bodies).
pub fn default_blocks(model: &Model) -> Vec<Vec<u32>> {
    spread(model, model.bodies.len().min(16))
}

/// Who gets a certificate and access rules: the processes of `blocks`, or
/// for agents started by hand (`--processes 0`: no blocks) the default
/// layout's processes (blocks of the visibility order beyond 16 bodies).
pub fn principals(model: &Model, blocks: &[Vec<u32>]) -> Vec<Vec<u32>> {
    if blocks.is_empty() {
        default_blocks(model)
    } else {
        blocks.to_vec()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn block_of(model: &Model, blocks: &[Vec<u32>]) -> Vec<usize> {
        let mut block = vec![usize::MAX; model.bodies.len()];
        for (p, ids) in blocks.iter().enumerate() {
            for &id in ids {
                let i = model.body_index(id).unwrap();
                assert_eq!(block[i], usize::MAX, "body {id} in two blocks");
                block[i] = p;
            }
        }
        assert!(block.iter().all(|&b| b != usize::MAX), "a body in no block");
        block
    }

    /// Contiguous runs of the depth-first order, the layout before subtrees.
    fn runs(model: &Model, n: usize) -> Vec<usize> {
        let (order, _) = visibility_order(model);
        let mut block = vec![0; order.len()];
        for (r, &i) in order.iter().enumerate() {
            block[i] = r * n / order.len();
        }
        block
    }

    #[test]
    fn a_random_tree_is_cut_into_equal_blocks_of_few_crossing_edges() {
        for (bodies, n) in [(1000, 4), (1000, 16), (300, 3), (10_000, 8)] {
            let model = visync_core::tree::random_tree(bodies, "panoramic", 1);
            let blocks = spread(&model, n);
            let block = block_of(&model, &blocks);
            let mut sizes: Vec<usize> = blocks.iter().map(Vec::len).collect();
            sizes.sort_unstable();
            assert_eq!(
                (sizes[0], sizes[n - 1]),
                (bodies / n, bodies.div_ceil(n)),
                "{bodies} bodies in {n}"
            );
            let (cut, before) = (crossing(&model, &block), crossing(&model, &runs(&model, n)));
            // A block of whole subtrees: at most a few subtrees per block.
            assert!(
                cut <= 4 * (n - 1) && cut < before,
                "{bodies} bodies in {n}: {cut} crossing edges, {before} before"
            );
            // The leader's process first.
            assert!(blocks[0].contains(&model.bodies[0].id));
        }
    }

    #[test]
    fn small_networks_keep_the_contiguous_runs_unless_subtrees_cross_fewer_edges() {
        let text = std::fs::read_to_string("../models/ch4_pose.toml").unwrap();
        let model = Model::from_toml(&text, "ch4_pose.toml").unwrap();
        // One body per process: every layout crosses every edge.
        assert_eq!(spread(&model, 5), [[1], [2], [3], [5], [4]]);
        // 2 → 1, 3 → 2, 4 → 2, 5 → 3: the runs {1, 2}, {3, 5, 4} cross two
        // edges, the subtree {3, 5} one.
        assert_eq!(spread(&model, 2), [vec![1, 2, 4], vec![3, 5]]);
        assert_eq!(spread(&model, 1), [vec![1, 2, 3, 4, 5]]);
    }

    #[test]
    fn disconnected_components_go_whole_when_they_fit() {
        // Two trees of 500 bodies, no edge between them: two processes
        // cross nothing.
        let a = visync_core::tree::random_tree(500, "pinhole", 3);
        let mut m = a.clone();
        let shift = a.bodies.len();
        let mut b = a.clone();
        for body in &mut b.bodies {
            body.id += shift as u32;
        }
        for e in &mut b.edges {
            e.observer += shift;
            e.target += shift;
        }
        m.bodies.extend(b.bodies);
        m.edges.extend(b.edges);
        let blocks = spread(&m, 2);
        assert_eq!(crossing(&m, &block_of(&m, &blocks)), 0);
    }
}
