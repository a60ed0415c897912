//! The shared support of the workspace's integration test binaries (`integration/`, `bridged/`).
//!
//! - [`harness`]: a real server on 127.0.0.1:0 with a temporary ledger (SQLite, or a scratch
//!   PostgreSQL database), authenticated clients, and the helpers the tests share.

pub mod harness;
