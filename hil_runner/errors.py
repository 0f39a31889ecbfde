"""Exceptions of the runner. Each message is one line: what went wrong and where."""

from __future__ import annotations


class RunnerError(Exception):
    """Base of every error the runner reports to the user."""


class BusOpenError(RunnerError, OSError):
    """A CAN bus could not be opened."""


class ControllerTimeoutError(RunnerError, TimeoutError):
    """The controller did not answer within the allowed time."""


class ControllerStartError(RunnerError):
    """The controller process did not come up (or announced a mismatched DBC/calibration)."""


class ProtocolError(RunnerError):
    """A frame broke the bench protocol (wrong step, missing answer, ...)."""
