//! The wire contract of the annotation service.
//!
//! - [`annotation::v1`]: messages and the tonic client/server of `proto/annotation/v1/annotation.proto`.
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

pub mod convert;

pub use annotation::v1;
pub use convert::ConversionError;

/// The encoded `FileDescriptorSet` of `annotation.proto`, which server reflection serves.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/annotation_descriptor.bin"));
