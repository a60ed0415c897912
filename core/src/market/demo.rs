//! Expert demonstrations as the seller delivers them.

use serde::{Deserialize, Serialize};

use crate::space::Action;

/// How the seller samples states from each demonstration episode.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "utoipa", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum DemoMode {
    /// Every state of every episode (one offline annotation per state).
    #[default]
    Full,
    /// One uniformly drawn state per episode (state-sampled behaviour cloning).
    OneStatePerEpisode,
}

/// One step of an expert demonstration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "utoipa", derive(utoipa::ToSchema))]
pub struct DemoStep {
    /// Time step in the episode (0 = reset state).
    pub t: u32,
    /// The state.
    pub state: Vec<f32>,
    /// The expert's action on it.
    pub action: Action,
    /// Reward of taking the action.
    pub reward: f64,
    /// The step ended the episode inside the MDP.
    pub terminated: bool,
    /// The step hit the time limit.
    pub truncated: bool,
}

/// One delivered expert trajectory, or in [`DemoMode::OneStatePerEpisode`] the one sampled step of it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "utoipa", derive(utoipa::ToSchema))]
pub struct DemoTrajectory {
    /// Episode index within the request.
    pub episode: u32,
    /// Environment seed of the episode.
    pub env_seed: u64,
    /// Delivered (charged) steps.
    pub steps: Vec<DemoStep>,
    /// Undiscounted return of the whole episode.
    pub episode_return: f64,
    /// Length of the whole episode.
    pub episode_length: u32,
    /// Credits charged for the delivered steps.
    pub charged: u64,
    /// True for an idempotent replay (nothing new was charged).
    pub replayed: bool,
}
