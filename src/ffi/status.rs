//! The one status enum of the C ABI, and how core error kinds map onto it.

use crate::error::ErrorKind;
use std::ffi::{c_char, c_int, CStr};

/// Status code returned by every fallible C function. `TFMS3_OK` (0) is success;
/// every other value comes with a message from `tfms3_last_error_message()`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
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
    /// The agent is already in a call (from another thread, or re-entered from one of its
    /// own callbacks): nothing was done and the agent is unchanged.
    TFMS3_BUSY = 12,
}

use tfms3_status::*;

impl tfms3_status {
    /// Every status, in numeric order (`ALL[i] as c_int == i`).
    pub(crate) const ALL: [tfms3_status; 13] = [
        TFMS3_OK,
        TFMS3_NULL_POINTER,
        TFMS3_INVALID_ARGUMENT,
        TFMS3_DIMENSION_MISMATCH,
        TFMS3_NON_FINITE,
        TFMS3_CALLBACK_FAILED,
        TFMS3_IO_ERROR,
        TFMS3_CORRUPT_FILE,
        TFMS3_INVALID_STATE,
        TFMS3_NOT_FOUND,
        TFMS3_PANIC,
        TFMS3_INTERRUPTED,
        TFMS3_BUSY,
    ];

    pub(crate) fn from_c(v: c_int) -> Option<tfms3_status> {
        usize::try_from(v).ok().and_then(|i| Self::ALL.get(i).copied())
    }

    pub(crate) fn name(self) -> &'static CStr {
        match self {
            TFMS3_OK => c"TFMS3_OK",
            TFMS3_NULL_POINTER => c"TFMS3_NULL_POINTER",
            TFMS3_INVALID_ARGUMENT => c"TFMS3_INVALID_ARGUMENT",
            TFMS3_DIMENSION_MISMATCH => c"TFMS3_DIMENSION_MISMATCH",
            TFMS3_NON_FINITE => c"TFMS3_NON_FINITE",
            TFMS3_CALLBACK_FAILED => c"TFMS3_CALLBACK_FAILED",
            TFMS3_IO_ERROR => c"TFMS3_IO_ERROR",
            TFMS3_CORRUPT_FILE => c"TFMS3_CORRUPT_FILE",
            TFMS3_INVALID_STATE => c"TFMS3_INVALID_STATE",
            TFMS3_NOT_FOUND => c"TFMS3_NOT_FOUND",
            TFMS3_PANIC => c"TFMS3_PANIC",
            TFMS3_INTERRUPTED => c"TFMS3_INTERRUPTED",
            TFMS3_BUSY => c"TFMS3_BUSY",
        }
    }
}

impl From<ErrorKind> for tfms3_status {
    fn from(k: ErrorKind) -> Self {
        match k {
            ErrorKind::NullPointer => TFMS3_NULL_POINTER,
            ErrorKind::InvalidArgument => TFMS3_INVALID_ARGUMENT,
            ErrorKind::DimensionMismatch => TFMS3_DIMENSION_MISMATCH,
            ErrorKind::NonFinite => TFMS3_NON_FINITE,
            ErrorKind::CallbackFailed => TFMS3_CALLBACK_FAILED,
            ErrorKind::Io => TFMS3_IO_ERROR,
            ErrorKind::CorruptFile => TFMS3_CORRUPT_FILE,
            ErrorKind::InvalidState => TFMS3_INVALID_STATE,
            ErrorKind::NotFound => TFMS3_NOT_FOUND,
            ErrorKind::Interrupted => TFMS3_INTERRUPTED,
            ErrorKind::Busy => TFMS3_BUSY,
        }
    }
}

/// A short static name for a status value, e.g. "TFMS3_NON_FINITE" (never NULL;
/// "TFMS3_UNKNOWN_STATUS" for a value that is not a `tfms3_status`).
#[no_mangle]
pub extern "C" fn tfms3_status_name(status: c_int) -> *const c_char {
    super::guard_or_default(|| tfms3_status::from_c(status).map_or(c"TFMS3_UNKNOWN_STATUS", tfms3_status::name).as_ptr())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn all_is_in_numeric_order() {
        for (i, s) in tfms3_status::ALL.iter().enumerate() {
            assert_eq!(*s as usize, i);
            assert_eq!(tfms3_status::from_c(i as c_int), Some(*s));
        }
        assert_eq!(tfms3_status::from_c(-1), None);
        assert_eq!(tfms3_status::from_c(13), None);
    }
}
