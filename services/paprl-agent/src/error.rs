//! The agent crate's one error type, and its one mapping to a gRPC status.

use std::path::PathBuf;

use tonic::Status;

#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// A request the agent cannot take as sent (shape, range, finiteness).
    #[error("{0}")]
    InvalidArgument(String),
    /// A well-formed request that does not fit the agent's state (unknown episode, other object).
    #[error("{0}")]
    FailedPrecondition(String),
    /// A flag or hyperparameter out of its range; the message names the flag.
    #[error("{0}")]
    Config(String),
    /// A model that does not fit this agent's (inheritance, import): the message says why.
    #[error("{0}")]
    Model(String),
    /// A checkpoint or model file that cannot be read, written or used.
    #[error("{}: {reason}", path.display())]
    File { path: PathBuf, reason: String },
    /// Model or checkpoint bytes that are not valid safetensors.
    #[error("not a valid safetensors file: {0}")]
    Format(String),
    /// A file's size and the limit (`checkpoint::MAX_FILE_BYTES`).
    #[error("file is {0} bytes; at most {1}")]
    TooLarge(u64, u64),
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// The math library failed (a bug or resource exhaustion, never a request's content).
    #[error("tensor computation failed: {0}")]
    Tensor(#[from] candle_core::Error),
    /// The class registry could not be reached (or did not answer in time): worth retrying.
    #[error("registry: {0}")]
    Registry(String),
    /// The class registry answered and refused (bad upload, wrong token): retrying is futile.
    #[error("registry refused: {0}")]
    RegistryRefused(String),
    /// The process could not start, join or serve (the message says which and why).
    #[error("{0}")]
    Process(String),
    #[error("serving: {0}")]
    Transport(#[from] tonic::transport::Error),
}

impl AgentError {
    /// Prefixes a file error with its path.
    pub fn at(self, path: &std::path::Path) -> AgentError {
        match self {
            e @ AgentError::File { .. } => e,
            e => AgentError::File { path: path.to_path_buf(), reason: e.to_string() },
        }
    }
}

impl From<paprl_core::CoreError> for AgentError {
    fn from(e: paprl_core::CoreError) -> Self {
        AgentError::InvalidArgument(e.to_string())
    }
}

impl From<AgentError> for Status {
    fn from(e: AgentError) -> Status {
        match e {
            AgentError::InvalidArgument(m) => Status::invalid_argument(m),
            AgentError::FailedPrecondition(m) => Status::failed_precondition(m),
            AgentError::Registry(m) => Status::unavailable(m),
            AgentError::RegistryRefused(m) => Status::failed_precondition(m),
            e @ (AgentError::Config(_) | AgentError::Model(_) | AgentError::Format(_)) => {
                Status::invalid_argument(e.to_string())
            }
            e @ AgentError::TooLarge(..) => Status::resource_exhausted(e.to_string()),
            e @ (AgentError::File { .. }
            | AgentError::Io(_)
            | AgentError::Tensor(_)
            | AgentError::Process(_)
            | AgentError::Transport(_)) => Status::internal(e.to_string()),
        }
    }
}

pub type Result<T, E = AgentError> = std::result::Result<T, E>;
