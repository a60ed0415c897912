//! Runs the learner.
fn main() {}
