"""Exceptions that carry a one-line message for the user.

Every error caused by bad input (a missing file, a wrong shape, a degenerate
calibration) is raised as a :class:`FluorotrackError` subclass whose message names the
file (or key) and the problem in one line. The command line prints that line and exits
with status 2; no traceback is shown.
"""

from __future__ import annotations


class FluorotrackError(Exception):
    """Base class of all errors meant to be read by a user."""


class InputError(FluorotrackError, ValueError):
    """Bad input: a missing or unreadable file, a wrong shape, an unknown key."""


class CalibrationError(FluorotrackError, ValueError):
    """A camera cannot be estimated from the data given (too few or degenerate points)."""


class DataFetchError(FluorotrackError, RuntimeError):
    """The real CT could not be fetched or failed its checksum."""
