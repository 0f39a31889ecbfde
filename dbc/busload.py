"""Bus load of the DBC's message set on a classic CAN bus.

Frame length follows Linux ``include/linux/can/length.h`` (``can_frame_bits()``, classic
CAN branch)::

    stuffed   = header + 8 * data_len + CRC field   (header 19 SFF / 39 EFF, CRC field 16)
    worst     = stuffed + (stuffed - 1) // 4          (can_bitstuffing_len: one stuff bit per
                                                      4 bits after the first, the worst case)
    bits      = worst + footer 9 (ACK slot, ACK delimiter, EOF 7) + intermission 3

An 8-byte standard frame is 99 -> 123 -> 135 bits worst case (111 without stuffing). The
kernel counts the CRC delimiter inside the stuffed part; for the standard frame this gives
the same total as stuffing only SOF..CRC15 (98 + 97 // 4 = 122, + delimiter = 123).
"""

from __future__ import annotations

from dataclasses import dataclass

from cantools.database.can import Database

from .errors import ConfigError

__all__ = ["BusLoad", "FrameLoad", "bus_load", "frame_bits"]

CAN_FRAME_HEADER_SFF_BITS = 19  # SOF, base ID 11, RTR, IDE, FDF(r0), DLC 4
CAN_FRAME_HEADER_EFF_BITS = 39  # SOF, base ID 11, SRR, IDE, ID ext 18, RTR, FDF, r0, DLC 4
CAN_FRAME_CRC_FIELD_BITS = 16  # CRC15 + CRC delimiter
CAN_FRAME_FOOTER_BITS = 9  # ACK slot, ACK delimiter, EOF 7
CAN_INTERMISSION_BITS = 3
CAN_MAX_DLEN = 8
DEFAULT_BITRATE = 500_000


def can_bitstuffing_len(destuffed_len: int) -> int:
    """Worst-case stuffed length of a bit stream (length.h ``can_bitstuffing_len``)."""
    return destuffed_len + (destuffed_len - 1) // 4


def frame_bits(
    data_len: int, *, extended: bool = False, bitstuffing: bool = True, intermission: bool = True
) -> int:
    """Bits on the wire of one classic CAN data frame (length.h ``__can_cc_frame_bits``)."""
    if not 0 <= data_len <= CAN_MAX_DLEN:
        raise ConfigError(f"classic CAN data length {data_len} outside [0, {CAN_MAX_DLEN}]")
    header = CAN_FRAME_HEADER_EFF_BITS if extended else CAN_FRAME_HEADER_SFF_BITS
    stuffed = header + 8 * data_len + CAN_FRAME_CRC_FIELD_BITS
    if bitstuffing:
        stuffed = can_bitstuffing_len(stuffed)
    return stuffed + CAN_FRAME_FOOTER_BITS + (CAN_INTERMISSION_BITS if intermission else 0)


@dataclass(frozen=True)
class FrameLoad:
    name: str
    frame_id: int
    data_len: int
    bits: int  #: worst case (stuffing), with intermission
    bits_no_stuffing: int
    period_s: float | None  #: None: event message, not in the periodic load
    bits_per_s: float  #: worst case


@dataclass(frozen=True)
class BusLoad:
    bitrate: int
    period_s: float | None  #: the period used for every cyclic message (None: DBC cycle times)
    frames: tuple[FrameLoad, ...]
    bits_per_s: float  #: worst case, all cyclic messages
    bits_per_s_no_stuffing: float
    burst_bits: int  #: one of each cyclic frame back to back (a lock-step step), worst case

    @property
    def utilisation(self) -> float:
        """Worst-case fraction of the bus (0..1)."""
        return self.bits_per_s / self.bitrate

    @property
    def utilisation_no_stuffing(self) -> float:
        return self.bits_per_s_no_stuffing / self.bitrate

    @property
    def burst_s(self) -> float:
        """Time on the wire of one step's frames, worst case."""
        return self.burst_bits / self.bitrate

    def summary(self) -> str:
        p = "DBC cycle times" if self.period_s is None else f"period {self.period_s * 1e3:g} ms"
        return (
            f"bus load {self.utilisation * 100:.2f} % worst case "
            f"({self.utilisation_no_stuffing * 100:.2f} % without stuffing) at "
            f"{self.bitrate / 1000:g} kbit/s, {p}; one step's frames take "
            f"{self.burst_s * 1e3:.3f} ms"
        )


def bus_load(
    db: Database, period_s: float | None = None, bitrate: int = DEFAULT_BITRATE
) -> BusLoad:
    """Periodic bus load of ``db``'s cyclic messages.

    ``period_s``: the control period every cyclic message is sent at (lock-step bench: once
    per step); ``None`` uses each message's GenMsgCycleTime. Event messages (no cycle time)
    are listed with ``period_s=None`` and not counted in the load.
    """
    if bitrate <= 0:
        raise ConfigError(f"bitrate {bitrate} must be > 0")
    if period_s is not None and not period_s > 0:
        raise ConfigError(f"period_s {period_s!r} must be > 0")
    frames = []
    total = total_ns = 0.0
    burst = 0
    for m in sorted(db.messages, key=lambda m: m.frame_id):
        bits = frame_bits(m.length, extended=m.is_extended_frame)
        bits_ns = frame_bits(m.length, extended=m.is_extended_frame, bitstuffing=False)
        cyc = m.cycle_time / 1000.0 if m.cycle_time else None
        per = None if cyc is None else (period_s if period_s is not None else cyc)
        rate = 0.0 if per is None else bits / per
        frames.append(FrameLoad(m.name, m.frame_id, m.length, bits, bits_ns, per, rate))
        if per is not None:
            total += rate
            total_ns += bits_ns / per
            burst += bits
    return BusLoad(bitrate, period_s, tuple(frames), total, total_ns, burst)
