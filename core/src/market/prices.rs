//! Prices of annotated states.

use serde::{Deserialize, Serialize};

/// Prices in integer credits per annotated state, fixed when a run opens.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "utoipa", derive(utoipa::ToSchema))]
pub struct Prices {
    /// Price of one state inside an expert demonstration (offline).
    pub offline: u64,
    /// Price of one state the learner asks about (interactive).
    pub interactive: u64,
}
