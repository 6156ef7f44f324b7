//! The harness crate's one error type.

#[derive(Debug, thiserror::Error)]
pub enum LabError {
    #[error(transparent)]
    Env(#[from] paprl_env::EnvError),
    #[error(transparent)]
    Agent(#[from] paprl_agent::AgentError),
    #[error("{context}: {source}")]
    Io { context: String, source: std::io::Error },
    /// A child process that did not start, report its address, or turn healthy; the message
    /// says which and where its log is.
    #[error("{0}")]
    Process(String),
    /// An experiment preset that cannot be used; the message names the file and field.
    #[error("{0}")]
    Preset(String),
    /// Recording episodes from a live viewer failed; the message names the address.
    #[error("{0}")]
    Record(String),
    /// A benchmark that could not run, or whose kernels disagreed; the message says which.
    #[error("{0}")]
    Bench(String),
    /// Writing a report (a benchmark's table) to its output failed.
    #[error("writing the report: {0}")]
    Output(#[from] std::io::Error),
}

impl LabError {
    pub fn io(context: impl Into<String>) -> impl FnOnce(std::io::Error) -> LabError {
        let context = context.into();
        move |source| LabError::Io { context, source }
    }
}
