//! Seed derivation: every random stream of the project is a pure function of one user-given seed.
//!
//! All derivations rest on the SplitMix64 output function ([`mix64`], [`splitmix64`]). The three
//! derivations below predate this module and mix their inputs differently; each is kept as it was,
//! because stored results depend on it: a replayed demonstration regenerates its trajectories from
//! [`demo_episode_seed`], a reported evaluation from [`eval_episode_seed`], and a learner run from
//! [`derive_seed`].

/// The SplitMix64 increment (2^64 / golden ratio), also used to spread stream tags.
pub const GOLDEN_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// A second odd multiplier (from the SplitMix64 family) for spreading indices.
const INDEX_SPREAD: u64 = 0xD1B5_4A32_D192_ED03;

/// The SplitMix64 finaliser (Stafford's variant 13): a bijection that spreads every input bit.
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// One SplitMix64 output for the state `z` (the state advanced by [`GOLDEN_GAMMA`], then mixed).
pub fn splitmix64(z: u64) -> u64 {
    mix64(z.wrapping_add(GOLDEN_GAMMA))
}

/// Mixes `seed` with a stream tag and an index into a new, well-spread seed: the learner derives
/// every stream of a run from the run's seed with it (tags in [`stream`]).
pub fn derive_seed(seed: u64, stream: u64, index: u64) -> u64 {
    splitmix64(seed ^ stream.wrapping_mul(GOLDEN_GAMMA) ^ index.wrapping_mul(INDEX_SPREAD))
}

/// Stream tags of [`derive_seed`], so that different uses of one seed never share a random sequence.
pub mod stream {
    /// Episodes the learner rolls out while learning.
    pub const TRAIN_EPISODES: u64 = 1;
    /// Evaluation episodes.
    pub const EVAL: u64 = 2;
    /// Which bought labels are held out for model selection (the 80/20 split).
    pub const HOLDOUT: u64 = 3;
    /// Demonstration requests.
    pub const DEMOS: u64 = 4;
    /// The learner's own decisions (time steps, mixture coins).
    pub const DECISIONS: u64 = 5;
    /// Policy initialisation.
    pub const MODEL: u64 = 6;
    /// Ensemble resampling: bootstrap counts and perturbation sets, per member.
    pub const ENSEMBLE: u64 = 7;
}

/// The reset seed of episode `i` of an evaluation seeded with `seed` (see
/// [`evaluate`](crate::evaluate::evaluate)); nearby seeds give unrelated episodes.
pub fn eval_episode_seed(seed: u64, i: u64) -> u64 {
    // Unlike the other two, this one adds the spread seed and index and skips the SplitMix64
    // increment; kept as it was (see the module documentation).
    mix64(
        seed.wrapping_mul(GOLDEN_GAMMA)
            .wrapping_add(i.wrapping_add(1).wrapping_mul(0xBF58_476D_1CE4_E5B9)),
    )
}

/// The generator seed of the policy's own randomness in the evaluation episode reset with
/// `episode_seed`, kept apart from the environment's seed.
pub(crate) fn eval_policy_seed(episode_seed: u64) -> u64 {
    episode_seed ^ 0x0005_eed0_fac7
}

/// The generator seed of an MLP (or linear) model's initial weights.
pub(crate) fn model_init_seed(seed: u64) -> u64 {
    seed ^ 0x1f2e_3d4c_5b6a_7988
}

/// The generator seed of an MLP (or linear) model's minibatch sampler.
pub(crate) fn model_batch_seed(seed: u64) -> u64 {
    seed ^ GOLDEN_GAMMA
}

/// The environment seed of episode `episode` of a demonstration with seed `seed`: the server rolls
/// its expert out with it, and replays regenerate a stored demonstration from it.
pub fn demo_episode_seed(seed: u64, episode: u32) -> u64 {
    splitmix64(splitmix64(seed) ^ u64::from(episode))
}

/// Index of the one delivered step of a demonstration episode of `length > 0` steps reset with
/// `env_seed`, when a demonstration delivers one state per episode.
pub fn demo_sampled_step(env_seed: u64, length: usize) -> usize {
    (splitmix64(env_seed ^ INDEX_SPREAD) % length as u64) as usize
}

#[cfg(test)]
mod tests {
    use super::*;

    // The values below were computed with the code these functions replaced; a change here would
    // change stored demonstrations, evaluations and learner runs.

    #[test]
    fn eval_episode_seeds_are_pinned() {
        for (seed, i, want) in [
            (0, 0, 0xf2fe_a582_3ed3_a667),
            (0, 1, 0x2a3d_0f6b_368c_aa96),
            (7, 3, 0xf81f_b90a_eca2_accd),
            (42, 19, 0x5ac1_1913_2b2f_b4e6),
            (u64::MAX, 5, 0x1637_b2d6_2b2c_57e7),
        ] {
            assert_eq!(eval_episode_seed(seed, i), want, "({seed}, {i})");
        }
    }

    #[test]
    fn demo_episode_seeds_are_pinned() {
        for (seed, episode, want) in [
            (0, 0, 0xa706_dd2f_4d19_7e6f),
            (0, 1, 0x08b4_fda8_c892_b50e),
            (7, 3, 0x6baa_7868_1a99_f995),
            (42, 19, 0xac27_5d31_3d8c_d273),
            (u64::MAX, 5, 0x3562_133a_936c_2870),
        ] {
            assert_eq!(
                demo_episode_seed(seed, episode),
                want,
                "({seed}, {episode})"
            );
        }
        assert_eq!(demo_sampled_step(0x1234_5678_9abc_def0, 17), 9);
        assert_eq!(demo_sampled_step(demo_episode_seed(1, 2), 500), 472);
        assert_eq!(demo_sampled_step(3, 1000), 664);
    }

    #[test]
    fn derived_seeds_are_pinned() {
        for (seed, tag, index, want) in [
            (0, 0, 0, 0xe220_a839_7b1d_cdaf),
            (7, stream::EVAL, 0, 0x9ceb_e8a6_d050_dd01),
            (7, stream::DEMOS, 3, 0x89fd_a772_33c2_51fe),
            (42, stream::MODEL, 0, 0x4b57_f930_4242_08eb),
            (u64::MAX, stream::TRAIN_EPISODES, 9, 0xde50_40e9_f1e1_09b0),
        ] {
            assert_eq!(
                derive_seed(seed, tag, index),
                want,
                "({seed}, {tag}, {index})"
            );
        }
    }

    #[test]
    fn streams_and_indices_differ() {
        let a = derive_seed(7, stream::EVAL, 0);
        assert_ne!(a, derive_seed(7, stream::EVAL, 1));
        assert_ne!(a, derive_seed(7, stream::TRAIN_EPISODES, 0));
        assert_ne!(a, derive_seed(8, stream::EVAL, 0));
        let seeds: std::collections::HashSet<u64> = (0..3)
            .flat_map(|s| (0..100).map(move |i| eval_episode_seed(s, i)))
            .collect();
        assert_eq!(seeds.len(), 300);
    }
}
