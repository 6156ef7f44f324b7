//! The registry's one error type, and its one mapping to a gRPC status: a version that is not
//! there is NOT_FOUND (also when the store says so), an unreachable or failing store is
//! UNAVAILABLE, a refused upload INVALID_ARGUMENT or RESOURCE_EXHAUSTED.

use tonic::{Code, Status};

#[derive(Debug, thiserror::Error)]
pub enum RegistryError {
    #[error("{0}")]
    InvalidArgument(String),
    #[error("{0}")]
    NotFound(String),
    #[error("{0}")]
    Unauthenticated(String),
    #[error("{0}")]
    ResourceExhausted(String),
    #[error("store {0}: {1}")]
    Open(String, String),
    #[error("store: {0}")]
    Backend(#[from] object_store::Error),
    #[error("stored object {0} is corrupt: {1}")]
    Corrupt(String, String),
    #[error("{0}")]
    Internal(String),
    #[error("serving: {0}")]
    Transport(#[from] tonic::transport::Error),
}

impl RegistryError {
    /// The gRPC code of this error.
    pub fn code(&self) -> Code {
        match self {
            RegistryError::InvalidArgument(_) => Code::InvalidArgument,
            RegistryError::NotFound(_) | RegistryError::Backend(object_store::Error::NotFound { .. }) => Code::NotFound,
            RegistryError::Unauthenticated(_) => Code::Unauthenticated,
            RegistryError::ResourceExhausted(_) => Code::ResourceExhausted,
            RegistryError::Open(..) | RegistryError::Backend(_) => Code::Unavailable,
            RegistryError::Corrupt(..) | RegistryError::Internal(_) | RegistryError::Transport(_) => Code::Internal,
        }
    }
}

impl From<RegistryError> for Status {
    fn from(e: RegistryError) -> Status {
        Status::new(e.code(), e.to_string())
    }
}

impl From<paprl_core::CoreError> for RegistryError {
    fn from(e: paprl_core::CoreError) -> Self {
        RegistryError::InvalidArgument(e.to_string())
    }
}
