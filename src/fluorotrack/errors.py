"""Exceptions that carry a one-line message for the user.

Every error caused by bad input (a missing file, a wrong shape, a degenerate
calibration) is raised as a :class:`FluorotrackError` subclass whose message names the
file (or key) and the problem in one line. The command line prints that line and exits
with status 2; no traceback is shown.
"""

from __future__ import annotations


class FluorotrackError(Exception):
    """Base class of all errors meant to be read by a user.

    Parameters
    ----------
    message : str
        One line, ``"path: what is wrong"`` where a file is to blame.
    file : path-like, optional
        The file to blame, when the message does not start with it (the command line's
        ``--json`` error object reports it as ``file``).
    """

    def __init__(self, message: object = "", *, file: object = None) -> None:
        super().__init__(message)
        self.file = None if file is None else str(file)


class InputError(FluorotrackError, ValueError):
    """Bad input: a missing or unreadable file, a wrong shape, an unknown key."""


class CalibrationError(FluorotrackError, ValueError):
    """A camera cannot be estimated from the data given (too few or degenerate points)."""


class RunInterrupted(FluorotrackError, RuntimeError):
    """The run was stopped by a signal (SIGTERM, SIGHUP) before it finished."""


class DataFetchError(FluorotrackError, RuntimeError):
    """The real CT could not be fetched or failed its checksum."""
