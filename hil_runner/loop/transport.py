"""How one step's frames reach the controller and its answer comes back.

``OfflineTransport`` hands the plant's encoded frames to an in-process
:class:`controller.node.ControllerNode`; ``BusTransport`` sends them on a
python-can bus to a controller process (or a real ECU) and waits for the answer.
Both pass every frame through the same :class:`~hil_runner.loop.faults.FaultInjector`
(plant->controller on the way out, controller->plant on the way back) and the same
plant-side :class:`~plant.node.CommandReceiver` (E2E CRC/counter checks, step match),
and return the same :class:`Reply`, so a run gives identical numbers on every bus.

A :class:`Reply` without a command is a *miss* (nothing valid for this step within the
response window); the session decides what the plant does about it (hold, then safe state).
"""

from __future__ import annotations

import heapq
import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import can

from controller.node import ControllerNode
from dbc.codec import Codec, Decoded
from plant.node import CommandReceiver

from .canlog import CanLog
from .faults import C2P, P2C, FaultInjector, FaultPlan

STEP_MODULO = 1 << 16
#: After the step's command arrived, wait at most this long for its CTRL_DIAG (sent right after).
DIAG_GRACE_S = 0.005


@dataclass(frozen=True)
class Reply:
    command: Decoded | None  #: None: no valid CTRL_COMMAND for the step within the window
    diag: Decoded | None
    rtt_ms: float | None


class Transport(Protocol):
    label: str
    receiver: CommandReceiver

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


def _no_faults(codec: Codec, dt_s: float) -> FaultInjector:
    return FaultInjector(FaultPlan(), codec, dt_s)


class OfflineTransport:
    """In-process: every frame still goes through DBC encode -> bytes -> decode.

    Time is simulated: step k starts at ``k * dt_s``; a delayed frame arrives that much
    later; the command counts if it arrives within ``response_timeout_s`` of the step's
    start. Frames delayed past the window arrive during a later step (late, wrong step).
    """

    label = "offline"

    def __init__(
        self,
        node: ControllerNode,
        codec: Codec,
        log: CanLog,
        dt_s: float,
        *,
        injector: FaultInjector | None = None,
        receiver: CommandReceiver | None = None,
        response_timeout_s: float = 0.010,
    ) -> None:
        self._node = node
        self._codec = codec
        self._log = log
        self._dt_s = dt_s
        self._inj = injector or _no_faults(codec, dt_s)
        self.receiver = receiver or CommandReceiver(codec, dt_s)
        self._timeout_s = response_timeout_s
        self._queue: list[tuple[float, int, str, can.Message]] = []
        self._seq = itertools.count()

    def exchange(self, step: int, frames: list[can.Message]) -> Reply:
        t0 = step * self._dt_s
        for delay, frame in self._inj.apply(P2C, frames, step):
            heapq.heappush(self._queue, (t0 + delay, next(self._seq), P2C, frame))
        command: Decoded | None = None
        diag: Decoded | None = None
        t_cmd: float | None = None
        end = t0 + self._timeout_s
        while self._queue and self._queue[0][0] <= end:
            t, _, direction, frame = heapq.heappop(self._queue)
            wire = _copy_on_wire(frame, t)
            self._log.write(wire)
            if direction == P2C:
                answers = self._node.on_message(wire, t)
                for delay, ans in self._inj.apply(C2P, answers, step):
                    heapq.heappush(self._queue, (t + delay, next(self._seq), C2P, ans))
                continue
            dec = self.receiver.feed(wire, t0, step)
            if dec is None:
                continue
            if dec.name == "CTRL_COMMAND" and command is None:
                command, t_cmd = dec, t
            elif dec.name == "CTRL_DIAG" and diag is None:
                diag = dec
        rtt = None
        if self._inj.plan.has_delay and t_cmd is not None:
            rtt = (t_cmd - t0) * 1000.0
        return Reply(command, diag, rtt)

    def close(self) -> None:
        pass


class BusTransport:
    """Lock-step over a python-can bus: send the step's frames, wait for its command + diag.

    Delayed outgoing frames are sent when due (a frame delayed past the window goes out
    during the next step); delayed incoming frames are held back until due.
    """

    def __init__(
        self,
        bus: can.BusABC,
        codec: Codec,
        log: CanLog,
        label: str,
        *,
        response_timeout_s: float,
        dt_s: float = 0.1,
        injector: FaultInjector | None = None,
        receiver: CommandReceiver | None = None,
        alive: Callable[[], str | None] | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.label = label
        self._bus = bus
        self._codec = codec
        self._log = log
        self._timeout_s = response_timeout_s
        self._dt_s = dt_s
        self._inj = injector or _no_faults(codec, dt_s)
        self.receiver = receiver or CommandReceiver(codec, dt_s)
        self._alive = alive
        self._clock = clock
        self._out: list[tuple[float, int, can.Message]] = []
        self._in: list[tuple[float, int, can.Message]] = []
        self._seq = itertools.count()

    def send(self, msg: can.Message) -> None:
        self._bus.send(msg)
        self._log.write(_copy_on_wire(msg, time.time()))

    def exchange(self, step: int, frames: list[can.Message]) -> Reply:
        t_sent = self._clock()
        for delay, frame in self._inj.apply(P2C, frames, step):
            if delay <= 0 and not self._out:
                self.send(frame)
            else:
                heapq.heappush(self._out, (t_sent + delay, next(self._seq), frame))
        command: Decoded | None = None
        diag: Decoded | None = None
        rtt_ms: float | None = None
        deadline = t_sent + self._timeout_s
        now_sim = step * self._dt_s
        while command is None or diag is None:
            now = self._clock()
            while self._out and self._out[0][0] <= now:
                self.send(heapq.heappop(self._out)[2])
            while self._in and self._in[0][0] <= now:
                msg = heapq.heappop(self._in)[2]
                self._log.write(_copy_on_wire(msg, time.time()))
                dec = self.receiver.feed(msg, now_sim, step)
                if dec is None:
                    continue
                if dec.name == "CTRL_COMMAND" and command is None:
                    command = dec
                    rtt_ms = (now - t_sent) * 1000.0
                    deadline = min(deadline, now + DIAG_GRACE_S)
                elif dec.name == "CTRL_DIAG" and diag is None:
                    diag = dec
            if command is not None and diag is not None:
                break
            wake = deadline
            if self._out:
                wake = min(wake, self._out[0][0])
            if self._in:
                wake = min(wake, self._in[0][0])
            remaining = wake - now
            if now >= deadline:
                break
            got = self._bus.recv(timeout=max(remaining, 0.0))
            if got is None:
                continue
            t_rx = self._clock()
            for delay, m in self._inj.apply(C2P, [got], step):
                heapq.heappush(self._in, (t_rx + delay, next(self._seq), m))
        return Reply(command, diag, rtt_ms)

    def why_silent(self) -> str | None:
        return self._alive() if self._alive else None

    def close(self) -> None:
        pass
