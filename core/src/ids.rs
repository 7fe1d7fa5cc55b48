//! Maps keyed by body id (`u32`) with a cheap hash: a multiply instead of
//! SipHash. The distributed fronts look a body up per message (the
//! coordinator per telemetry record, an agent per frame); with 1 000
//! bodies SipHash was a visible share of their CPU (BENCHMARKS.md,
//! session 8). The keys of these maps are the scenario's ids, fixed
//! before any message arrives, so a peer that picks the ids it sends can
//! only miss, never grow a collision chain.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

/// Fibonacci hashing: the product's high bits (which hashbrown uses for
/// its control bytes) depend on every bit of the id.
#[derive(Default, Clone, Copy)]
pub struct IdHasher(u64);

const K: u64 = 0x9E37_79B9_7F4A_7C15;

impl Hasher for IdHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(u64::from(b));
        }
    }
    fn write_u32(&mut self, x: u32) {
        self.write_u64(u64::from(x));
    }
    fn write_u64(&mut self, x: u64) {
        self.0 = (self.0.rotate_left(26) ^ x).wrapping_mul(K);
    }
    fn write_usize(&mut self, x: usize) {
        self.write_u64(x as u64);
    }
}

/// A `HashMap` keyed by body ids (or tuples of them).
pub type IdMap<K, V> = HashMap<K, V, BuildHasherDefault<IdHasher>>;

#[cfg(test)]
mod tests {
    use super::*;
    use std::hash::BuildHasher;

    #[test]
    fn ids_and_id_pairs_hash_apart() {
        let b = BuildHasherDefault::<IdHasher>::default();
        let mut seen = std::collections::HashSet::new();
        for i in 0..1000u32 {
            assert!(seen.insert(b.hash_one(i)), "id {i}");
        }
        // (o, t) and (t, o) are different keys.
        assert_ne!(b.hash_one((1u32, 2u32)), b.hash_one((2u32, 1u32)));
        // The high 7 bits (hashbrown's tags) differ among consecutive ids.
        let tags: std::collections::HashSet<u64> =
            (0..64u32).map(|i| b.hash_one(i) >> 57).collect();
        assert!(tags.len() > 32, "{} distinct tags", tags.len());
        let mut m: IdMap<u32, usize> = IdMap::default();
        m.extend((0..1000u32).map(|i| (i * 7, i as usize)));
        assert_eq!(m.get(&700), Some(&100));
        assert_eq!(m.get(&701), None);
    }
}
