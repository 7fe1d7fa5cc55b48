//! The simulator's own numbering of bodies and edges (design.md §5.1,
//! "Numbering and the split"): the bodies in the depth-first order of the
//! visibility graph, so that every subtree is a contiguous run of slots and
//! a thread's run of a split step reads few poses another thread wrote;
//! each body's edges follow it, in the model's order. Every output of the
//! simulator is mapped back to the model's numbering, so no result depends
//! on it.

use crate::scenario::Model;

/// Slots (the simulator's order) against the model's indices, both ways.
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Numbering {
    /// `body[s]`: the model's index of the body in slot `s`.
    body: Vec<u32>,
    /// `body_slot[i]`: the slot of the model's body `i`.
    body_slot: Vec<u32>,
    /// `edge[s]`: the model's index of the edge in edge slot `s`.
    edge: Vec<u32>,
    /// `edge_slot[e]`: the slot of the model's edge `e`.
    edge_slot: Vec<u32>,
}

impl Numbering {
    /// The depth-first numbering of `model`'s visibility graph
    /// ([`crate::visibility::depth_first`]): body 0 (the leader) first, in
    /// slot 0.
    pub fn depth_first(model: &Model) -> Self {
        let n = model.bodies.len();
        let pairs = model.edges.iter().map(|e| (e.observer, e.target));
        let (order, _) = crate::visibility::depth_first(n, pairs);
        let mut body_slot = vec![0u32; n];
        for (s, &i) in order.iter().enumerate() {
            body_slot[i] = s as u32;
        }
        let mut edge = Vec::with_capacity(model.edges.len());
        for &i in &order {
            edge.extend(model.edges_of(i).map(|(e, _)| e as u32));
        }
        let mut edge_slot = vec![0u32; edge.len()];
        for (s, &e) in edge.iter().enumerate() {
            edge_slot[e as usize] = s as u32;
        }
        Numbering {
            body: order.into_iter().map(|i| i as u32).collect(),
            body_slot,
            edge,
            edge_slot,
        }
    }

    /// The model's index of the body in slot `s`.
    #[inline(always)]
    pub fn body(&self, s: usize) -> usize {
        self.body[s] as usize
    }

    /// The slot of the model's body `i` (a body of the model: past the
    /// last, this panics like indexing).
    #[inline(always)]
    pub fn slot(&self, i: usize) -> usize {
        self.body_slot[i] as usize
    }

    /// The slot of the model's body `i` (`None` past the last body).
    #[inline(always)]
    pub fn body_slot(&self, i: usize) -> Option<usize> {
        self.body_slot.get(i).map(|&s| s as usize)
    }

    /// The model's index of the edge in edge slot `s`.
    #[inline(always)]
    pub fn edge(&self, s: usize) -> usize {
        self.edge[s] as usize
    }

    /// The slot of the model's edge `e` (`None` past the last edge).
    #[inline(always)]
    pub fn edge_slot(&self, e: usize) -> Option<usize> {
        self.edge_slot.get(e).map(|&s| s as usize)
    }

    /// The edge slots in the model's edge order.
    pub fn edge_slots(&self) -> impl ExactSizeIterator<Item = usize> + Clone + '_ {
        self.edge_slot.iter().map(|&s| s as usize)
    }

    /// The body slots in the model's body order.
    pub fn body_slots(&self) -> impl ExactSizeIterator<Item = usize> + Clone + '_ {
        self.body_slot.iter().map(|&s| s as usize)
    }

    /// The model's edge slots as the metrics' record takes them.
    pub(crate) fn edge_slot_table(&self) -> Vec<u32> {
        self.edge_slot.clone()
    }

    /// Bytes of its arrays (capacity × size).
    pub fn heap_bytes(&self) -> usize {
        4 * (self.body.capacity()
            + self.body_slot.capacity()
            + self.edge.capacity()
            + self.edge_slot.capacity())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Both directions are inverse permutations; each body's edges follow
    /// it in the model's order; on the benchmark tree every subtree is a
    /// contiguous run of slots, the same as the depth-first tree's own
    /// numbering.
    #[test]
    fn slots_are_a_depth_first_permutation_with_each_body_s_edges_after_it() {
        let model = crate::tree::random_tree(500, "pinhole", 3);
        let num = Numbering::depth_first(&model);
        let (n, m) = (model.bodies.len(), model.edges.len());
        assert_eq!(num.body(0), 0, "the leader keeps slot 0");
        for s in 0..n {
            assert_eq!(num.body_slot(num.body(s)), Some(s));
        }
        for s in 0..m {
            assert_eq!(num.edge_slot(num.edge(s)), Some(s));
        }
        assert_eq!((num.body_slot(n), num.edge_slot(m)), (None, None));
        // Edge slots run body slot by body slot.
        let mut s = 0;
        for b in 0..n {
            for (e, _) in model.edges_of(num.body(b)) {
                assert_eq!(num.edge(s), e);
                s += 1;
            }
        }
        assert_eq!(s, m);
        // The same slots as the tree numbered depth-first: its bodies'
        // initial poses in slot order.
        let dfs = crate::tree::random_tree_depth_first(500, "pinhole", 3);
        for s in 0..n {
            assert_eq!(dfs.bodies[s].initial, model.bodies[num.body(s)].initial);
        }
        // Not the identity on this tree (else the test shows nothing).
        assert!((0..n).any(|s| num.body(s) != s));
    }
}
