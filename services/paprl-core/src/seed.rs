//! Seed derivation. Every random draw of a run descends from one world seed, so that the same
//! seed gives the same run, and an episode's randomness depends only on `(seed, episode index)`
//! (so 50 + 50 episodes equal 100).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// SplitMix64 finaliser: a cheap, well-mixed bijection on u64.
pub fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed of one stream (`stream` names its purpose) within a run.
pub fn derive(seed: u64, stream: u64, index: u64) -> u64 {
    mix(mix(seed ^ mix(stream)) ^ index)
}

/// Stream tags, so that no two uses of one seed share draws.
pub mod stream {
    pub const EPISODE: u64 = 1;
    pub const AGENT_POLICY: u64 = 2;
    pub const AGENT_INIT: u64 = 3;
    pub const ORACLE: u64 = 4;
}

/// The RNG of one derived stream.
pub fn rng(seed: u64, stream: u64, index: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(derive(seed, stream, index))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_differ() {
        assert_ne!(derive(1, stream::EPISODE, 0), derive(1, stream::EPISODE, 1));
        assert_ne!(derive(1, stream::EPISODE, 0), derive(1, stream::AGENT_POLICY, 0));
        assert_eq!(derive(7, 1, 3), derive(7, 1, 3));
    }
}
