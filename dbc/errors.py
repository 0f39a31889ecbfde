"""The one exception tree of the ``dbc`` package.

Every message is one line: what, where (file or message/signal), the value and the limit.
Catch :class:`DbcError` for "anything the DBC layer refused", :class:`DecodeError` for
"this received frame is not usable" (the receive path never raises anything else on
garbage input), :class:`EncodeError` (also a :class:`ValueError`) for "the caller asked
to send something the DBC cannot carry".
"""

from __future__ import annotations

from typing import Any


class DbcError(Exception):
    """Base of every error raised by the ``dbc`` package."""

    def __str__(self) -> str:
        # KeyError subclasses would otherwise print the message quoted.
        return str(self.args[0]) if self.args else self.__class__.__name__


class DbcFileError(DbcError):
    """The DBC file cannot be read, does not parse, or breaks the bench's conventions."""

    def __init__(self, path: object, problem: str) -> None:
        problem = " ".join(str(problem).split())  # one line, whatever cantools said
        super().__init__(f"{path}: {problem}")
        self.path = path
        self.problem = problem


class ConfigError(DbcError, ValueError):
    """A bad parameter given to the package (timeout, max delta, frame id)."""


class UnknownMessageError(DbcError, KeyError):
    """A message name that is not in the DBC."""

    def __init__(self, name: str) -> None:
        super().__init__(f"unknown message {name!r}: not in the DBC")
        self.name = name


# --- transmit side -------------------------------------------------------------------


class EncodeError(DbcError, ValueError):
    """The caller's signal values cannot be encoded."""


class EncodeSignalError(EncodeError):
    """Missing or unknown signal names for a message (the codec owns counter and CRC)."""

    def __init__(self, message: str, missing: list[str], unknown: list[str]) -> None:
        parts = []
        if missing:
            parts.append(f"missing {', '.join(sorted(missing))}")
        if unknown:
            parts.append(f"unknown {', '.join(sorted(unknown))}")
        super().__init__(f"{message}: bad signal set: {'; '.join(parts)}")
        self.message = message
        self.missing = sorted(missing)
        self.unknown = sorted(unknown)


class EncodeRangeError(EncodeError):
    """A value outside the DBC [min|max] of its signal (or not a finite number)."""

    def __init__(
        self, message: str, signal: str, value: Any, minimum: float, maximum: float, unit: str = ""
    ) -> None:
        u = f" {unit}" if unit else ""
        super().__init__(
            f"{message}.{signal} = {value!r}{u} is outside the DBC range "
            f"[{minimum:.12g}, {maximum:.12g}]{u}"
        )
        self.message = message
        self.signal = signal
        self.value = value
        self.minimum = minimum
        self.maximum = maximum


# --- receive side --------------------------------------------------------------------


class DecodeError(DbcError):
    """A received frame that must not be used. ``frame_id`` is the arbitration id."""

    frame_id: int | None = None
    name: str | None = None


class UnknownFrameError(DecodeError):
    """Arbitration id not in the DBC (extended ids never are: the DBC is 11-bit only)."""

    def __init__(self, frame_id: int, extended: bool = False) -> None:
        kind = "extended" if extended else "standard"
        super().__init__(f"unknown frame: {kind} id 0x{frame_id:X} is not in the DBC")
        self.frame_id = frame_id
        self.extended = extended


class FrameFormatError(DecodeError):
    """Remote, error or CAN FD frame where the DBC defines a classic data frame."""

    def __init__(self, frame_id: int, name: str, problem: str) -> None:
        super().__init__(f"{name} (0x{frame_id:X}): {problem}")
        self.frame_id = frame_id
        self.name = name


class DlcError(DecodeError):
    """Data length differs from the DBC message length."""

    def __init__(self, frame_id: int, name: str, dlc: int, length: int, expected: int) -> None:
        super().__init__(
            f"{name} (0x{frame_id:X}): wrong length: dlc {dlc}, {length} data bytes, "
            f"DBC length {expected}"
        )
        self.frame_id = frame_id
        self.name = name
        self.dlc = dlc
        self.length = length
        self.expected = expected


class E2ECrcError(DecodeError):
    """E2E Profile 2 CRC mismatch (status WRONG_CRC): the frame is corrupt or masqueraded."""

    def __init__(
        self, frame_id: int, name: str, received: int, computed: int, counter: int
    ) -> None:
        super().__init__(
            f"{name} (0x{frame_id:X}): E2E CRC mismatch: received 0x{received:02X}, "
            f"computed 0x{computed:02X} for counter {counter}"
        )
        self.frame_id = frame_id
        self.name = name
        self.received = received
        self.computed = computed
        self.counter = counter


class SignalRangeError(DecodeError):
    """A frame with a valid CRC whose raw value lies outside the DBC [min|max]: a sender fault.

    Raised rather than clamped, so a misbehaving sender is seen, and never passed on, so a
    receiver never gets a value outside the DBC range.
    """

    def __init__(
        self, frame_id: int, name: str, signal: str, raw: int, value: float,
        minimum: float, maximum: float,
    ) -> None:
        super().__init__(
            f"{name} (0x{frame_id:X}).{signal}: raw {raw} = {value:.12g} is outside the DBC range "
            f"[{minimum:.12g}, {maximum:.12g}]"
        )
        self.frame_id = frame_id
        self.name = name
        self.signal = signal
        self.raw = raw
        self.value = value
        self.minimum = minimum
        self.maximum = maximum
