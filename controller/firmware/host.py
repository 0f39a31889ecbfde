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
import time
from dataclasses import dataclass, field
from typing import Any

import can

from ..calibration import Calibration
from ..ccore import STRATEGY_IDS, CCoreError, load
from ..xcp.memory import CalibrationPage

EV_SHUTDOWN, EV_DBC_MISMATCH, EV_VERSION_MISMATCH = 1, 2, 3  # ahs2_node_event_t
HELLO_ID = 0x081  # CTRL_HELLO: the node's answer to a BENCH_CONTROL start
MAX_DTOS = 32  # AHS2_XCP_MAX_ODT
COUNT_KEYS = ("steps", "overruns", "stale_steps", "fallback_steps", "fallback_entries",
              "old_demands", "refused_starts", "bench_rx_errors")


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
            ("ahs2_node_attach_xcp", None, [vp, vp]),
            ("ahs2_node_xcp_poll", u32, [vp, ctypes.POINTER(Frame), u32]),
            ("ahs2_node_counts", None, [vp, ctypes.POINTER(u32)]),
            ("ahs2_xcp_init", None, [vp, ctypes.c_char_p]),
            ("ahs2_xcp_counts", None, [vp, ctypes.POINTER(u32)]),
            ("ahs2_xcp_changes", u32, [vp, ctypes.POINTER(ctypes.POINTER(Change))])):
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args


def _message(f: Frame) -> can.Message:
    return can.Message(arbitration_id=f.id, is_extended_id=False, data=bytes(f.data[:f.dlc]))


class FirmwareNode:
    """ahs2_node_t + ahs2_xcp_t in the shared library, fed with python-can messages."""

    def __init__(self, calibration: Calibration, strategy: str, dbc_hash: int,
                 deadline_s: float, step_clock_s: float | None, ident: str) -> None:
        core = load()
        core.check_calibration(calibration)  # the page's reference is the compiled one
        if strategy not in STRATEGY_IDS:
            raise CCoreError(f"C firmware: unknown strategy {strategy!r}")
        lib = ctypes.CDLL(str(core.path))
        _setup(lib)
        self._lib, self.strategy = lib, strategy
        self._names = [it.name for it in CalibrationPage(calibration).items]
        self._shape = {it.name: it.shape for it in CalibrationPage(calibration).items}
        self._node = ctypes.create_string_buffer(lib.ahs2_node_size())
        self._xcp = ctypes.create_string_buffer(lib.ahs2_xcp_size())
        self._clock = _CLOCK(lambda ctx: time.perf_counter_ns())  # ExecTime, as the binary
        lib.ahs2_node_init(self._node, STRATEGY_IDS[strategy], dbc_hash,
                           core.calibration_crc32, int(deadline_s * 1e9), self._clock, None)
        if step_clock_s is not None:
            lib.ahs2_node_set_step_clock(self._node, int(round(step_clock_s * 1e9)))
        lib.ahs2_xcp_init(self._xcp, ident.encode("ascii"))
        lib.ahs2_node_attach_xcp(self._node, self._xcp)
        self._out = (Frame * 2)()
        self._dtos = (Frame * MAX_DTOS)()
        self._n = ctypes.c_uint32(0)
        self._answered = 0
        self._poll_ns, self._polls = 0, 0
        self.shutdown_requested = False
        self.refusal = ""

    def hello(self) -> can.Message:
        f = Frame()
        self._lib.ahs2_node_hello(self._node, ctypes.byref(f))
        return _message(f)

    def on_message(self, msg: can.Message, now_s: float) -> list[can.Message]:
        f = Frame(id=msg.arbitration_id, dlc=min(msg.dlc, 8),
                  flags=(1 if msg.is_extended_id else 0) | (2 if msg.is_remote_frame else 0)
                  | (4 if msg.is_error_frame else 0))
        f.data[:] = list(bytes(msg.data).ljust(8, b"\0")[:8])
        ev = self._lib.ahs2_node_on_frame(self._node, ctypes.byref(f), int(now_s * 1e9),
                                          self._out, ctypes.byref(self._n))
        self._answered = self._n.value
        if ev == EV_SHUTDOWN:
            self.shutdown_requested = True
        elif self._answered and self._out[0].id == HELLO_ID:  # a start was answered
            self.shutdown_requested = False
        if ev in (EV_DBC_MISMATCH, EV_VERSION_MISMATCH):
            self.refusal = ("bench DBC hash != controller DBC hash: session refused"
                            if ev == EV_DBC_MISMATCH else "bench protocol version: session "
                            "refused")
        return [_message(self._out[k]) for k in range(self._answered)]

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
        """The C slave's record, with the keys of controller/xcp/endpoint.py's report."""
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

    def report(self) -> dict[str, Any]:
        counts = self.counts()
        return dict(counts, bench_rx_errors={"DecodeError": counts["bench_rx_errors"]}
                    if counts["bench_rx_errors"] else {}, firmware_node=True,
                    xcp=self.xcp_report())
