//! Workspace integration tests.

mod admission;
mod connections;
mod dashboard_page;
mod faults;
mod grpc_conveniences;
mod harness;
mod hostile;
mod keys;
mod learner_e2e;
mod load_tool;
mod python_client;
mod replicas;
mod server_grpc;
mod server_http;
