//! Workspace integration tests.

mod harness;
mod keys;
mod learner_e2e;
mod server_grpc;
mod server_http;
