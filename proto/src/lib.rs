//! The wire contract of the annotation service.
//!
//! - [`annotation::v1`]: messages and the tonic client/server of `proto/annotation/v1/annotation.proto`.
//!
//! Conversions between these messages and the domain types of `stagger-core` live with the crates that
//! use both (server and learner), so this crate stays the contract and nothing else.

/// Protobuf packages.
pub mod annotation {
    /// Version 1 of the annotation API.
    #[allow(missing_docs, clippy::all)]
    pub mod v1 {
        tonic::include_proto!("annotation.v1");
    }
}

pub use annotation::v1;
