//! Hash maps keyed by [`Key`], with a hash made for keys: one multiplication instead of
//! SipHash's rounds. Keys come from the program's own data, not from an adversary, so the
//! protection of a keyed hash buys nothing here, and lookups (a value for every factor's every
//! key, at every linearisation) are hot.

use crate::Key;
use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

/// A `HashMap` from [`Key`]s with [`KeyHasher`].
pub(crate) type KeyMap<V> = HashMap<Key, V, BuildHasherDefault<KeyHasher>>;

/// Fibonacci hashing of a key's `u64`: the product with 2⁶⁴/φ spreads the index (the low bits)
/// into the high bits, and the high half folded onto the low one gives the bucket bits the
/// character and the label too.
#[derive(Debug, Default, Clone, Copy)]
pub(crate) struct KeyHasher(u64);

const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;

impl Hasher for KeyHasher {
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(u64::from(b));
        }
    }

    fn write_u64(&mut self, x: u64) {
        self.0 = (self.0.rotate_left(5) ^ x).wrapping_mul(GOLDEN);
    }

    fn finish(&self) -> u64 {
        self.0 ^ (self.0 >> 32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;
    use std::hash::BuildHasher;

    #[test]
    fn keys_of_one_robot_spread_over_the_buckets() {
        // The low bits pick a bucket: consecutive indices of one character and label, as a
        // trajectory's poses are, must not pile into a few of them.
        let build = BuildHasherDefault::<KeyHasher>::default();
        for (c, label) in [('x', 0), ('l', 0), ('x', 7)] {
            let buckets: HashSet<u64> =
                (0..4096).map(|i| build.hash_one(Key::labeled(c, label, i)) & 4095).collect();
            assert!(buckets.len() > 2500, "{c}{label}: {} buckets of 4096", buckets.len());
        }
    }

    #[test]
    fn a_key_map_finds_what_was_put_in() {
        let mut m = KeyMap::default();
        for i in 0..1000 {
            m.insert(Key::symbol('x', i), i);
            m.insert(Key::labeled('l', 3, i), i + 1000);
        }
        assert_eq!(m.len(), 2000);
        assert_eq!(m[&Key::symbol('x', 417)], 417);
        assert_eq!(m[&Key::labeled('l', 3, 417)], 1417);
        assert!(!m.contains_key(&Key::symbol('x', 1000)));
    }
}
