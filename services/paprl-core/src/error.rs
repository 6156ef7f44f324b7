//! The shared vocabulary's one error type. Each variant's message names the field or value and
//! what is allowed, because these messages reach users through every service.

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CoreError {
    // A bad value is echoed at most 64 characters long (a megabyte-long name must not come back).
    #[error("unknown class {}; expected one of: rotating-wall, arc-wall", crate::text::echo(.0))]
    UnknownClass(String),
    #[error("kind = {}; expected \"reward\" or \"transition\"", crate::text::echo(.0))]
    UnknownKind(String),
    #[error("action has {got} values; {class} expects {expected} ({names})")]
    ActionLength { class: &'static str, got: usize, expected: usize, names: String },
    #[error("action[{index}] ({name}) = {value} is not finite")]
    ActionNotFinite { index: usize, name: &'static str, value: f64 },
    #[error("action[{index}] ({name}) = {value} is outside [{min}, {max}] {unit}")]
    ActionOutOfRange { index: usize, name: &'static str, value: f64, min: f64, max: f64, unit: &'static str },
    #[error("{field} has {got} values; expected {expected}")]
    WrongLength { field: String, got: usize, expected: usize },
    #[error("{field}[{index}] = {value} is not finite")]
    NotFinite { field: String, index: usize, value: f64 },
    #[error("{field}[{index}] ({name}) = {} is outside [{min}, {max}] {unit}; no ball of this world has it", crate::text::compact(*.value))]
    Implausible { field: String, index: usize, name: &'static str, value: f64, min: f64, max: f64, unit: &'static str },
    #[error("info.metadata_json: {0}")]
    Metadata(String),
    /// A TLS file that cannot be read or used (the message names the flag).
    #[error("{0}")]
    Tls(String),
    /// An address that cannot be dialled (the message names it and the expected form).
    #[error("{0}")]
    Address(String),
    /// A health check that did not say SERVING (the message says what it said, or that it was late).
    #[error("{0}")]
    Health(String),
}
