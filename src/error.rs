//! One error type for the whole library, and the one status enum of the C ABI.

use std::fmt;

/// Status code returned by every fallible C function. `TFMS3_OK` (0) is success;
/// every other value comes with a message from `tfms3_last_error_message()`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[allow(non_camel_case_types)]
pub enum tfms3_status {
    /// Success.
    TFMS3_OK = 0,
    /// A required pointer argument was NULL.
    TFMS3_NULL_POINTER = 1,
    /// An argument or configuration value is out of range, or a key is unknown.
    TFMS3_INVALID_ARGUMENT = 2,
    /// An array length / dimension does not match the agent or environment.
    TFMS3_DIMENSION_MISMATCH = 3,
    /// An observation, reward, action bound or return was NaN or infinite.
    TFMS3_NON_FINITE = 4,
    /// An environment callback (reset/step) returned a non-zero status.
    TFMS3_CALLBACK_FAILED = 5,
    /// A file could not be read or written.
    TFMS3_IO_ERROR = 6,
    /// A file was read but is corrupt, truncated, of the wrong version or hostile.
    TFMS3_CORRUPT_FILE = 7,
    /// The call is not valid in the agent's current state (e.g. a search round before
    /// enough gradient snapshots exist).
    TFMS3_INVALID_STATE = 8,
    /// A model file (e.g. the TabPFN checkpoint) was not found.
    TFMS3_NOT_FOUND = 9,
    /// A Rust panic was caught at the C boundary (a bug in tfms3; please report it).
    TFMS3_PANIC = 10,
    /// The operation was stopped by a host callback asking to stop.
    TFMS3_INTERRUPTED = 11,
}

/// Library error: a status plus a human-readable message.
#[derive(Clone, Debug, PartialEq)]
pub struct Error {
    pub status: tfms3_status,
    pub message: String,
}

pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    pub fn new(status: tfms3_status, message: impl Into<String>) -> Self {
        Error { status, message: message.into() }
    }
    pub fn invalid(message: impl Into<String>) -> Self {
        Self::new(tfms3_status::TFMS3_INVALID_ARGUMENT, message)
    }
    pub fn dim(message: impl Into<String>) -> Self {
        Self::new(tfms3_status::TFMS3_DIMENSION_MISMATCH, message)
    }
    pub fn non_finite(message: impl Into<String>) -> Self {
        Self::new(tfms3_status::TFMS3_NON_FINITE, message)
    }
    pub fn callback(message: impl Into<String>) -> Self {
        Self::new(tfms3_status::TFMS3_CALLBACK_FAILED, message)
    }
    pub fn io(message: impl Into<String>) -> Self {
        Self::new(tfms3_status::TFMS3_IO_ERROR, message)
    }
    pub fn corrupt(message: impl Into<String>) -> Self {
        Self::new(tfms3_status::TFMS3_CORRUPT_FILE, message)
    }
    pub fn state(message: impl Into<String>) -> Self {
        Self::new(tfms3_status::TFMS3_INVALID_STATE, message)
    }
    pub fn not_found(message: impl Into<String>) -> Self {
        Self::new(tfms3_status::TFMS3_NOT_FOUND, message)
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}: {}", self.status, self.message)
    }
}

impl std::error::Error for Error {}

/// Check that every value is finite; `what` names the array in the error.
pub fn check_finite(values: &[f64], what: &str) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(Error::non_finite(format!("{what}[{i}] is {} (must be finite)", values[i]))),
    }
}
