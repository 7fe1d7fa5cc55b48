//! The visibility graph's depth-first order: what places whole subtrees
//! together, for the agents' process layout (`visync spawn`) and for the
//! depth-first numbering of the benchmark trees (`tree`).

/// Bodies `0..n` in depth-first order over the graph of `edges`
/// (observer, target), taken both ways, neighbours in index order,
/// components one after the other from their lowest body; with the body
/// each was reached from (its parent in the depth-first spanning forest;
/// `None` for a component's first body). On a tree whose every body's
/// target comes before it, this is the tree's preorder from body 0.
pub fn depth_first(
    n: usize,
    edges: impl IntoIterator<Item = (usize, usize)>,
) -> (Vec<usize>, Vec<Option<usize>>) {
    let mut adj = vec![vec![]; n];
    for (observer, target) in edges {
        adj[observer].push(target);
        adj[target].push(observer);
    }
    for a in &mut adj {
        a.sort_unstable();
        a.dedup();
    }
    let mut seen = vec![false; n];
    let mut parent = vec![None; n];
    let mut order = Vec::with_capacity(n);
    for root in 0..n {
        if seen[root] {
            continue;
        }
        let mut stack = vec![(root, None)];
        while let Some((i, from)) = stack.pop() {
            if std::mem::replace(&mut seen[i], true) {
                continue;
            }
            parent[i] = from;
            order.push(i);
            stack.extend(
                adj[i]
                    .iter()
                    .rev()
                    .filter(|&&j| !seen[j])
                    .map(|&j| (j, Some(i))),
            );
        }
    }
    (order, parent)
}
