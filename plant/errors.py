"""The plant's exception tree.

Every error the plant raises on purpose derives from :class:`PlantError`, and the
ones caused by a bad input also derive from :class:`ValueError`, so callers can catch
either the package's tree or the built-in. Messages are one line and name what,
where (file, line, key), the value and the limit.
"""

from __future__ import annotations


class PlantError(Exception):
    """Base of every error raised by the ``plant`` package."""


class CycleFileError(PlantError, ValueError):
    """A drive-cycle file is missing, unreadable or malformed (names file, line, problem)."""


class ComponentFileError(PlantError, ValueError):
    """A component map file (engine, motor, battery) is missing, unreadable or malformed."""


class ConfigError(PlantError, ValueError):
    """A plant parameter or configuration file is invalid (names key, file, value, limit)."""


class CommandError(PlantError, ValueError):
    """A command handed to :meth:`plant.model.Plant.step` is not a valid command."""


class SimulationError(PlantError):
    """The plant was used out of order (e.g. stepped after the cycle ended)."""
