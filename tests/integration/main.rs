//! Workspace integration tests.

mod admission;
mod connections;
mod faults;
mod grpc_conveniences;
mod harness;
mod hostile;
mod keys;
mod learner_e2e;
mod load_tool;
mod replicas;
mod server_grpc;
mod server_http;
