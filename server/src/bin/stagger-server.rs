//! Runs the annotation server.
fn main() {}
