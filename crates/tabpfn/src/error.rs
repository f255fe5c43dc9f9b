//! The crate's error type: a kind plus a human-readable message.

use std::fmt;

/// What went wrong, coarsely (for callers that map errors onto their own codes).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum ErrorKind {
    /// An argument or setting is out of range.
    InvalidArgument,
    /// An array length / dimension does not match.
    DimensionMismatch,
    /// A value that must be finite is NaN or infinite.
    NonFinite,
    /// A file could not be read.
    Io,
    /// A checkpoint was read but is corrupt, truncated, of the wrong kind or hostile.
    Corrupt,
    /// The call is not valid in the current state (e.g. `predict` before `fit`).
    InvalidState,
    /// A checkpoint file was not found.
    NotFound,
}

/// Error of every fallible function of this crate.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Error {
    kind: ErrorKind,
    message: String,
}

/// `Result` with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// An error of `kind` with `message`.
    pub fn new(kind: ErrorKind, message: impl Into<String>) -> Self {
        Error { kind, message: message.into() }
    }
    /// The kind.
    pub fn kind(&self) -> ErrorKind {
        self.kind
    }
    /// The message (without the kind).
    pub fn message(&self) -> &str {
        &self.message
    }
}

/// `Error::invalid(message)` etc.: one constructor per kind, for this crate's code.
macro_rules! constructors {
    ($($name:ident => $kind:ident),* $(,)?) => {
        impl Error {
            $(pub(crate) fn $name(message: impl Into<String>) -> Self {
                Self::new(ErrorKind::$kind, message)
            })*
        }
    };
}
constructors!(
    invalid => InvalidArgument,
    dim => DimensionMismatch,
    non_finite => NonFinite,
    io => Io,
    corrupt => Corrupt,
    state => InvalidState,
    not_found => NotFound,
);

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}: {}", self.kind, self.message)
    }
}

impl std::error::Error for Error {}

/// Check that every value is finite; `what` names the array in the error.
///
/// Reproduces the `y` check of `sklearn.utils.validation._check_y` (`_assert_all_finite`) that
/// `tabpfn.utils.validate_Xy_fit` reaches through `validate_data` (scikit-learn 1.2-1.6, as tabpfn 2.2.1
/// requires).
pub(crate) fn check_finite(values: &[f64], what: &str) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(Error::non_finite(format!("{what}[{i}] is {} (must be finite)", values[i]))),
    }
}
