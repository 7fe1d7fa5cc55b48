//! The process layout of a distributed run: which agent process hosts
//! which bodies. `visync spawn` starts processes after it, `visync acl`
//! and the secure configuration issue one certificate per process of it,
//! and the campaign pairs process faults over it (design.md §9).

use anyhow::{bail, Context};
use std::collections::HashSet;
use visync_core::Model;

/// Bodies in depth-first order over the visibility graph (edges taken
/// both ways, neighbours in scenario order, components one after the
/// other): contiguous runs of this order are connected pieces of the
/// graph (subtrees of a tree), so few frames cross processes.
fn visibility_order(model: &Model) -> Vec<usize> {
    let n = model.bodies.len();
    let mut adj = vec![vec![]; n];
    for e in &model.edges {
        adj[e.observer].push(e.target);
        adj[e.target].push(e.observer);
    }
    for a in &mut adj {
        a.sort_unstable();
        a.dedup();
    }
    let mut seen = vec![false; n];
    let mut order = Vec::with_capacity(n);
    for root in 0..n {
        if seen[root] {
            continue;
        }
        let mut stack = vec![root];
        while let Some(i) = stack.pop() {
            if std::mem::replace(&mut seen[i], true) {
                continue;
            }
            order.push(i);
            stack.extend(adj[i].iter().rev().filter(|&&j| !seen[j]));
        }
    }
    order
}

/// Blocks of body ids, one per process: contiguous runs of
/// [`visibility_order`], ids sorted within a block.
fn spread(model: &Model, processes: usize) -> Vec<Vec<u32>> {
    let order = visibility_order(model);
    let n = processes.clamp(1, order.len());
    let mut out = vec![];
    for p in 0..n {
        let (a, b) = (p * order.len() / n, (p + 1) * order.len() / n);
        let mut ids: Vec<u32> = order[a..b].iter().map(|&i| model.bodies[i].id).collect();
        ids.sort_unstable();
        out.push(ids);
    }
    out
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
