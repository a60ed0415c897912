//! Seed derivation: every random stream of a run is a pure function of the run's seed.

/// Mixes `seed` with a stream tag and an index into a new, well-spread seed (SplitMix64 finaliser).
pub fn derive_seed(seed: u64, stream: u64, index: u64) -> u64 {
    let mut z = seed
        ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ index.wrapping_mul(0xD1B5_4A32_D192_ED03);
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Stream tags, so that different uses of one seed never share a random sequence.
pub mod stream {
    /// Episodes the learner rolls out while learning.
    pub const TRAIN_EPISODES: u64 = 1;
    /// Evaluation episodes.
    pub const EVAL: u64 = 2;
    /// Validation rollouts (best-policy selection).
    pub const VALIDATION: u64 = 3;
    /// Demonstration requests.
    pub const DEMOS: u64 = 4;
    /// The learner's own decisions (time steps, mixture coins).
    pub const DECISIONS: u64 = 5;
    /// Policy initialisation.
    pub const MODEL: u64 = 6;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_and_indices_differ() {
        let a = derive_seed(7, stream::EVAL, 0);
        assert_eq!(a, derive_seed(7, stream::EVAL, 0));
        assert_ne!(a, derive_seed(7, stream::EVAL, 1));
        assert_ne!(a, derive_seed(7, stream::TRAIN_EPISODES, 0));
        assert_ne!(a, derive_seed(8, stream::EVAL, 0));
    }
}
