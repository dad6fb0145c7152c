//! Huginn's gRPC contract, compiled from `proto/huginn/v1/huginn.proto` (the only copy).

#![allow(clippy::large_enum_variant, clippy::doc_lazy_continuation)]

pub mod client;

pub mod v1 {
    tonic::include_proto!("huginn.v1");

    /// The encoded descriptors of `huginn.v1`, for server reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("huginn_descriptor");
}
