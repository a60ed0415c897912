//! The values the seller of expert labels and its buyers agree on: prices, spending, demonstrations.
//!
//! The server's API, its ledger and the learner use these same types, so a field added here reaches
//! every side at once (and the protobuf conversions in `stagger-proto` break the build until it is
//! carried over the wire).
//!
//! - [`prices`]: [`Prices`], credits per offline and per interactive state, and what a number of
//!   states costs (the one price rule).
//! - [`usage`]: [`Totals`] (counts and costs by kind) and [`Usage`] (totals against a budget).
//! - [`demo`]: [`DemoMode`], [`DemoStep`], [`DemoTrajectory`], a delivered expert demonstration,
//!   and [`roll_out_demonstration`], the one way one is rolled out (by the server and by the
//!   learner's in-process stand-in).

pub mod demo;
pub mod prices;
pub mod usage;

pub use demo::{DemoError, DemoMode, DemoSpec, DemoStep, DemoTrajectory, roll_out_demonstration};
pub use prices::Prices;
pub use usage::{Totals, Usage};
