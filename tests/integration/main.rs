//! Workspace integration tests.

mod harness;
mod server_grpc;
