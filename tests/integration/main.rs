//! Workspace integration tests.

mod harness;
mod server_grpc;
mod server_http;
mod learner_e2e;
