"""Exception tree of the controller package (built on built-ins, one-line messages)."""

from __future__ import annotations


class ControllerError(Exception):
    """Base of every error the controller package raises on purpose."""


class CalibrationError(ControllerError, ValueError):
    """A calibration file or object is malformed: names the file (or table) and the problem."""


class TableError(CalibrationError):
    """A fixed-point table is inconsistent (shape, dtype range, axis spacing)."""


class StrategyError(ControllerError, ValueError):
    """``decide`` was called with an unknown strategy name or impossible inputs."""
