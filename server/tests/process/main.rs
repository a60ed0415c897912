//! Tests that start the real `stagger-server` binary and try to break it: SIGKILL under load
//! (`crash`), a bounded soak with memory and ledger checks (`soak`), the bridge's workers
//! dying with a killed server (`workers`), and idle connections under a low open-file limit
//! (`file_limits`). `STAGGER_FULL=1` runs the
//! long form of each.

mod common;
mod crash;
mod file_limits;

mod soak;
mod workers;
