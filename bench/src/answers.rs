//! What the drivers deliver: the labels an answered request brought, the run the load uses.

use serde::Serialize;
use stagger_client::ClientError;

/// What one answered request delivered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Delivered {
    /// Labels received: actions for annotate, delivered steps for demonstrate.
    pub labels: u64,
    /// Credits the response says the request cost.
    pub charged: u64,
    /// True for an idempotent replay (nothing was charged now).
    pub replayed: bool,
}

/// A run, as `OpenRun`, `GetRun` or `/v1/runs` answer it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct RunStatus {
    /// Identifier.
    pub run_id: String,
    /// The run's expert.
    pub expert: String,
    /// Closed runs refuse new charges.
    pub closed: bool,
}

impl Delivered {
    /// The labels of an annotate response with `actions` actions for `n` states: any other number
    /// of actions is a `bad response`.
    pub(crate) fn checked(
        n: usize,
        actions: usize,
        charged: u64,
        replayed: bool,
    ) -> Result<Self, ClientError> {
        if actions != n {
            return Err(ClientError::bad_response(format!(
                "{actions} actions for {n} states"
            )));
        }
        Ok(Self {
            labels: n as u64,
            charged,
            replayed,
        })
    }
}
