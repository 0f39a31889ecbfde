"""``--xcp-set STEP:NAME=VALUE``: the runner as XCP master, a calibration change at a step.

In lock-step the runner sends nothing of step ``STEP`` before the controller answered the
XCP commands: CONNECT (once), SET_MTA and UPLOADs of the value it holds, SET_MTA and the
DOWNLOADs of the new one. The controller serves them between steps and takes the working
page at the next step boundary, the ``STEP``'s demand, so the change acts from exactly that
step on, run after run. :attr:`XcpScript.done` records each change with the old value the
controller held, so a run against an ECU that reports nothing itself (``--controller
external``) still records every change it made.
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass
from typing import Any

import can

from controller.calibration import Calibration
from controller.xcp.endpoint import CMD_MESSAGE, RES_MESSAGE
from controller.xcp.memory import DTYPES, CalibrationPage

from ..errors import ControllerTimeoutError, ProtocolError, RunnerError

#: how long one XCP command may take to be answered (it is served between steps)
XCP_TIMEOUT_S = 2.0
_ERRORS = {0x20: "unknown command", 0x22: "out of range", 0x23: "write protected",
           0x24: "access denied", 0x29: "sequence"}


class XcpSetError(RunnerError):
    """A ``--xcp-set`` that cannot apply (one line)."""


@dataclass(frozen=True)
class ScriptedSet:
    step: int
    name: str
    value: Any
    address: int
    data: bytes
    fmt: str  #: its struct format (little-endian)
    enum: tuple[str, ...] = ()  #: the names its raw index stands for, if an enum

    def value_of(self, raw: bytes) -> Any:
        """The physical value of the characteristic's bytes, as ``--xcp-set`` names it."""
        (v,) = struct.unpack(self.fmt, raw)
        if self.enum:
            return self.enum[v] if 0 <= v < len(self.enum) else v
        return v


def parse_xcp_set(text: str, calibration: Calibration) -> ScriptedSet:
    """``STEP:NAME=VALUE`` for a scalar characteristic of the calibration page."""
    where = f"--xcp-set {text!r}"
    try:
        at, rest = text.split(":", 1)
        name, value = rest.split("=", 1)
        step = int(at)
    except ValueError:
        raise XcpSetError(f"{where}: expected STEP:NAME=VALUE, e.g. 300:ecms.soc_ref=0.58"
                          ) from None
    if step < 1:
        raise XcpSetError(f"{where}: STEP must be >= 1 (step 0 runs the calibration file)")
    items = {it.name: it for it in CalibrationPage(calibration).items}
    it = items.get(name.strip())
    if it is None or it.shape:
        scalars = ", ".join(n for n, i in items.items() if not i.shape and i.writable)
        raise XcpSetError(f"{where}: {name!r} is not a scalar characteristic; one of {scalars}")
    if not it.writable:
        raise XcpSetError(f"{where}: {it.name} is read-only")
    try:
        if it.enum:
            raw: Any = it.enum.index(value.strip())
        elif it.dtype == "f64":
            raw = float(value)
        else:
            raw = int(value)
    except ValueError:
        want = " | ".join(it.enum) if it.enum else ("a number" if it.dtype == "f64"
                                                    else "an integer")
        raise XcpSetError(f"{where}: {it.name} takes {want}, got {value!r}") from None
    if not it.enum and not it.lower <= raw <= it.upper:
        raise XcpSetError(f"{where}: {it.name} = {raw} outside its limits "
                          f"[{it.lower:g}, {it.upper:g}]")
    fmt = "<" + DTYPES[it.dtype][0]
    return ScriptedSet(step, it.name, value.strip() if it.enum else raw, it.address,
                       struct.pack(fmt, raw), fmt, tuple(it.enum or ()))


class XcpScript:
    """The scripted changes of one run, sent on the plant's bus before their step."""

    def __init__(self, sets: list[ScriptedSet], db: Any) -> None:
        self.sets = sorted(sets, key=lambda s: s.step)
        self.cmd_id = db.get_message_by_name(CMD_MESSAGE).frame_id
        self.res_id = db.get_message_by_name(RES_MESSAGE).frame_id
        self.connected = False
        self.done: list[dict[str, Any]] = []

    def before_step(self, k: int, bus: can.BusABC, log: Any) -> None:
        due = [s for s in self.sets if s.step == k]
        for s in due:
            if not self.connected:
                self._request(bus, log, bytes([0xFF, 0x00]))
                self.connected = True
            set_mta = bytes([0xF6, 0, 0, 0]) + struct.pack("<I", s.address)
            self._request(bus, log, set_mta)
            old = b""
            while len(old) < len(s.data):  # UPLOAD: at most 7 bytes per answer on CAN
                n = min(7, len(s.data) - len(old))
                old += self._request(bus, log, bytes([0xF5, n]))[1:1 + n]
            self._request(bus, log, set_mta)
            for j in range(0, len(s.data), 6):
                part = s.data[j:j + 6]
                self._request(bus, log, bytes([0xF0, len(part)]) + part)
            self.done.append({"step": s.step, "characteristic": s.name,
                              "old": s.value_of(old), "new": s.value})

    def _request(self, bus: can.BusABC, log: Any, cto: bytes) -> bytes:
        msg = can.Message(arbitration_id=self.cmd_id, data=cto.ljust(8, b"\0"),
                          is_extended_id=False)
        bus.send(msg)
        log.write(_stamped(msg))
        deadline = time.monotonic() + XCP_TIMEOUT_S
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise ControllerTimeoutError(
                    f"--xcp-set: no XCP answer to command 0x{cto[0]:02X} within "
                    f"{XCP_TIMEOUT_S:g} s (is the controller started with --xcp?)")
            got = bus.recv(timeout=left)
            if got is None:
                continue
            log.write(_stamped(got))
            if got.arbitration_id != self.res_id or got.is_extended_id or not got.data:
                continue  # in lock-step nothing else is due now: kept in the log only
            pid = got.data[0]
            if pid == 0xFF:
                return bytes(got.data)
            if pid == 0xFE:
                code = got.data[1] if len(got.data) > 1 else -1
                raise ProtocolError(f"--xcp-set: XCP command 0x{cto[0]:02X} refused: error "
                                    f"0x{code:02X} {_ERRORS.get(code, '')}".rstrip())
            # a DAQ DTO of the previous step: not an answer


def _stamped(msg: can.Message) -> can.Message:
    return can.Message(arbitration_id=msg.arbitration_id, data=bytes(msg.data), dlc=msg.dlc,
                       is_extended_id=msg.is_extended_id, timestamp=time.time())
