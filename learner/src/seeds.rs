//! Seed derivation: every random stream of a run is a pure function of the run's seed. The
//! derivation lives in core ([`stagger_core::seed`]), next to the evaluation's and the
//! demonstrations' own, so that the three share one SplitMix64.

pub use stagger_core::seed::{derive_seed, stream};
