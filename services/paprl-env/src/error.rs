//! The environment crate's one error type, and its one mapping to a gRPC status. Messages name
//! the field or flag and what is allowed.

use tonic::Status;

#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error("{0}")]
    InvalidArgument(String),
    #[error("{0}")]
    NotFound(String),
    #[error("{0}")]
    FailedPrecondition(String),
    #[error("{0}")]
    ResourceExhausted(String),
    #[error("{0}")]
    Unauthenticated(String),
    /// The name, and the built-in scenes' names (given by `scene.rs`, which owns them).
    #[error("unknown scene {0:?}; built-in scenes: {names}, crowd-N for N in 1..=512 (or the path of a TOML file)", names = .1.join(", "))]
    UnknownScene(String, &'static [&'static str]),
    #[error("no such scene file {0} (built-in scenes: {names})", names = .1.join(", "))]
    NoSuchSceneFile(String, &'static [&'static str]),
    #[error("reading scene file {path}: {source}")]
    SceneIo { path: String, source: std::io::Error },
    #[error("parsing scene file {path}: {source}")]
    SceneParse { path: String, source: Box<toml::de::Error> },
    #[error("scene {scene}: {field}: {reason}")]
    SceneInvalid { scene: String, field: String, reason: String },
    /// The server could not start or serve (the message says which and why).
    #[error("{0}")]
    Process(String),
    #[error("serving: {0}")]
    Transport(#[from] tonic::transport::Error),
}

impl From<EnvError> for Status {
    fn from(e: EnvError) -> Status {
        match e {
            EnvError::InvalidArgument(m) => Status::invalid_argument(m),
            EnvError::NotFound(m) => Status::not_found(m),
            EnvError::FailedPrecondition(m) => Status::failed_precondition(m),
            EnvError::ResourceExhausted(m) => Status::resource_exhausted(m),
            EnvError::Unauthenticated(m) => Status::unauthenticated(m),
            e @ (EnvError::UnknownScene(..)
            | EnvError::NoSuchSceneFile(..)
            | EnvError::SceneParse { .. }
            | EnvError::SceneInvalid { .. }) => Status::invalid_argument(e.to_string()),
            e @ (EnvError::SceneIo { .. } | EnvError::Process(_) | EnvError::Transport(_)) => {
                Status::internal(e.to_string())
            }
        }
    }
}
