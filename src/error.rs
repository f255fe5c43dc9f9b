//! One error type for the whole library. The C ABI maps each [`ErrorKind`] to one
//! `tfms3_status` value (src/ffi/status.rs); nothing here knows about C.

use std::fmt;

/// What went wrong, in the categories a caller can act on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ErrorKind {
    /// A required argument was missing (the C boundary's NULL pointers).
    NullPointer,
    /// An argument or configuration value is out of range, or a key is unknown.
    InvalidArgument,
    /// An array length / dimension does not match the agent or environment.
    DimensionMismatch,
    /// An observation, reward, action bound or return was NaN or infinite.
    NonFinite,
    /// An environment callback (reset/step) failed.
    CallbackFailed,
    /// A file could not be read or written.
    Io,
    /// A file was read but is corrupt, truncated, of the wrong version or hostile.
    CorruptFile,
    /// The call is not valid in the current state (e.g. a search round before enough
    /// gradient snapshots exist).
    InvalidState,
    /// A model file (e.g. the TabPFN checkpoint) was not found.
    NotFound,
    /// The operation was stopped by a host callback asking to stop.
    Interrupted,
    /// The agent is already in a call: from a second thread, or from one of its own
    /// callbacks calling back into it. Nothing was done.
    Busy,
}

/// Library error: a kind plus a human-readable message.
#[derive(Clone, Debug, PartialEq)]
pub struct Error {
    /// The category.
    pub kind: ErrorKind,
    /// What happened, naming the argument, key or file.
    pub message: String,
}

/// The library's result type.
pub type Result<T> = std::result::Result<T, Error>;

/// Constructors, one per [`ErrorKind`].
impl Error {
    /// An error of `kind`.
    pub fn new(kind: ErrorKind, message: impl Into<String>) -> Self {
        Error { kind, message: message.into() }
    }
    /// An [`ErrorKind::Busy`] error.
    pub fn busy(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::Busy, message)
    }
    /// An [`ErrorKind::InvalidArgument`] error.
    pub fn invalid(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::InvalidArgument, message)
    }
    /// An [`ErrorKind::DimensionMismatch`] error.
    pub fn dim(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::DimensionMismatch, message)
    }
    /// An [`ErrorKind::NonFinite`] error.
    pub fn non_finite(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::NonFinite, message)
    }
    /// An [`ErrorKind::CallbackFailed`] error.
    pub fn callback(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::CallbackFailed, message)
    }
    /// An [`ErrorKind::Io`] error.
    pub fn io(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::Io, message)
    }
    /// An [`ErrorKind::CorruptFile`] error.
    pub fn corrupt(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::CorruptFile, message)
    }
    /// An [`ErrorKind::InvalidState`] error.
    pub fn state(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::InvalidState, message)
    }
    /// An [`ErrorKind::NotFound`] error.
    pub fn not_found(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::NotFound, message)
    }
    /// An [`ErrorKind::Interrupted`] error.
    pub fn interrupted(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::Interrupted, message)
    }
    /// An [`ErrorKind::NullPointer`] error: "`what` is NULL".
    pub fn null(what: &str) -> Self {
        Self::new(ErrorKind::NullPointer, format!("{what} is NULL"))
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}: {}", self.kind, self.message)
    }
}

impl std::error::Error for Error {}

/// Check that every value is finite *as the 32-bit float the library stores*: 1e300 is a
/// finite f64 but an infinite f32, and once stored it would poison the networks silently.
/// This is the one rule at every boundary (observations, rewards, bounds, env callback
/// outputs); `what` names the array in the error.
pub fn check_finite(values: &[f64], what: &str) -> Result<()> {
    match values.iter().position(|v| !f32_finite(*v)) {
        None => Ok(()),
        Some(i) => Err(Error::non_finite(format!(
            "{what}[{i}] is {} (must be finite as a 32-bit float, |x| <= 3.4e38)",
            values[i]
        ))),
    }
}

/// `path` names a regular file (symlinks followed): a missing one is NotFound, a directory,
/// FIFO, socket or device is InvalidArgument saying which, so that nothing blocks on a FIFO
/// or reads /dev/zero forever.
pub fn check_regular_file(path: &std::path::Path, what: &str) -> Result<()> {
    use std::os::unix::fs::FileTypeExt;
    let m = match std::fs::metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(Error::not_found(format!("{what} {} not found", path.display())))
        }
        Err(e) => return Err(Error::io(format!("{what} {}: {e}", path.display()))),
    };
    let t = m.file_type();
    let kind = if t.is_file() {
        return Ok(());
    } else if t.is_dir() {
        "a directory"
    } else if t.is_fifo() {
        "a FIFO"
    } else if t.is_socket() {
        "a socket"
    } else if t.is_block_device() || t.is_char_device() {
        "a device"
    } else {
        "not a regular file"
    };
    Err(Error::invalid(format!("{what} {} is {kind}, not a regular file", path.display())))
}

/// Whether `v` converts to a finite f32.
pub fn f32_finite(v: f64) -> bool {
    v.is_finite() && v.abs() <= f32::MAX as f64
}

/// `check_finite` for one scalar (`what` is its name).
pub fn check_finite_scalar(v: f64, what: &str) -> Result<()> {
    if f32_finite(v) {
        Ok(())
    } else {
        Err(Error::non_finite(format!("{what} is {v} (must be finite as a 32-bit float, |x| <= 3.4e38)")))
    }
}
