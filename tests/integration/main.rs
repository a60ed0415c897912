//! Workspace integration tests.

mod connections;
mod harness;
mod learner_e2e;
mod server_grpc;
mod server_http;
