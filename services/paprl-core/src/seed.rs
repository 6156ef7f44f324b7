//! Seed derivation and the registry of seed streams. Every random draw of a run descends from
//! one seed through [`derive`]`(seed, stream, index)`, so that the same seed gives the same run
//! and an episode's randomness depends only on `(seed, episode index)` (50 + 50 episodes equal
//! 100). Every stream a crate draws from is declared in [`stream`], so no two uses share draws.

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

/// Stream tags. The values are part of what a seed means: changing one changes every run that
/// draws from it, so new streams get new numbers.
pub mod stream {
    /// The world: the ball's start and attributes of episode `index`.
    pub const EPISODE: u64 = 1;
    /// Reference policies (`random`): the action of episode `index`.
    pub const AGENT_POLICY: u64 = 2;
    /// Agent seeds derived from a world seed, `index` = the slot (in-process runs, the demo).
    pub const AGENT_INIT: u64 = 3;
    /// The oracle's search, `index` = the episode.
    pub const ORACLE: u64 = 4;
    /// The reward-free simulator's random actions, `index` = the simulated episode.
    pub const PRETRAIN_ACTION: u64 = 5;
    /// Benchmarks' random actions and synthetic states.
    pub const BENCH: u64 = 6;
    /// Probes of a scene (`paprl probe`): perturbations of the oracle's actions and of the
    /// ball's start, and the random actions behind the probe's data sets, `index` = the episode.
    pub const PROBE: u64 = 7;
    /// A learner's ε-greedy coin and random action of episode `index`.
    pub const EXPLORE: u64 = 20;
    /// A learner's candidate actions of episode `index`.
    pub const CANDIDATES: u64 = 21;
    /// A learner's minibatch draw of update `index`.
    pub const MINIBATCH: u64 = 22;
    /// The minibatch draws of an ensemble's members after the first, all members of update
    /// `index` from one stream.
    pub const ENSEMBLE_MINIBATCH: u64 = 26;
    /// Initial weights of the transition model p.
    pub const INIT_TRANSITION: u64 = 23;
    /// Initial weights of the object's own reward model o.Q (dqn: its Q).
    pub const INIT_OWN_Q: u64 = 24;
    /// Initial weights of the class reward model c.Q before one is inherited.
    pub const INIT_CLASS_Q: u64 = 25;
    /// Offline training of a class transition model (init and minibatches).
    pub const PRETRAIN_TRAIN: u64 = 30;
    /// Bootstrap resampling of experiment statistics.
    pub const BOOTSTRAP: u64 = 40;
    /// Weights that are overwritten at once (a model built only to import tensors into).
    pub const PLACEHOLDER: u64 = 99;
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

    #[test]
    fn stream_tags_are_distinct() {
        use stream::*;
        let mut all = vec![
            EPISODE,
            AGENT_POLICY,
            AGENT_INIT,
            ORACLE,
            PRETRAIN_ACTION,
            BENCH,
            PROBE,
            EXPLORE,
            CANDIDATES,
            MINIBATCH,
            INIT_TRANSITION,
            INIT_OWN_Q,
            INIT_CLASS_Q,
            ENSEMBLE_MINIBATCH,
            PRETRAIN_TRAIN,
            BOOTSTRAP,
            PLACEHOLDER,
        ];
        let n = all.len();
        all.sort_unstable();
        all.dedup();
        assert_eq!(all.len(), n, "two streams share a tag");
    }
}
