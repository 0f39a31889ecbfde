"""AUTOSAR E2E Profile 2 protection of the bench frames (CRC and counter from ``autosar-e2e``).

Layout (every frame of the DBC, 8 bytes)::

    byte 0        CRC-8H2F (poly 0x2F, init 0xFF, final XOR 0xFF) over bytes 1..7, then
                  one Data ID byte: DataIDList[counter]
    byte 1 low    4-bit alive counter (0..15, +1 per transmission, wraps 15 -> 0)
    byte 1 high   payload bits (the DBC's signals)

Data ID list (16 bytes per message, selected by the counter as in Profile 2), derived from
the 11-bit frame id so that a real ECU can compute or tabulate it::

    DataIDList[c] = Crc_CalculateCRC8H2F({frame_id >> 8, frame_id & 0xFF, c}, 3, 0xFF, TRUE)

The receive side (:class:`E2EReceiver`) classifies each frame as E2E_P02Check does.
"""

from __future__ import annotations

import enum
import functools

from e2e.crc import calculate_crc8_h2f
from e2e.p02 import e2e_p02_check, e2e_p02_protect

from .errors import ConfigError

COUNTER_MODULO = 16
#: Largest accepted counter jump (3 = up to two frames lost). The tracker's timeout of three
#: cycle times catches longer gaps anyway.
DEFAULT_MAX_DELTA_COUNTER = 3


class E2EStatus(enum.Enum):
    """Result of a Profile 2 check, named as in AUTOSAR (E2E_P02STATUS_*)."""

    OK = "OK"  #: CRC good, counter +1
    OK_SOME_LOST = "OK_SOME_LOST"  #: CRC good, counter +2..max_delta_counter (frames lost)
    INITIAL = "INITIAL"  #: CRC good, first frame since start or since a timeout
    REPEATED = "REPEATED"  #: CRC good, same counter as the last accepted frame
    WRONG_SEQUENCE = "WRONG_SEQUENCE"  #: CRC good, counter jumped by more than max_delta
    WRONG_CRC = "WRONG_CRC"  #: CRC mismatch
    NO_NEW_DATA = "NO_NEW_DATA"  #: checked without a new frame

    @property
    def usable(self) -> bool:
        """True when the frame's data may be used (OK, OK_SOME_LOST, INITIAL)."""
        return self in _USABLE


_USABLE = frozenset({E2EStatus.OK, E2EStatus.OK_SOME_LOST, E2EStatus.INITIAL})


@functools.cache
def data_id_list(frame_id: int) -> bytes:
    """The 16-byte Profile 2 Data ID list of an 11-bit frame id (see the module docstring)."""
    if not 0 <= frame_id <= 0x7FF:
        raise ConfigError(f"frame id 0x{frame_id:X} is not an 11-bit standard id")
    hi, lo = frame_id >> 8, frame_id & 0xFF
    return bytes(calculate_crc8_h2f(bytes((hi, lo, c))) for c in range(COUNTER_MODULO))


def compute_crc(data: bytes | bytearray, ids: bytes) -> int:
    """CRC byte Profile 2 puts in byte 0 for ``data`` (byte 0 itself is not covered)."""
    return calculate_crc8_h2f(bytes(data[1:]) + bytes((ids[data[1] & 0x0F],)))


def protect(data: bytearray, ids: bytes) -> None:
    """Write the CRC into byte 0 in place; the counter in byte 1 must already be set."""
    e2e_p02_protect(data, ids, length=len(data), increment_counter=False)


def crc_ok(data: bytes | bytearray, ids: bytes) -> bool:
    """True when byte 0 is the Profile 2 CRC of the rest of ``data``."""
    return e2e_p02_check(data, ids, length=len(data))


class E2EReceiver:
    """Per-message receiver state of E2E_P02Check (counter part).

    ``check(counter)`` for a frame whose CRC was good, ``check(None)`` when there is no new
    frame, ``check(counter, crc_good=False)`` for a bad CRC (state unchanged). After a
    WRONG_SEQUENCE the receiver resynchronises to the received counter (as P02 with
    SyncCounterInit >= 1) but the frame itself is not to be used; the next frame in sequence
    is OK again. :meth:`reset` goes back to INITIAL. :meth:`resync` (done by the tracker on a
    timeout) accepts the next frame whatever its counter as INITIAL -- unless it repeats the
    last accepted counter, so a sender stuck on one counter never looks alive again.
    """

    __slots__ = ("max_delta_counter", "last_counter", "lost_data", "resyncing")

    def __init__(self, max_delta_counter: int = DEFAULT_MAX_DELTA_COUNTER) -> None:
        if not 1 <= max_delta_counter < COUNTER_MODULO:
            raise ConfigError(
                f"max_delta_counter {max_delta_counter} outside [1, {COUNTER_MODULO - 1}]"
            )
        self.max_delta_counter = max_delta_counter
        self.last_counter: int | None = None  #: counter of the last accepted frame
        self.lost_data = 0  #: frames lost before the last OK_SOME_LOST frame
        self.resyncing = False

    def reset(self) -> None:
        self.last_counter = None
        self.lost_data = 0
        self.resyncing = False

    def resync(self) -> None:
        """Accept the next new counter as INITIAL (after a timeout); a repeat stays REPEATED."""
        self.resyncing = self.last_counter is not None
        self.lost_data = 0

    def check(self, counter: int | None, crc_good: bool = True) -> E2EStatus:
        if counter is None:
            return E2EStatus.NO_NEW_DATA
        if not crc_good:
            return E2EStatus.WRONG_CRC
        counter &= 0x0F
        last = self.last_counter
        if last is None:
            self.last_counter = counter
            self.lost_data = 0
            return E2EStatus.INITIAL
        delta = (counter - last) % COUNTER_MODULO
        if self.resyncing and delta:
            self.resyncing = False
            self.last_counter = counter
            return E2EStatus.INITIAL
        if delta == 1:
            self.last_counter = counter
            self.lost_data = 0
            return E2EStatus.OK
        if delta == 0:
            return E2EStatus.REPEATED
        self.last_counter = counter
        if delta <= self.max_delta_counter:
            self.lost_data = delta - 1
            return E2EStatus.OK_SOME_LOST
        self.lost_data = 0
        return E2EStatus.WRONG_SEQUENCE

    def check_data(self, data: bytes | bytearray | None, ids: bytes) -> E2EStatus:
        """Full Profile 2 check of one received buffer (``None`` = no new data)."""
        if data is None:
            return E2EStatus.NO_NEW_DATA
        if len(data) < 2:
            return E2EStatus.WRONG_CRC
        return self.check(data[1] & 0x0F, crc_ok(data, ids))
