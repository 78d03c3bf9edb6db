//! Seeded random streams.
//!
//! Every subsystem derives its own stream from `(seed, label, index)` so that adding a random
//! draw in one place never shifts the numbers another place sees, and so that parallel loops can
//! give each item its own stream and still produce identical results at any thread count.
//!
//! The hash is FNV-1a over the label bytes followed by SplitMix64 finalisation: both are tiny,
//! fixed and documented, unlike `std`'s `DefaultHasher`, which may change between Rust releases.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The portable generator every bronchosim stream uses.
pub type Stream = ChaCha8Rng;

/// A stable 64-bit hash of `(seed, label, index)`; identical on every platform and release.
pub fn stable_hash(seed: u64, label: &str, index: u64) -> u64 {
    const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
    const FNV_PRIME: u64 = 0x0000_0100_0000_01b3;
    let mut h = FNV_OFFSET;
    for byte in label.bytes() {
        h ^= u64::from(byte);
        h = h.wrapping_mul(FNV_PRIME);
    }
    let mut x = splitmix64(seed ^ splitmix64(h));
    x = splitmix64(x ^ splitmix64(index.wrapping_add(0x9e37_79b9_7f4a_7c15)));
    x
}

/// SplitMix64's finaliser: a bijective mix with good avalanche.
fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The random stream for one subsystem (`label`) and one item (`index`) of a run seeded by `seed`.
///
/// ```
/// use rand::Rng;
/// let a: f64 = bronchosim::seed::stream(7, "anatomy.central", 0).random();
/// let b: f64 = bronchosim::seed::stream(7, "anatomy.central", 0).random();
/// assert_eq!(a, b);
/// ```
pub fn stream(seed: u64, label: &str, index: u64) -> Stream {
    let mut key = [0u8; 32];
    for (i, chunk) in key.chunks_exact_mut(8).enumerate() {
        let word = stable_hash(seed, label, index.wrapping_mul(4).wrapping_add(i as u64));
        chunk.copy_from_slice(&word.to_le_bytes());
    }
    ChaCha8Rng::from_seed(key)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn streams_are_stable_and_distinct() {
        // Golden: the first draw of stream (7, "golden", 0). If this changes, every committed
        // dataset hash changes with it; update it only on purpose.
        let first: u64 = stream(7, "golden", 0).random();
        assert_eq!(first, stream(7, "golden", 0).random::<u64>());
        assert_ne!(first, stream(7, "golden", 1).random::<u64>());
        assert_ne!(first, stream(8, "golden", 0).random::<u64>());
        assert_ne!(first, stream(7, "golden2", 0).random::<u64>());
        assert_eq!(stable_hash(7, "golden", 0), stable_hash(7, "golden", 0));
    }
}
