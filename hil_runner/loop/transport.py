"""How one step's frames reach the controller and its answer comes back.

``OfflineTransport`` hands the plant's encoded frames to an in-process
:class:`controller.node.ControllerNode`; ``BusTransport`` sends them on a
python-can bus to a controller process (or a real ECU) and waits for the answer.
Both pass every frame through the same :class:`~hil_runner.loop.faults.FaultInjector`
(plant->controller on the way out, controller->plant on the way back) and the same
plant-side :class:`~plant.node.CommandReceiver` (E2E CRC/counter checks, step match),
and return the same :class:`Reply`, so a run gives identical numbers on every bus. Every
controller frame is shown to the run's :class:`~.guard.SessionGuard` as it left the
controller, before the fault layer: a second controller ends the run in both.

A :class:`Reply` without a command is a *miss* and says why (``Reply.why``): lost (its
CTRL_DIAG came alone), unsent (the step's demand never went out intact), timeout, or the
controller process is gone; the session decides what the plant does about it (hold, then
safe state). Lock-step waits for the command up to the liveness timeout, so a late one is
still applied (docs/reliability.md, "Lock-step: deterministic whatever the load").
"""

from __future__ import annotations

import heapq
import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import can

from dbc.codec import Codec, Decoded, DecodeError
from plant.frozen import builder
from plant.node import CommandReceiver, answered_step

from .canlog import CanLog
from .faults import C2P, P2C, FaultInjector, FaultPlan
from .guard import SessionGuard

STEP_MODULO = 1 << 16
#: After the step's command arrived, wait at most this long for its CTRL_DIAG (sent right after;
#: a later one is taken in the next step as ``Reply.late_diag``).
DIAG_GRACE_S = 0.005
#: While waiting, check this often whether the controller process is still alive.
ALIVE_POLL_S = 0.005


@dataclass(frozen=True, slots=True)
class Reply:
    command: Decoded | None  #: None: no valid CTRL_COMMAND for the step (see ``why``)
    diag: Decoded | None
    rtt_ms: float | None
    #: the previous step's CTRL_DIAG, which trailed its command into this step
    late_diag: Decoded | None = None
    #: without a command: "lost" (its CTRL_DIAG came alone), "unsent" (the step's
    #: PLANT_DEMAND did not reach the wire intact: no answer can come), "timeout"
    #: (nothing valid within the wait), "dead" (the controller process exited)
    why: str | None = None


#: a step's reply, every field positionally (plant.frozen: a fraction of the dataclass's cost)
_new_reply = builder(Reply)


class InProcessNode(Protocol):
    """What an in-process transport calls: controller/node.py's ``ControllerNode`` or the
    C firmware's node (controller/firmware/host.py's ``FirmwareNode``)."""

    def on_message(self, msg: can.Message, now_s: float) -> list[can.Message]: ...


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


def demand_sent(
    demand_id: int, frames: list[can.Message], wire: list[tuple[float, can.Message]]
) -> bool:
    """Did the step's PLANT_DEMAND go on the wire intact (maybe delayed)?

    The plant knows what it transmitted: a demand the fault layer dropped, corrupted or
    truncated cannot be answered, so waiting out the liveness timeout would only cost
    time (and give the same result as not waiting).
    """
    want = next((bytes(f.data) for f in frames if f.arbitration_id == demand_id), None)
    if want is None:
        return True
    return any(m.arbitration_id == demand_id and bytes(m.data) == want for _, m in wire)


class _Answer:
    """The bookkeeping of one step's answer, the same for both transports."""

    def __init__(self, step: int) -> None:
        self.step = step % STEP_MODULO
        self.command: Decoded | None = None
        self.diag: Decoded | None = None
        self.late_diag: Decoded | None = None
        self.why: str | None = None

    def take(self, dec: Decoded, command_pending: Callable[[], bool]) -> bool:
        """Record an accepted frame; True when the step's answer is settled.
        ``command_pending()``: is a CTRL_COMMAND still on its way? (asked only of a diag
        that came without one)"""
        if answered_step(dec) != self.step:  # the previous step's trailing diag
            self.late_diag = self.late_diag or dec
            return False
        if dec.name == "CTRL_COMMAND" and self.command is None:
            self.command = dec
        elif dec.name == "CTRL_DIAG" and self.diag is None:
            self.diag = dec
            if self.command is None and not command_pending():
                # the controller sends its command first: a diag alone means the command
                # was lost on the way (no need to wait for it)
                self.why = "lost"
                return True
        return self.command is not None and self.diag is not None

    def reply(self, rtt_ms: float | None, why: str | None = None) -> Reply:
        if self.command is None and self.why is None:
            self.why = why or "timeout"
        return _new_reply(self.command, self.diag, rtt_ms, self.late_diag,
                          None if self.command is not None else self.why)


class InProcessTransport:
    """What the two in-process transports share: the controller node called directly, the
    session guard, the CAN log and the plant's command receiver, on simulated time."""

    label = "offline"

    def __init__(
        self,
        node: InProcessNode,
        codec: Codec,
        log: CanLog,
        dt_s: float,
        *,
        receiver: CommandReceiver | None = None,
        response_timeout_s: float = 1.0,
        guard: SessionGuard | None = None,
    ) -> None:
        self._node = node
        self._guard = guard or SessionGuard(codec, self.label)
        self._codec = codec
        self._log = log
        self._dt_s = dt_s
        self.receiver = receiver or CommandReceiver(codec, dt_s)
        self._timeout_s = response_timeout_s
        self._command_id = codec.frame_id("CTRL_COMMAND")
        self._setup()

    def _setup(self) -> None:
        """A subclass's own state, made at the end of the shared constructor."""

    def close(self) -> None:
        pass


class OfflineTransport(InProcessTransport):
    """In-process: every frame still goes through DBC encode -> bytes -> decode.

    Time is simulated: step k starts at ``k * dt_s``; a delayed frame arrives that much
    later. The plant waits for the step's command up to ``response_timeout_s`` of
    simulated time (lock-step: the liveness timeout), unless the answer is settled
    earlier: the command and its diag came, the diag came alone (command lost), or the
    step's PLANT_DEMAND never went out intact.
    """

    def __init__(
        self,
        node: InProcessNode,
        codec: Codec,
        log: CanLog,
        dt_s: float,
        *,
        injector: FaultInjector | None = None,
        receiver: CommandReceiver | None = None,
        response_timeout_s: float = 1.0,
        guard: SessionGuard | None = None,
    ) -> None:
        super().__init__(node, codec, log, dt_s, receiver=receiver,
                         response_timeout_s=response_timeout_s, guard=guard)
        self._inj = injector or _no_faults(codec, dt_s)
        self._queue: list[tuple[float, int, str, can.Message]] = []
        self._seq = itertools.count()
        self._demand_id = codec.frame_id("PLANT_DEMAND")

    def _command_queued(self) -> bool:
        return any(d == C2P and m.arbitration_id == self._command_id for _, _, d, m in self._queue)

    def exchange(self, step: int, frames: list[can.Message]) -> Reply:
        t0 = step * self._dt_s
        wire = self._inj.apply(P2C, frames, step)
        for delay, frame in wire:
            heapq.heappush(self._queue, (t0 + delay, next(self._seq), P2C, frame))
        ans = _Answer(step)
        t_cmd: float | None = None
        sent = demand_sent(self._demand_id, frames, wire)
        end = t0 + self._timeout_s if sent else t0
        while self._queue and self._queue[0][0] <= end:
            t, _, direction, frame = heapq.heappop(self._queue)
            wire_msg = _copy_on_wire(frame, t)
            self._log.write(wire_msg)
            if direction == P2C:
                answers = self._node.on_message(wire_msg, t)
                for a in answers:
                    self._guard.observe(a, step)
                for delay, a in self._inj.apply(C2P, answers, step):
                    heapq.heappush(self._queue, (t + delay, next(self._seq), C2P, a))
                continue
            dec = self.receiver.feed(wire_msg, t0, step, previous_diag=True)
            if dec is None:
                continue
            had = ans.command
            settled = ans.take(dec, self._command_queued)
            if had is None and ans.command is not None:
                t_cmd = t
                end = min(end, t + DIAG_GRACE_S)
            if settled:
                break
        rtt = None
        if self._inj.plan.has_delay and t_cmd is not None:
            rtt = (t_cmd - t0) * 1000.0
        return ans.reply(rtt, None if sent else "unsent")


class BusTransport:
    """Lock-step over a python-can bus: send the step's frames, wait for its command + diag.

    Frames the fault layer delays are ordered on step time, as offline: a frame of step j
    delayed by d is due at ``j * dt + d``; within the current step that maps to the wall
    time elapsed since its frames went out, and anything due before the step started goes
    first. So a delay means the same on every bus and the order of frames does not depend
    on how fast the host ran the previous steps.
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
        guard: SessionGuard | None = None,
    ) -> None:
        self.label = label
        self._guard = guard or SessionGuard(codec, label)
        self._received: list[can.Message] = []  #: off the wire this step, for the guard
        #: without faults the frame fed to the receiver is the one off the wire: its decode
        #: serves the guard too (decoded once, as offline); the frame is kept with it, so
        #: its id cannot be another frame's while the entry lives
        self._decoded: dict[int, tuple[can.Message, Decoded | DecodeError]] = {}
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
        self._demand_id = codec.frame_id("PLANT_DEMAND")
        self._command_id = codec.frame_id("CTRL_COMMAND")

    def _send_due(self, s_now: float) -> None:
        """Every frame due by step time ``s_now``, sent back to back and logged after the
        last (the demand, last of a step, goes out without waiting for the others' log
        writes; each is stamped when it went)."""
        out, sent = self._out, []
        try:
            while out and out[0][0] <= s_now:
                msg = heapq.heappop(out)[2]
                self._bus.send(msg)
                sent.append((msg, time.time()))
        finally:  # a send that fails ends the run: the frames that went out stay logged
            for msg, t in sent:
                self._log.write(_copy_on_wire(msg, t))

    def exchange(self, step: int, frames: list[can.Message]) -> Reply:
        try:
            return self._exchange(step, frames)
        finally:
            self._check_received(step)

    def _exchange(self, step: int, frames: list[can.Message]) -> Reply:
        t_sent = self._clock()
        sim0 = step * self._dt_s

        def sim_now() -> float:
            return sim0 + (self._clock() - t_sent)

        wire = self._inj.apply(P2C, frames, step)
        for delay, frame in wire:
            heapq.heappush(self._out, (sim0 + delay, next(self._seq), frame))
        sent = demand_sent(self._demand_id, frames, wire)
        ans = _Answer(step)
        rtt_ms: float | None = None
        deadline = t_sent + (self._timeout_s if sent else 0.0)
        next_alive = t_sent + ALIVE_POLL_S
        while True:
            now = self._clock()
            s_now = sim0 + (now - t_sent)
            self._send_due(s_now)
            settled = False
            while self._in and self._in[0][0] <= s_now:
                msg = heapq.heappop(self._in)[2]
                self._log.write(_copy_on_wire(msg, time.time()))
                dec = self._feed(msg, sim0, step)
                if dec is None:
                    continue
                had = ans.command
                settled = ans.take(dec, self._command_incoming)
                if had is None and ans.command is not None:
                    rtt_ms = (now - t_sent) * 1000.0
                    deadline = min(deadline, now + DIAG_GRACE_S)
                if settled:
                    break
            if settled or now >= deadline:
                break
            if now >= next_alive and self._alive is not None:
                next_alive = now + ALIVE_POLL_S
                if self._alive() is not None:
                    return ans.reply(rtt_ms, "dead")
            wake = min(deadline, next_alive)
            if self._out:
                wake = min(wake, t_sent + (self._out[0][0] - sim0))
            if self._in:
                wake = min(wake, t_sent + (self._in[0][0] - sim0))
            got = self._bus.recv(timeout=max(wake - now, 0.0))
            if got is None:
                continue
            self._received.append(got)  # judged when the step is settled: no time taken here
            t_rx = sim_now()
            for delay, m in self._inj.apply(C2P, [got], step):
                heapq.heappush(self._in, (t_rx + delay, next(self._seq), m))
        return ans.reply(rtt_ms, None if sent else "unsent")

    def _command_incoming(self) -> bool:
        """Is a CTRL_COMMAND among the frames received but not yet due?"""
        return any(m.arbitration_id == self._command_id for _, _, m in self._in)

    def _feed(self, msg: can.Message, sim0: float, step: int) -> Decoded | None:
        if not self._inj.plan.empty:
            return self.receiver.feed(msg, sim0, step, previous_diag=True)
        try:
            checked: Decoded | DecodeError = self._codec.decode(msg)
        except DecodeError as exc:
            checked = exc
        self._decoded[id(msg)] = (msg, checked)
        return self.receiver.feed(msg, sim0, step, previous_diag=True, checked=checked)

    def _check_received(self, step: int) -> None:
        """The guard's look at this step's frames as they came off the wire (its rules need
        no timing); a frame that ends the run stays in the log."""
        got, self._received = self._received, []
        decoded, self._decoded = self._decoded, {}
        for msg in got:
            seen = decoded.get(id(msg))
            try:
                self._guard.observe(msg, step, seen[1] if seen and seen[0] is msg else None)
            except Exception:
                self._log.write(_copy_on_wire(msg, time.time()))
                raise

    def why_silent(self) -> str | None:
        return self._alive() if self._alive else None

    def close(self) -> None:
        pass
