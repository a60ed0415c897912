//! Workspace integration tests.

mod faults;
mod harness;
mod hostile;
mod learner_e2e;
mod server_grpc;
mod server_http;
