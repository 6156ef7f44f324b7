//! Generated code for the `paprl.v1` protocol (protos in `proto/paprl/v1/`) and the encoded
//! file descriptor set that every server registers with gRPC reflection.
//!
//! Nothing hand-written lives here besides the re-exports: the wire contract is the protos.

pub mod v1 {
    #![allow(clippy::all, missing_docs)]
    tonic::include_proto!("paprl.v1");
}

/// Encoded `FileDescriptorSet` of all `paprl.v1` protos, for `tonic-reflection`.
pub const FILE_DESCRIPTOR_SET: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/paprl_descriptor.bin"));
