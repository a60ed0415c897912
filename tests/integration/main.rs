//! Workspace integration tests.

// The shared harness (the crate's library), reachable as `crate::harness` in every module.
use stagger_tests::harness;

mod admission;
mod browser;
mod connections;
mod dashboard_page;
mod experiments;
mod expert_worker;
mod faults;
mod grpc_conveniences;
mod hostile;
mod human_page;
mod human_queue;
mod keys;
mod learner_e2e;
mod load_tool;
mod onnx_expert;
mod openapi_conformance;
mod python_client;
mod replicas;
mod sampled_expert;
mod server_grpc;
mod server_http;
