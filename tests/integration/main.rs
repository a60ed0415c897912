//! Workspace integration tests.

mod harness;
mod server_grpc;
mod learner_e2e;
