"""Encode and decode the bench frames: strict ranges, E2E counter and CRC filled in here.

* ``encode(name, signals, counter=None)`` takes the payload signals only (every one of
  them, nothing else), checks each against the DBC [min|max] (``EncodeRangeError``), sets
  ``<MSG>_Counter`` (own per-message counter, or ``counter % 16``) and ``<MSG>_CRC``, and
  returns an 11-bit, DLC-8 ``can.Message``.
* ``decode(msg)`` checks what one frame can show -- known standard id, classic data frame,
  DLC, E2E CRC, every raw value inside the DBC range -- and raises a
  :class:`~dbc.errors.DecodeError` subclass otherwise; it never raises anything else and
  never returns a value outside the DBC range. A raw value outside the range in a frame
  with a good CRC is an error (``SignalRangeError``), not clamped: it is a sender fault.
  Sequence (REPEATED, OK_SOME_LOST, WRONG_SEQUENCE) needs history, so a plain decode
  reports ``E2EStatus.OK``; :class:`dbc.tracker.RxMonitor` gives the sequence verdict.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import can
from cantools.database.can import Database
from cantools.database.can import Message as DbcMessage

from .e2e import COUNTER_MODULO, E2EStatus, compute_crc, data_id_list
from .errors import (
    DbcError,
    DecodeError,
    DlcError,
    E2ECrcError,
    EncodeError,
    EncodeRangeError,
    EncodeSignalError,
    FrameFormatError,
    SignalRangeError,
    UnknownFrameError,
    UnknownMessageError,
)

# e2e_p02_check / protect straight from the extension module: this is the hot path.
from e2e.p02 import e2e_p02_check, e2e_p02_protect  # isort: skip

__all__ = [
    "FRAME_LENGTH",
    "Codec",
    "Decoded",
    "DecodeError",
    "SignalSpec",
    "check_database",
]

FRAME_LENGTH = 8
CRC_SUFFIX = "_CRC"
COUNTER_SUFFIX = "_Counter"

Value = float | int | bool


@dataclass(frozen=True, slots=True)
class Decoded:
    """One usable received frame. ``signals`` holds payload signals only (physical units)."""

    name: str
    frame_id: int
    signals: dict[str, float | int]
    counter: int
    e2e_status: E2EStatus = E2EStatus.OK
    timestamp: float = 0.0

    @property
    def e2e(self) -> E2EStatus:
        """Alias of ``e2e_status`` (the name docs/architecture.md first used)."""
        return self.e2e_status


@dataclass(frozen=True, slots=True)
class SignalSpec:
    """What the codec needs of one payload signal, precomputed from the DBC."""

    name: str
    scale: float
    offset: float
    minimum: float
    maximum: float
    raw_min: int
    raw_max: int
    integral: bool  # factor and offset integers: decode yields int
    unit: str
    start: int  # LSB position in the little-endian 64-bit frame word (DBC @1 start bit)
    length: int
    signed: bool


class _MessageSpec:
    """Per-message constants (and the transmit counter), built once."""

    __slots__ = (
        "name", "frame_id", "message", "crc_name", "counter_name", "signals", "signal_names",
        "ids", "next_counter", "cycle_time_s", "by_name",
    )

    def __init__(self, message: DbcMessage) -> None:
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.message = message
        self.crc_name = message.name + CRC_SUFFIX
        self.counter_name = message.name + COUNTER_SUFFIX
        self.signals: tuple[SignalSpec, ...] = tuple(
            _signal_spec(message, s)
            for s in message.signals
            if s.name not in (self.crc_name, self.counter_name)
        )
        self.by_name = {s.name: s for s in self.signals}
        self.signal_names = frozenset(self.by_name)
        self.ids = data_id_list(message.frame_id)
        self.next_counter = 0
        ct = message.cycle_time
        self.cycle_time_s: float | None = ct / 1000.0 if ct else None


def _exact(x: float) -> Fraction:
    """The decimal the DBC text wrote (cantools gives us its nearest float or an int)."""
    return Fraction(repr(x)) if isinstance(x, float) else Fraction(x)


def _raw_bounds(scale: float, offset: float, lo: float, hi: float) -> tuple[int, int]:
    """Raw integers whose physical value lies in [lo, hi], computed exactly."""
    sc, off = _exact(scale), _exact(offset)
    a, b = (_exact(lo) - off) / sc, (_exact(hi) - off) / sc
    if a > b:
        a, b = b, a
    return math.ceil(a), math.floor(b)


def _signal_spec(message: DbcMessage, s: Any) -> SignalSpec:
    where = f"{message.name}.{s.name}"
    if s.byte_order != "little_endian":
        raise DbcError(f"{where}: byte order {s.byte_order} not supported (bench uses @1 Intel)")
    if s.is_float:
        raise DbcError(f"{where}: float signals not supported")
    if s.minimum is None or s.maximum is None:
        raise DbcError(f"{where}: no [min|max] range; every bench signal must have one")
    if s.scale == 0:
        raise DbcError(f"{where}: factor 0")
    if s.minimum > s.maximum:
        raise DbcError(f"{where}: minimum {s.minimum:.12g} > maximum {s.maximum:.12g}")
    rlo, rhi = _raw_bounds(s.scale, s.offset, s.minimum, s.maximum)
    if s.is_signed:
        blo, bhi = -(1 << (s.length - 1)), (1 << (s.length - 1)) - 1
    else:
        blo, bhi = 0, (1 << s.length) - 1
    if rlo > rhi:
        raise DbcError(f"{where}: no raw value lies in [{s.minimum:.12g}, {s.maximum:.12g}]")
    if rlo < blo or rhi > bhi:
        raise DbcError(
            f"{where}: range [{s.minimum:.12g}, {s.maximum:.12g}] needs raw [{rlo}, {rhi}], "
            f"the {s.length}-bit {'signed' if s.is_signed else 'unsigned'} field holds "
            f"[{blo}, {bhi}]"
        )
    integral = float(s.scale).is_integer() and float(s.offset).is_integer()
    return SignalSpec(
        name=s.name, scale=s.scale, offset=s.offset, minimum=s.minimum, maximum=s.maximum,
        raw_min=rlo, raw_max=rhi, integral=integral, unit=s.unit or "",
        start=s.start, length=s.length, signed=s.is_signed,
    )


def _check_message(message: DbcMessage) -> _MessageSpec:
    name = message.name
    if message.is_extended_frame or message.frame_id > 0x7FF:
        raise DbcError(f"{name}: id 0x{message.frame_id:X} is not an 11-bit standard id")
    if message.is_fd:
        raise DbcError(f"{name}: CAN FD frame; the bench bus is classic CAN")
    if message.length != FRAME_LENGTH:
        raise DbcError(f"{name}: length {message.length}, bench frames are {FRAME_LENGTH} bytes")
    if any(s.multiplexer_ids for s in message.signals) or message.is_multiplexed():
        raise DbcError(f"{name}: multiplexed messages are not supported")
    want = {name + CRC_SUFFIX: (0, 8), name + COUNTER_SUFFIX: (8, 4)}
    for sname, (start, length) in want.items():
        try:
            s = message.get_signal_by_name(sname)
        except KeyError:
            raise DbcError(f"{name}: no E2E signal {sname}") from None
        layout = (s.start, s.length, s.byte_order, s.is_signed)
        if layout != (start, length, "little_endian", False):
            raise DbcError(
                f"{name}.{sname}: E2E Profile 2 layout needs {start}|{length}@1+, "
                f"got {s.start}|{s.length}@{'1' if s.byte_order == 'little_endian' else '0'}"
                f"{'-' if s.is_signed else '+'}"
            )
    return _MessageSpec(message)


#: messages of a transport protocol with its own framing (XCP on CAN): the DBC declares their
#: ids and bytes, they carry no E2E signals, and the codec neither encodes nor decodes them
TRANSPORT_PREFIX = "XCP_"


def is_transport(message: DbcMessage) -> bool:
    return message.name.startswith(TRANSPORT_PREFIX)


def check_database(db: Database) -> None:
    """Check the bench conventions the codec relies on; raise ``DbcError`` naming the problem."""
    seen: dict[int, str] = {}
    for m in db.messages:
        if is_transport(m):
            if m.is_extended_frame or m.frame_id > 0x7FF or m.length != FRAME_LENGTH:
                raise DbcError(f"{m.name}: transport frames are 8-byte 11-bit frames")
        else:
            _check_message(m)
        if m.frame_id in seen:
            raise DbcError(f"{m.name}: id 0x{m.frame_id:X} already used by {seen[m.frame_id]}")
        seen[m.frame_id] = m.name


class Codec:
    """Strict encoder / checking decoder for one DBC. Build once and keep it (it caches)."""

    def __init__(self, db: Database | None = None, *, compiled: bool = True) -> None:
        """``compiled`` False: the generic per-signal loops only (the reference the generated
        per-message functions of :mod:`dbc.compiled` are tested against)."""
        if db is None:
            from . import load_database

            db = load_database()
        self.db = db
        check_database(db)
        #: ids of the transport-protocol frames (XCP) the DBC declares and the codec leaves alone
        self.transport_ids = frozenset(m.frame_id for m in db.messages if is_transport(m))
        self._by_name: dict[str, _MessageSpec] = {}
        self._by_id: dict[int, _MessageSpec] = {}
        for m in db.messages:
            if is_transport(m):
                continue
            spec = _MessageSpec(m)
            self._by_name[spec.name] = spec
            self._by_id[spec.frame_id] = spec
        self._encoders: dict[str, Any] = {}
        self._decoders: dict[int, Any] = {}
        if compiled:
            from .compiled import compile_codec

            self._encoders, self._decoders = compile_codec(self, self._by_name)

    # ---------------------------------------------------------------- lookups

    def _spec(self, name: str) -> _MessageSpec:
        try:
            return self._by_name[name]
        except KeyError:
            raise UnknownMessageError(name) from None

    @property
    def message_names(self) -> tuple[str, ...]:
        return tuple(self._by_name)

    def frame_id(self, name: str) -> int:
        return self._spec(name).frame_id

    def name_of(self, frame_id: int) -> str | None:
        spec = self._by_id.get(frame_id)
        return spec.name if spec is not None else None

    def cycle_time_s(self, name: str) -> float | None:
        """GenMsgCycleTime in seconds, ``None`` for event messages."""
        return self._spec(name).cycle_time_s

    def signals(self, name: str) -> tuple[SignalSpec, ...]:
        """Payload signals of a message (counter and CRC excluded), in DBC order."""
        return self._spec(name).signals

    def data_id_list(self, name: str) -> bytes:
        return self._spec(name).ids

    def reset_counters(self) -> None:
        for spec in self._by_name.values():
            spec.next_counter = 0

    # ---------------------------------------------------------------- transmit

    def saturate(self, name: str, signals: Mapping[str, Value]) -> dict[str, Value]:
        """Copy of ``signals`` with each value clamped into its DBC range (explicit, opt-in).

        NaN is not clamped (encode still refuses it).
        """
        by_name = self._spec(name).by_name
        out: dict[str, Value] = {}
        for k, v in signals.items():
            s = by_name.get(k)
            out[k] = v if s is None else min(max(v, s.minimum), s.maximum)
        return out

    def encode(
        self, name: str, signals: Mapping[str, Value], counter: int | None = None
    ) -> can.Message:
        """Encode the payload ``signals`` of ``name``; counter and CRC are filled in here."""
        fn = self._encoders.get(name)
        if fn is not None:
            return fn(signals, counter)
        return self._encode_generic(name, signals, counter)

    def values_encoder(self, name: str, order: tuple[str, ...]) -> Callable[..., can.Message]:
        """``fn(*values, counter=None)``: ``encode(name, dict(zip(order, values)), counter)``
        without the mapping (``order``: each payload signal of ``name`` once). For a sender
        that builds the same frame every step."""
        spec = self._spec(name)
        if not self._encoders:  # the generic codec: the reference, through encode itself
            def encode_values(*values: Value, counter: int | None = None) -> can.Message:
                return self.encode(name, dict(zip(order, values, strict=True)), counter)

            return encode_values
        from .compiled import compile_values_encoder

        return compile_values_encoder(spec, order, self._encode_generic, e2e_p02_protect)

    def _encode_generic(
        self, name: str, signals: Mapping[str, Value], counter: int | None = None
    ) -> can.Message:
        spec = self._by_name.get(name)
        if spec is None:
            raise UnknownMessageError(name)
        if signals.keys() != spec.signal_names:
            given = set(signals)
            raise EncodeSignalError(
                name,
                missing=list(spec.signal_names - given),
                unknown=list(given - spec.signal_names),
            )
        word = 0
        for s in spec.signals:
            v = signals[s.name]
            try:
                inside = s.minimum <= v <= s.maximum
            except TypeError:
                raise EncodeError(f"{name}.{s.name} = {v!r} is not a number") from None
            if not inside:
                raise EncodeRangeError(name, s.name, v, s.minimum, s.maximum, s.unit)
            r = int(round((v - s.offset) / s.scale))
            # float rounding at the very edge of the range must not leave the raw range
            r = s.raw_min if r < s.raw_min else (s.raw_max if r > s.raw_max else r)
            word |= (r & ((1 << s.length) - 1)) << s.start
        c = spec.next_counter if counter is None else counter % COUNTER_MODULO
        spec.next_counter = (c + 1) % COUNTER_MODULO
        # byte 0 (CRC) stays 0 until protect; the counter is the low nibble of byte 1
        data = bytearray((word | (c << 8)).to_bytes(FRAME_LENGTH, "little"))
        e2e_p02_protect(data, spec.ids, length=FRAME_LENGTH, increment_counter=False)
        return can.Message(
            arbitration_id=spec.frame_id, data=data, is_extended_id=False, dlc=FRAME_LENGTH
        )

    # ---------------------------------------------------------------- receive

    def _check(self, msg: can.Message) -> tuple[_MessageSpec, dict[str, float | int], int]:
        """Decode and check one frame; return (spec, payload signals, counter)."""
        fid = msg.arbitration_id
        if msg.is_extended_id:
            raise UnknownFrameError(fid, extended=True)
        spec = self._by_id.get(fid)
        if spec is None:
            raise UnknownFrameError(fid)
        if msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            kind = "remote" if msg.is_remote_frame else ("error" if msg.is_error_frame else "FD")
            raise FrameFormatError(fid, spec.name, f"{kind} frame; the DBC defines a data frame")
        data = msg.data
        if msg.dlc != FRAME_LENGTH or data is None or len(data) != FRAME_LENGTH:
            n = 0 if data is None else len(data)
            raise DlcError(fid, spec.name, int(msg.dlc), n, FRAME_LENGTH)
        if not e2e_p02_check(data, spec.ids, length=FRAME_LENGTH):
            raise E2ECrcError(fid, spec.name, data[0], compute_crc(data, spec.ids), data[1] & 0x0F)
        word = int.from_bytes(data, "little")
        out: dict[str, float | int] = {}
        for s in spec.signals:
            r = (word >> s.start) & ((1 << s.length) - 1)
            if s.signed and r >> (s.length - 1):
                r -= 1 << s.length
            if r < s.raw_min or r > s.raw_max:
                raise SignalRangeError(
                    fid, spec.name, s.name, r, r * s.scale + s.offset, s.minimum, s.maximum
                )
            if s.integral:
                out[s.name] = int(r * s.scale + s.offset)
            else:
                v = r * s.scale + s.offset
                # raw is in range, so only float rounding can push v out by an ulp
                out[s.name] = s.minimum if v < s.minimum else (s.maximum if v > s.maximum else v)
        return spec, out, data[1] & 0x0F

    def decode(self, msg: can.Message) -> Decoded:
        """Decode one received frame or raise a :class:`DecodeError` subclass."""
        try:
            # the generated decoder hands every frame it would refuse to _decode_generic
            return self._decoders[msg.arbitration_id](msg)
        except DecodeError:
            raise
        except Exception:  # noqa: BLE001 - no decoder, or garbage: the generic code words it
            return self._decode_generic(msg)

    def decoder(self, name: str) -> Callable[[can.Message], Decoded] | None:
        """The generated decoder of ``name`` (None for the generic codec): for a receiver
        that knows a frame's id already. It gives what :meth:`decode` gives for a frame of
        that id or raises; unlike :meth:`decode` it may raise something other than a
        ``DecodeError`` on garbage (then ``decode`` is the one to ask)."""
        fn: Callable[[can.Message], Decoded] | None = self._decoders.get(self.frame_id(name))
        return fn

    def _decode_generic(self, msg: can.Message) -> Decoded:
        try:
            spec, signals, counter = self._check(msg)
        except DecodeError:
            raise
        except Exception as exc:  # garbage the checks above did not foresee: still a DecodeError
            raise DecodeError(
                f"frame {getattr(msg, 'arbitration_id', '?')!r}: undecodable "
                f"({type(exc).__name__}: {exc})"
            ) from exc
        ts = msg.timestamp
        return Decoded(spec.name, spec.frame_id, signals, counter, E2EStatus.OK,
                       float(ts) if ts else 0.0)
