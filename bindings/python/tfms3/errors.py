"""Exceptions raised by the tfms3 bindings.

Every failing C call returns a ``tfms3_status``; the bindings turn it into an instance of
the matching :class:`Error` subclass, carrying the library's message
(``tfms3_last_error_message()``), the numeric status and its name.
"""

from __future__ import annotations

from typing import Dict, Optional, Type

from . import _structs as _h

__all__ = [
    "Error",
    "LibraryError",
    "NullPointerError",
    "InvalidArgumentError",
    "DimensionMismatchError",
    "NonFiniteError",
    "CallbackFailedError",
    "IoError",
    "CorruptFileError",
    "InvalidStateError",
    "NotFoundError",
    "PanicError",
    "StoppedError",
    "BusyError",
    "error_for_status",
]


class Error(Exception):
    """Base class of every tfms3 error.

    Attributes:
        message: the library's message (or the bindings' own, for Python-side checks).
        status: the numeric ``tfms3_status`` (``None`` for errors raised by the bindings
            before reaching the library, e.g. :class:`LibraryError`).
        status_name: e.g. ``"TFMS3_NON_FINITE"``.
    """

    #: The ``tfms3_status`` value this class stands for (``None`` for the base class).
    STATUS: Optional[int] = None
    #: The C name of that status.
    STATUS_NAME: Optional[str] = None

    def __init__(self, message: str, status: Optional[int] = None) -> None:
        super().__init__(message)
        self.message = message
        self.status = status if status is not None else self.STATUS
        self.status_name = self.STATUS_NAME

    def __str__(self) -> str:
        if self.status_name:
            return f"{self.message} [{self.status_name}]"
        return self.message


class LibraryError(Error):
    """libtfms3 could not be found or loaded, or its version differs from the bindings'."""


class NullPointerError(Error):
    """A required pointer was NULL (TFMS3_NULL_POINTER)."""

    STATUS, STATUS_NAME = _h.TFMS3_NULL_POINTER, "TFMS3_NULL_POINTER"


class InvalidArgumentError(Error, ValueError):
    """An argument or configuration value is out of range, or a key is unknown."""

    STATUS, STATUS_NAME = _h.TFMS3_INVALID_ARGUMENT, "TFMS3_INVALID_ARGUMENT"


class DimensionMismatchError(Error, ValueError):
    """An array length does not match the agent or the environment."""

    STATUS, STATUS_NAME = _h.TFMS3_DIMENSION_MISMATCH, "TFMS3_DIMENSION_MISMATCH"


class NonFiniteError(Error, ValueError):
    """An observation, reward, action bound or return was NaN or infinite."""

    STATUS, STATUS_NAME = _h.TFMS3_NON_FINITE, "TFMS3_NON_FINITE"


class CallbackFailedError(Error):
    """An environment callback failed.

    When the callback was written in Python and raised, the original exception is this
    error's ``__cause__`` (``raise CallbackFailedError(...) from exc``) and also its
    :attr:`original` attribute.
    """

    STATUS, STATUS_NAME = _h.TFMS3_CALLBACK_FAILED, "TFMS3_CALLBACK_FAILED"

    def __init__(self, message: str, status: Optional[int] = None,
                 original: Optional[BaseException] = None) -> None:
        super().__init__(message, status)
        self.original = original


class IoError(Error):
    """A file could not be read or written."""

    STATUS, STATUS_NAME = _h.TFMS3_IO_ERROR, "TFMS3_IO_ERROR"


class CorruptFileError(Error):
    """A file is corrupt, truncated, of the wrong version or hostile."""

    STATUS, STATUS_NAME = _h.TFMS3_CORRUPT_FILE, "TFMS3_CORRUPT_FILE"


class InvalidStateError(Error):
    """The call is not valid in the agent's current state."""

    STATUS, STATUS_NAME = _h.TFMS3_INVALID_STATE, "TFMS3_INVALID_STATE"


class NotFoundError(Error):
    """A file (checkpoint, TabPFN model) was not found."""

    STATUS, STATUS_NAME = _h.TFMS3_NOT_FOUND, "TFMS3_NOT_FOUND"


class PanicError(Error):
    """A Rust panic was caught at the C boundary (a bug in tfms3; please report it)."""

    STATUS, STATUS_NAME = _h.TFMS3_PANIC, "TFMS3_PANIC"


class StoppedError(Error):
    """The operation was stopped by a host callback asking to stop (TFMS3_INTERRUPTED).

    Named so that it does not shadow Python's built-in ``InterruptedError``.
    """

    STATUS, STATUS_NAME = _h.TFMS3_INTERRUPTED, "TFMS3_INTERRUPTED"


class BusyError(Error):
    """The agent is already in a call: re-entered from one of its own callbacks (the
    library refuses it and changes nothing), or :meth:`Agent.close` while a call runs."""

    STATUS, STATUS_NAME = _h.TFMS3_BUSY, "TFMS3_BUSY"


_BY_STATUS: Dict[int, Type[Error]] = {
    cls.STATUS: cls
    for cls in (
        NullPointerError,
        InvalidArgumentError,
        DimensionMismatchError,
        NonFiniteError,
        CallbackFailedError,
        IoError,
        CorruptFileError,
        InvalidStateError,
        NotFoundError,
        PanicError,
        StoppedError,
        BusyError,
    )
    if cls.STATUS is not None
}


def error_for_status(status: int, message: str) -> Error:
    """Build the exception for a non-zero ``tfms3_status`` value."""
    cls = _BY_STATUS.get(int(status))
    if cls is None:
        err = Error(f"{message} (unknown status {status})", int(status))
        err.status_name = "TFMS3_UNKNOWN_STATUS"
        return err
    return cls(message, int(status))
