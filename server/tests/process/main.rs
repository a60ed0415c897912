//! Tests that start the real `stagger-server` binary and try to break it: SIGKILL under load
//! (`crash`) and a bounded soak with memory and ledger checks (`soak`). `STAGGER_FULL=1` runs the
//! long form of each.

mod common;
mod crash;

mod soak;
