"""How one step's frames reach the controller and its answer comes back.

``OfflineTransport`` hands the plant's encoded frames to an in-process
:class:`controller.node.ControllerNode`; ``BusTransport`` sends them on a
python-can bus to a controller process (or a real ECU) and waits for the answer.
Both return the same :class:`Reply`, so a run gives identical numbers on every bus.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import can

from controller.node import ControllerNode
from dbc.codec import Codec, Decoded, DecodeError

from .canlog import CanLog
from .errors import ControllerTimeoutError

STEP_MODULO = 1 << 16


@dataclass(frozen=True)
class Reply:
    command: Decoded
    diag: Decoded | None
    rtt_ms: float | None


class Transport(Protocol):
    label: str

    def exchange(self, step: int, frames: list[can.Message]) -> Reply: ...

    def close(self) -> None: ...


def _copy_on_wire(msg: can.Message, timestamp: float) -> can.Message:
    """What a receiver gets: the same id and bytes, nothing else shared with the sender."""
    return can.Message(
        arbitration_id=msg.arbitration_id,
        data=bytes(msg.data),
        dlc=msg.dlc,
        is_extended_id=msg.is_extended_id,
        timestamp=timestamp,
    )


class OfflineTransport:
    """In-process: every frame still goes through DBC encode -> bytes -> decode."""

    label = "offline"

    def __init__(self, node: ControllerNode, codec: Codec, log: CanLog, dt_s: float) -> None:
        self._node = node
        self._codec = codec
        self._log = log
        self._dt_s = dt_s

    def exchange(self, step: int, frames: list[can.Message]) -> Reply:
        t = step * self._dt_s
        answers: list[can.Message] = []
        for frame in frames:
            wire = _copy_on_wire(frame, t)
            self._log.write(wire)
            answers.extend(self._node.on_message(wire, t))
        command: Decoded | None = None
        diag: Decoded | None = None
        for ans in answers:
            wire = _copy_on_wire(ans, t)
            self._log.write(wire)
            dec = self._codec.decode(wire)
            if dec.name == "CTRL_COMMAND":
                command = dec
            elif dec.name == "CTRL_DIAG":
                diag = dec
        if command is None:
            raise ControllerTimeoutError(f"offline controller gave no command for step {step}")
        return Reply(command, diag, None)

    def close(self) -> None:
        pass


class BusTransport:
    """Lock-step over a python-can bus: send the step's frames, wait for its command + diag."""

    def __init__(
        self,
        bus: can.BusABC,
        codec: Codec,
        log: CanLog,
        label: str,
        *,
        response_timeout_s: float,
        alive: Callable[[], str | None] | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.label = label
        self._bus = bus
        self._codec = codec
        self._log = log
        self._timeout_s = response_timeout_s
        self._alive = alive
        self._clock = clock
        self.rx_errors = 0
        self.late_frames = 0

    def send(self, msg: can.Message) -> None:
        self._bus.send(msg)
        self._log.write(_copy_on_wire(msg, time.time()))

    def exchange(self, step: int, frames: list[can.Message]) -> Reply:
        t_sent = self._clock()
        for frame in frames:
            self.send(frame)
        want = step % STEP_MODULO
        command: Decoded | None = None
        diag: Decoded | None = None
        rtt_ms: float | None = None
        deadline = t_sent + self._timeout_s
        while command is None or diag is None:
            remaining = deadline - self._clock()
            if remaining <= 0:
                break
            msg = self._bus.recv(timeout=remaining)
            if msg is None:
                continue
            self._log.write(msg)
            try:
                dec = self._codec.decode(msg)
            except DecodeError:
                self.rx_errors += 1
                continue
            if dec.name == "CTRL_COMMAND":
                if int(dec.signals["CmdStep"]) == want:
                    command = dec
                    rtt_ms = (self._clock() - t_sent) * 1000.0
                else:
                    self.late_frames += 1
            elif dec.name == "CTRL_DIAG":
                if int(dec.signals["DiagStep"]) == want:
                    diag = dec
                else:
                    self.late_frames += 1
        if command is None:
            why = self._alive() if self._alive else None
            extra = f"; {why}" if why else ""
            raise ControllerTimeoutError(
                f"no CTRL_COMMAND for step {step} within {self._timeout_s * 1000:.0f} ms "
                f"on {self.label}{extra}"
            )
        return Reply(command, diag, rtt_ms)

    def close(self) -> None:
        pass
