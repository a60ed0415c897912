//! The wire contract of the annotation service.
//!
//! - [`annotation::v1`]: messages and the tonic client/server of `proto/annotation/v1/annotation.proto`.
//! - [`expert::v1`]: the expert worker protocol of `proto/expert/v1/expert.proto` (a process that
//!   answers batches of states with actions; the server calls it and does the metering).
//! - [`convert`]: `From`/`TryFrom` between those messages and the domain values of `stagger-core`
//!   (spaces, actions, prices, usage, demonstrations), the one place both the server and the learner
//!   convert them; each keeps only the conversions of its own types.

/// Protobuf packages.
pub mod annotation {
    /// Version 1 of the annotation API.
    #[allow(missing_docs, clippy::all)]
    pub mod v1 {
        tonic::include_proto!("annotation.v1");
    }
}

/// The expert worker protocol.
pub mod expert {
    /// Version 1 of the worker protocol.
    #[allow(missing_docs, clippy::all)]
    pub mod v1 {
        include!(concat!(env!("OUT_DIR"), "/expert/expert.v1.rs"));
    }
}

pub mod convert;

pub use annotation::v1;
pub use convert::ConversionError;

/// The encoded `FileDescriptorSet` of `annotation.proto`, which server reflection serves.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/annotation_descriptor.bin"));
