"""The C firmware's whole node on a python-can bus: ``python -m controller --core c --xcp``.

The Linux binary (``build/ahs2_ecu``) only opens SocketCAN. This hosts the same portable
node, ahs2_node.c with its XCP slave ahs2_xcp.c, from the shared library
(``build/libahs2core.so``, :mod:`controller.ccore` finds it) on any bus the Python
controller opens, the loopback hub included, with the loop of platform_linux.c: each
received frame to the node, its answers out, then the XCP step event's DTOs. So an XCP
master (pyxcp) meets the C ECU's own slave on a loopback run, and the runner reads the
C slave's calibration changes from the exit line as from the Python node's.

:class:`FirmwareNode` offers what ``controller.__main__.run`` uses of a ``ControllerNode``.
"""

from __future__ import annotations

import ctypes
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can

from dbc.tracker import COUNTER_KEYS

from ..calibration import Calibration
from ..carstate import STATE_MESSAGES
from ..ccore import REASONS, STRATEGY_IDS, CCoreError, load
from ..interface import DRIVABILITY_REASONS
from ..xcp.memory import CalibrationPage

EV_SHUTDOWN, EV_DBC_MISMATCH, EV_VERSION_MISMATCH = 1, 2, 3  # ahs2_node_event_t
HELLO_ID = 0x081  # CTRL_HELLO: the node's answer to a BENCH_CONTROL start
MAX_DTOS = 32  # AHS2_XCP_MAX_ODT
MAX_BATCH = 8  # frames per on_messages call (a step has four)
COUNT_KEYS = ("steps", "overruns", "stale_steps", "fallback_steps", "fallback_entries",
              "old_demands", "refused_starts", "bench_rx_errors")
N_REASONS = 16  # AHS2_NODE_N_REASONS


class Frame(ctypes.Structure):
    _fields_ = [("id", ctypes.c_uint32), ("dlc", ctypes.c_uint8), ("flags", ctypes.c_uint8),
                ("data", ctypes.c_uint8 * 8)]


class Change(ctypes.Structure):
    _fields_ = [("step", ctypes.c_int64), ("item", ctypes.c_uint32),
                ("element", ctypes.c_uint32), ("old", ctypes.c_double),
                ("new", ctypes.c_double), ("rejected", ctypes.c_bool)]


_CLOCK = ctypes.CFUNCTYPE(ctypes.c_uint64, ctypes.c_void_p)


@dataclass
class Stats:
    steps: int = 0
    overruns: int = 0
    fallback_steps: int = 0
    refused_starts: int = 0
    rx_errors: dict[str, int] = field(default_factory=dict)


def _setup(lib: ctypes.CDLL) -> None:
    vp, u32 = ctypes.c_void_p, ctypes.c_uint32
    for name, res, args in (
            ("ahs2_node_size", u32, []), ("ahs2_xcp_size", u32, []),
            ("ahs2_node_init", None, [vp, ctypes.c_int32, u32, u32, ctypes.c_uint64, _CLOCK,
                                      vp]),
            ("ahs2_node_set_step_clock", None, [vp, ctypes.c_uint64]),
            ("ahs2_node_hello", None, [vp, ctypes.POINTER(Frame)]),
            ("ahs2_node_on_frame", ctypes.c_int, [vp, ctypes.POINTER(Frame), ctypes.c_uint64,
                                                  ctypes.POINTER(Frame), ctypes.POINTER(u32)]),
            ("ahs2_node_on_frames", u32, [vp, vp, u32, ctypes.c_uint64, vp, u32, vp]),
            ("ahs2_node_attach_xcp", None, [vp, vp]),
            ("ahs2_node_xcp_poll", u32, [vp, ctypes.POINTER(Frame), u32]),
            ("ahs2_node_counts", None, [vp, ctypes.POINTER(u32)]),
            ("ahs2_node_message_name", ctypes.c_char_p, [u32]),
            ("ahs2_node_rx_counts", None, [vp, u32, ctypes.POINTER(u32)]),
            ("ahs2_node_reason_steps", None, [vp, ctypes.POINTER(u32), u32]),
            ("ahs2_xcp_init", None, [vp, ctypes.c_char_p]),
            ("ahs2_xcp_counts", None, [vp, ctypes.POINTER(u32)]),
            ("ahs2_xcp_changes", u32, [vp, ctypes.POINTER(ctypes.POINTER(Change))])):
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args


def _message(f: Frame) -> can.Message:
    return can.Message(arbitration_id=f.id, is_extended_id=False, data=bytes(f.data[:f.dlc]))


_DATA_OFFSET = Frame.data.offset
#: Frame's layout (id, dlc, flags, data, padding), to fill a batch with one call per frame
_FRAME = struct.Struct("<IBB8s2x")
assert _FRAME.size == ctypes.sizeof(Frame)


def _flags(msg: can.Message) -> int:
    return ((1 if msg.is_extended_id else 0) | (2 if msg.is_remote_frame else 0)
            | (4 if msg.is_error_frame else 0))


def _data8(data: bytes | bytearray | None) -> bytes:
    """The frame's first 8 data bytes, zero-padded: what the C frame holds."""
    raw = bytes(data or b"")
    return raw if len(raw) == 8 else raw.ljust(8, b"\0")[:8]


def _address(fn: Any) -> int:
    """A C function's address, to hand it to C as a function pointer (no Python between)."""
    addr = ctypes.cast(fn, ctypes.c_void_p).value
    if addr is None:
        raise CCoreError("C firmware: a library function has no address")
    return addr


class FirmwareNode:
    """ahs2_node_t (+ ahs2_xcp_t unless ``xcp=False``) in the shared library, fed with
    python-can messages.

    ``clock_ns`` (ns) times ExecTime; None: the library's CLOCK_MONOTONIC, read in C, so the
    figure is the C node's own work as on the Linux ECU (a Python clock would add its call).
    """

    def __init__(self, calibration: Calibration, strategy: str, dbc_hash: int,
                 deadline_s: float, step_clock_s: float | None, ident: str, *,
                 xcp: bool = True, clock_ns: Callable[[], int] | None = None) -> None:
        core = load()
        core.check_calibration(calibration)  # the page's reference is the compiled one
        if strategy not in STRATEGY_IDS:
            raise CCoreError(f"C firmware: unknown strategy {strategy!r}")
        lib = ctypes.CDLL(str(core.path))
        _setup(lib)
        names = tuple(lib.ahs2_node_message_name(i).decode() for i in range(len(STATE_MESSAGES)))
        if names != STATE_MESSAGES:  # the report names the C node's counters by these
            raise CCoreError(f"C firmware {core.path}: state messages {names}, expected "
                             f"{STATE_MESSAGES}")
        self._lib, self.strategy = lib, strategy
        self._names = [it.name for it in CalibrationPage(calibration).items]
        self._shape = {it.name: it.shape for it in CalibrationPage(calibration).items}
        self._node = ctypes.create_string_buffer(lib.ahs2_node_size())
        self._clock = (_CLOCK(_address(lib.ahs2_host_clock_ns)) if clock_ns is None
                       else _CLOCK(lambda ctx: clock_ns()))
        lib.ahs2_node_init(self._node, STRATEGY_IDS[strategy], dbc_hash,
                           core.calibration_crc32, int(deadline_s * 1e9), self._clock, None)
        if step_clock_s is not None:
            lib.ahs2_node_set_step_clock(self._node, int(round(step_clock_s * 1e9)))
        self._xcp: ctypes.Array[ctypes.c_char] | None = None
        if xcp:
            self._xcp = ctypes.create_string_buffer(lib.ahs2_xcp_size())
            lib.ahs2_xcp_init(self._xcp, ident.encode("ascii"))
            lib.ahs2_node_attach_xcp(self._node, self._xcp)
        # one input frame and the answers, reused: a frame per call costs more than the node
        self._in = Frame()
        self._in_data = ctypes.addressof(self._in) + _DATA_OFFSET
        self._in_ref = ctypes.byref(self._in)
        self._out = (Frame * 2)()
        self._on_frame = lib.ahs2_node_on_frame
        self._batch = (Frame * MAX_BATCH)()
        self._batch_out = (Frame * (2 * MAX_BATCH))()
        self._event = ctypes.c_int(0)
        self._batch_args = (ctypes.addressof(self._batch), ctypes.addressof(self._batch_out),
                            ctypes.addressof(self._event))
        self._dtos = (Frame * MAX_DTOS)()
        self._n = ctypes.c_uint32(0)
        self._n_ref = ctypes.byref(self._n)
        self._answered = 0
        self._poll_ns, self._polls = 0, 0
        self.shutdown_requested = False
        self.refusal = ""

    def hello(self) -> can.Message:
        f = Frame()
        self._lib.ahs2_node_hello(self._node, ctypes.byref(f))
        return _message(f)

    def on_message(self, msg: can.Message, now_s: float) -> list[can.Message]:
        f, data = self._in, msg.data
        f.id, f.dlc = msg.arbitration_id, min(msg.dlc, 8)
        f.flags = _flags(msg)
        ctypes.memmove(self._in_data, _data8(data), 8)
        ev = self._on_frame(self._node, self._in_ref, int(now_s * 1e9), self._out, self._n_ref)
        self._answered = self._n.value
        return self._answers(ev, self._out, self._answered)

    def on_messages(self, msgs: list[can.Message], now_s: float) -> list[can.Message]:
        """:meth:`on_message` for each of ``msgs`` in order, all at ``now_s``, in one call
        into C; the answers in order. For frames that end no session and start none (a
        step's state frames): of several events in one call only the first is seen."""
        if len(msgs) > MAX_BATCH:
            return [a for m in msgs for a in self.on_message(m, now_s)]
        batch, pack, size = self._batch, _FRAME.pack_into, _FRAME.size
        for k, m in enumerate(msgs):
            data = m.data
            if (m.dlc == 8 and data.__class__ is bytearray and len(data) == 8 and not (
                    m.is_extended_id or m.is_remote_frame or m.is_error_frame)):
                pack(batch, size * k, m.arbitration_id, 8, 0, data)  # a plain frame
            else:
                pack(batch, size * k, m.arbitration_id, min(m.dlc, 8), _flags(m),
                     _data8(data))
        in_addr, out_addr, ev_addr = self._batch_args
        n = self._lib.ahs2_node_on_frames(self._node, in_addr, len(msgs), int(now_s * 1e9),
                                          out_addr, 2 * MAX_BATCH, ev_addr)
        self._answered = min(n, 2 * MAX_BATCH)  # never less: two answers a frame at most
        return self._answers(self._event.value, self._batch_out, self._answered)

    def _answers(self, ev: int, out: ctypes.Array[Frame], n: int) -> list[can.Message]:
        """The node's event applied, its ``n`` answers in ``out`` as python-can messages."""
        unpack, size, msg = _FRAME.unpack_from, _FRAME.size, can.Message
        answers = []
        for k in range(n):
            fid, dlc, _flags_out, data = unpack(out, size * k)
            # as dbc.codec's encoder builds a frame (bytearray data, dlc): the same log
            # bytes; positional (timestamp, id, extended, remote, error, channel, dlc, data)
            answers.append(msg(0.0, fid, False, False, False, None, dlc,
                               bytearray(data[:dlc])))
        if ev == EV_SHUTDOWN:
            self.shutdown_requested = True
        elif n and answers[0].arbitration_id == HELLO_ID:  # a start was answered
            self.shutdown_requested = False
        if ev in (EV_DBC_MISMATCH, EV_VERSION_MISMATCH):
            self.refusal = ("bench DBC hash != controller DBC hash: session refused"
                            if ev == EV_DBC_MISMATCH else "bench protocol version: session "
                            "refused")
        return answers

    def poll_xcp(self) -> list[can.Message]:
        """The step event's DTOs, after the step's own frames (as platform_linux.c)."""
        if not self._answered:
            return []
        self._answered = 0
        t0 = time.perf_counter_ns()
        n = self._lib.ahs2_node_xcp_poll(self._node, self._dtos, MAX_DTOS)
        if n:  # the C slave's step-event work (measure + DTOs), as the Python poll_us_mean
            self._poll_ns += time.perf_counter_ns() - t0
            self._polls += 1
        return [_message(self._dtos[k]) for k in range(n)]

    @property
    def stats(self) -> Stats:
        """The node's counts, read from the C node when asked (not per frame)."""
        c = self.counts()
        return Stats(c["steps"], c["overruns"], c["fallback_steps"], c["refused_starts"])

    def counts(self) -> dict[str, int]:
        out = (ctypes.c_uint32 * len(COUNT_KEYS))()
        self._lib.ahs2_node_counts(self._node, out)
        return dict(zip(COUNT_KEYS, out, strict=True))

    def _characteristic(self, item: int, element: int) -> str:
        name = self._names[item]
        shape = self._shape[name]
        if len(shape) == 2:
            return f"{name}[{element // shape[1]}][{element % shape[1]}]"
        return f"{name}[{element}]" if shape else name

    def xcp_report(self) -> dict[str, Any]:
        """The C slave's record, with the keys of controller/xcp/endpoint.py's report
        (empty without a slave)."""
        if self._xcp is None:
            return {}
        ptr = ctypes.POINTER(Change)()
        n = self._lib.ahs2_xcp_changes(self._xcp, ctypes.byref(ptr))
        counts = (ctypes.c_uint32 * 5)()
        self._lib.ahs2_xcp_counts(self._xcp, counts)
        changes = []
        for c in (ptr[k] for k in range(n)):
            row: dict[str, Any] = {"step": c.step,
                                   "characteristic": self._characteristic(c.item, c.element),
                                   "old": c.old, "new": c.new}
            if c.rejected:
                row["rejected"] = ("refused by the C slave (a grid size, a value that is not "
                                   "finite or an unknown enum index)")
            changes.append(row)
        return {"calibration_changes": changes, "commands": counts[0], "daq_steps": counts[1],
                "dtos": counts[2], "changes_not_kept": counts[3],
                "poll_us_mean": round(self._poll_ns / self._polls / 1000, 1)
                if self._polls else None,
                "calibration_hash": f"{counts[4]:08x}"}

    def rx_counters(self) -> dict[str, dict[str, int]]:
        """Per-message receive counts, as ``dbc.tracker.RxMonitor.counters`` names them."""
        out: dict[str, dict[str, int]] = {}
        buf = (ctypes.c_uint32 * len(COUNTER_KEYS))()
        for i, name in enumerate(STATE_MESSAGES):
            self._lib.ahs2_node_rx_counts(self._node, i, buf)
            out[name] = dict(zip(COUNTER_KEYS, buf, strict=True))
        # ahs2_node.c answers only its own messages: a frame it does not monitor is never
        # counted, as in node.py, whose monitor sees only PLANT_* state messages
        out["_bus"] = {"unknown": 0, "ignored": 0}
        return out

    def drivability_overrides(self) -> dict[str, int]:
        """Steps whose decision's reason is a drivability override, by reason (node.py's)."""
        buf = (ctypes.c_uint32 * N_REASONS)()
        self._lib.ahs2_node_reason_steps(self._node, buf, N_REASONS)
        steps = dict(zip(REASONS, buf, strict=False))
        return {r: steps[r] for r in sorted(DRIVABILITY_REASONS) if steps.get(r)}

    def report(self) -> dict[str, Any]:
        """The Python node's report (``ControllerNode.report``) from the C node's counts,
        with ``firmware_node`` and, when attached, the C slave's ``xcp`` record."""
        counts = self.counts()
        return dict(
            (k, counts[k]) for k in ("steps", "overruns", "stale_steps", "fallback_steps",
                                     "fallback_entries", "refused_starts")) | {
            "drivability_overrides": self.drivability_overrides(),
            "old_demands": counts["old_demands"],
            "bench_rx_errors": {"DecodeError": counts["bench_rx_errors"]}
            if counts["bench_rx_errors"] else {},
            "rx": self.rx_counters(),
            "firmware_node": True,
        } | ({"xcp": self.xcp_report()} if self._xcp is not None else {})
