"""One control step as an ECU does it: receive, check, decide, send.

:class:`ControllerNode` holds no bus and reads no clock of its own (the clock is
injected), so the same object runs inside the controller process, in the
offline runner and in tests. Three separate places do the work, as in opendbc:
``carstate`` decodes CAN into state, ``strategy.decide`` decides, ``carcontroller``
builds the messages.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import can

from dbc.codec import Codec, Decoded, DecodeError
from dbc.tracker import RxMonitor

from .calibration import Calibration
from .carcontroller import (
    FAULT_COUNTER_ERRORS,
    FAULT_CRC_ERRORS,
    FAULT_FALLBACK,
    FAULT_PLANT_STALE,
    CarController,
)
from .carstate import HELD_MESSAGES, STATE_MESSAGES, STEP_MODULO, CarState, StepState
from .interface import DRIVABILITY_REASONS, STEPS_SATURATED, STRATEGIES
from .strategy import Decision, Inputs, Memory, decide

if TYPE_CHECKING:
    from .xcp.endpoint import XcpEndpoint

#: ``decide``'s signature: the Python strategy or the C core (:mod:`controller.ccore`).
DecideFn = Callable[[Inputs, Memory, Calibration, str], tuple[Decision, Memory]]

BENCH_START = 1
BENCH_SHUTDOWN = 2
#: BENCH_CONTROL.BenchProtocolVersion this node speaks; a start with another is refused
PROTOCOL_VERSION = 2

#: The controller uses a state message's last valid data for at most this many steps
#: (lock-step: counted in steps; realtime: also (HOLD_STEPS + 0.5) cycle times on its clock),
#: then falls back to the safe strategy until every message is fresh again.
HOLD_STEPS = 3

#: The safe strategy's command: engine off (unfuelled), mode 1, zero set-points -- the same
#: as the plant's ``Plant.safe_command()``. With stale measurements any engine set-point may
#: contradict the real engine/MG speeds (eCVT kinematics couple them); engine off in mode 1
#: is feasible at every vehicle speed, and the plant's MG2 and friction brakes carry the
#: demand as far as the battery allows (trace misses and SOC drain, bounded by the fault).
SAFE_DECISION = Decision(False, 1, 0.0, 0.0, fallback=True, reason="safe_fallback")


@dataclass
class NodeStats:
    steps: int = 0
    overruns: int = 0
    rx_errors: Counter[str] = field(default_factory=Counter)
    stale_steps: int = 0  #: steps decided on held (not this step's) data
    fallback_steps: int = 0  #: steps commanded by the safe strategy
    fallback_entries: int = 0  #: transitions normal -> safe strategy
    refused_starts: int = 0  #: BENCH_CONTROL starts refused (another DBC hash or version)
    #: steps whose engine state a drivability rule set against the strategy's own rule
    drivability_overrides: Counter[str] = field(default_factory=Counter)


class ControllerNode:
    def __init__(
        self,
        calibration: Calibration,
        strategy: str,
        codec: Codec,
        *,
        dbc_hash: int,
        deadline_s: float = 0.010,
        clock_ns: Callable[[], int] = time.perf_counter_ns,
        decide_fn: DecideFn = decide,
        step_clock_s: float | None = None,
        xcp: XcpEndpoint | None = None,
    ) -> None:
        if strategy not in STRATEGIES:
            raise ValueError(f"unknown strategy {strategy!r}; expected one of {STRATEGIES}")
        self.strategy = strategy
        self.calibration = calibration
        self._codec = codec
        self._dbc_hash = dbc_hash
        self._deadline_ns = int(deadline_s * 1e9)
        self._clock_ns = clock_ns
        self._decide = decide_fn
        # Lock-step: the bench pauses between steps as long as it likes, so wall time says
        # nothing about freshness; time is then the step's (see _step_time), the same
        # clock in the controller process and in the offline runner.
        self._step_clock_s = step_clock_s
        self._cc = CarController(codec)
        # the codec's names never change: looked up once, not per frame
        self._names = {codec.frame_id(n): n for n in codec.message_names}
        self._plant_names = frozenset(n for n in codec.message_names if n.startswith("PLANT_"))
        # a step's state frames in one go (on_messages): their ids and generated decoders
        self._in_step_ids = tuple(codec.frame_id(n) for n in STATE_MESSAGES)
        found = tuple(f for f in map(codec.decoder, STATE_MESSAGES) if f is not None)
        self._in_step_decoders = found if len(found) == len(STATE_MESSAGES) else None
        #: the XCP slave (calibration and measurement), None when the node offers none
        self.xcp = xcp
        self._new_session()
        self.stats = NodeStats()
        self.shutdown_requested = False
        #: why the last session start was refused (one line), None while in a session or idle;
        #: plant frames are ignored while it is set
        self.refusal: str | None = None

    def _new_session(self) -> None:
        """Fresh receive state: a new session's step 0 is not an old demand of the last one."""
        self._state = CarState()
        timeouts = {
            n: (HOLD_STEPS + 0.5) * (self._codec.cycle_time_s(n) or 0.1) for n in STATE_MESSAGES
        }
        self.rx = RxMonitor(self._codec, STATE_MESSAGES, timeout_s=timeouts)
        #: the trackers whose freshness bounds the hold (the demand's is this step's)
        self._held_trackers = tuple(self.rx.trackers[n] for n in HELD_MESSAGES)
        self._in_step_trackers = tuple(self.rx.trackers[n] for n in STATE_MESSAGES)
        self._flags_judged = -1  #: rx.long_judged when _error_flags was counted
        self._error_flags = 0
        self.in_fallback = False
        self._memory = Memory.initial()
        self._clock_step = -1  #: latest step seen on a PLANT_DEMAND (before E2E checks)

    def hello(self, nonce: int = 0, *, refused: bool = False) -> can.Message:
        """The start-up hello (nonce 0: it answers no start), or the answer to a start."""
        return self._cc.hello(self.strategy, self._dbc_hash, self.calibration.hash, nonce,
                              refused=refused, xcp=self.xcp is not None)

    def on_message(self, msg: can.Message, now_s: float) -> list[can.Message]:
        """Handle one received frame; return the frames to send in answer (maybe none)."""
        if self.xcp is not None and self.xcp.handles(msg):
            return self.xcp.on_frame(msg)  # between steps: the loop is single-threaded
        t0 = self._clock_ns()
        name = self._names.get(msg.arbitration_id) if not msg.is_extended_id else None
        if name == "BENCH_CONTROL":
            try:
                bench = self._codec.decode(msg)
            except DecodeError as exc:
                self.stats.rx_errors[type(exc).__name__] += 1
                return []
            return self._on_bench_control(bench.signals)
        if name not in self._plant_names:
            return []  # our own frames echoed back, or traffic that is not ours
        if self.refusal is not None:
            return []  # no session with a bench on another DBC: its frames mean something else
        if self.shutdown_requested:
            return []  # the session is over until the next start
        # decoded once, for the lock-step clock and the receive checks alike
        checked: Decoded | DecodeError
        try:
            checked = self._codec.decode(msg)
        except DecodeError as exc:
            checked = exc
        if self._step_clock_s is not None:
            now_s = self._step_time(checked, name) * self._step_clock_s
        # drops bad CRC / repeated / out-of-range frames
        decoded = self.rx.feed_checked(msg, now_s, checked)
        if decoded is None:
            return []
        step_state = self._state.update(decoded)
        if step_state is None:
            return []
        return self._step(step_state, now_s, t0)

    def on_messages(self, msgs: list[can.Message], now_s: float) -> list[can.Message]:
        """:meth:`on_message` for each of ``msgs`` in order, all at ``now_s``; the answers in
        order (the offline runner hands a step's state frames over in one call). A clean
        step is taken in one go (:meth:`_in_step`), unless ``on_message`` was replaced (a
        subclass's or a test's): then each frame goes through that one."""
        if (len(msgs) == 4 and self._in_step_decoders is not None
                and type(self).on_message is _ON_MESSAGE):
            done = self._in_step(msgs, now_s)
            if done is not None:
                return done
        on_message = self.on_message
        answers: list[can.Message] = []
        for m in msgs:
            answers += on_message(m, now_s)
        return answers

    def _in_step(self, msgs: list[can.Message], now_s: float) -> list[can.Message] | None:
        """:meth:`on_messages` of a step's four state frames in the common case, or None
        having changed nothing: a session runs without XCP, the frames are PLANT_BATTERY,
        PLANT_POWERTRAIN, PLANT_MG and PLANT_DEMAND in this order, each decodes, all carry
        the next E2E counter of a fresh message and the demand names the next step. Then
        the frame-by-frame way would accept each in sequence and decide on this step's data
        (nothing stale, nothing too old): that is done here in one go, with the same
        objects and counts."""
        if self.xcp is not None or self.refusal is not None or self.shutdown_requested:
            return None
        mb, mp, mg, md = msgs
        ib, ip, ig, idem = self._in_step_ids
        if (mb.arbitration_id != ib or mp.arbitration_id != ip or mg.arbitration_id != ig
                or md.arbitration_id != idem):
            return None
        assert self._in_step_decoders is not None
        db, dp, dg, dd = self._in_step_decoders
        try:  # a frame a decoder refuses (or chokes on) is the long way's to word and count
            b, p, g = db(mb), dp(mp), dg(mg)
            # ExecTime from taking the demand, as frame by frame (docs/can.md)
            t0 = self._clock_ns()
            d = dd(md)
        except Exception:  # noqa: BLE001
            return None
        c = d.counter
        raw = int(d.signals["Step"])
        if self._step_clock_s is not None:
            # _step_time of each frame: the next counter and the next step, all at last + 1
            nxt = self._clock_step + 1
            if nxt <= 0 or c != nxt & 0x0F or raw != nxt % STEP_MODULO:
                return None
            now_s = nxt * self._step_clock_s
        else:
            nxt = -1
        state = self._state
        step = state.next_step(raw)
        if step is None or not self.rx.accept_in_sequence(self._in_step_trackers,
                                                          (b, p, g, d), c, now_s):
            return None
        if nxt > 0:
            self._clock_step = nxt
        inputs = state.update_in_step(b, p, g, d, raw, step)
        # _step with a step state of this step's data only: fresh, so no fallback
        self.in_fallback = False
        decision = self._decided(inputs)
        command, diag, _ = self._frames(raw, decision, t0, self.strategy, ())
        return [command, diag]

    def _step(self, step_state: StepState, now_s: float, t0: int) -> list[can.Message]:
        """Decide a step whose demand arrived; its command and diag frames."""
        if self.xcp is not None:  # the step boundary: a DOWNLOAD takes effect here
            self.calibration = self.xcp.commit(step_state.inputs.step)
        stats = self.stats
        if step_state.stale:
            stats.stale_steps += 1
        too_old = step_state.max_age_steps > HOLD_STEPS
        if not too_old:
            for tr in self._held_trackers:
                if not tr.is_fresh(now_s):
                    too_old = True
                    break
        if too_old:
            if not self.in_fallback:
                stats.fallback_entries += 1
            self.in_fallback = True
            stats.fallback_steps += 1
            decision = SAFE_DECISION
            self._memory = _safe_memory(self._memory)
        else:
            self.in_fallback = False
            decision = self._decided(step_state.inputs)
        strategy = "safe" if too_old else self.strategy
        command, diag, exec_us = self._frames(step_state.inputs.step, decision, t0, strategy,
                                              step_state.stale)
        if self.xcp is not None:
            self.xcp.record(step_state.inputs, decision, self._memory, self.calibration,
                            strategy, exec_us)
        return [command, diag]

    def _decided(self, inputs: Inputs) -> Decision:
        """The strategy's decision on ``inputs`` (its memory carried on), drivability counted."""
        decision, self._memory = self._decide(inputs, self._memory, self.calibration,
                                              self.strategy)
        base = _reason_base(decision.reason)
        if base in DRIVABILITY_REASONS:
            self.stats.drivability_overrides[base] += 1
        return decision

    def _frames(self, step: int, decision: Decision, t0: int, strategy: str,
                stale: tuple[str, ...]) -> tuple[can.Message, can.Message, int]:
        """The step's command and diag, and its ExecTime (us): from ``t0`` to the command
        encoded, judged against the deadline."""
        stats = self.stats
        command = self._cc.command(step, decision)
        exec_ns = self._clock_ns() - t0
        stats.steps += 1
        if exec_ns > self._deadline_ns:
            stats.overruns += 1
        exec_us = exec_ns // 1000
        diag = self._cc.diag(step, strategy, exec_us, stats.overruns, self._fault_flags(stale))
        return command, diag, exec_us

    def poll_xcp(self) -> list[can.Message]:
        """The XCP step event's frames (DAQ), to send after the step's own frames."""
        return self.xcp.poll() if self.xcp is not None else []

    def _step_time(self, dec: Decoded | DecodeError, name: str) -> int:
        """The step a plant frame belongs to, for the lock-step clock.

        A PLANT_DEMAND names its step (read here before any E2E check, only for the
        clock; a frame that does not decode says nothing); the other state frames go
        before their step's demand, so their E2E counter says how many steps after the
        last demand they are (1..7; anything else, e.g. a replayed old frame, counts as
        the next step). So a silence advances the clock as it advances the plant.
        """
        last = self._clock_step
        if isinstance(dec, DecodeError):
            return last + 1
        if name == "PLANT_DEMAND":
            raw = int(dec.signals["Step"])
            ahead = (raw - last) % STEP_MODULO if last >= 0 else raw + 1
            if 0 < ahead < STEP_MODULO // 2:
                self._clock_step = last + ahead
            return self._clock_step
        ahead = (dec.counter - last) % 16
        return last + ahead if 1 <= ahead <= 7 else last + 1

    def report(self) -> dict[str, Any]:
        """Counts for the run summary / the exit log line (JSON-able)."""
        s = self.stats
        return {
            "steps": s.steps,
            "overruns": s.overruns,
            "stale_steps": s.stale_steps,
            "fallback_steps": s.fallback_steps,
            "fallback_entries": s.fallback_entries,
            "refused_starts": s.refused_starts,
            "drivability_overrides": dict(sorted(s.drivability_overrides.items())),
            "old_demands": self._state.old_demands,  # this session's
            "bench_rx_errors": dict(s.rx_errors),
            "rx": self.rx.counters(),
        } | ({"xcp": self.xcp.report()} if self.xcp is not None else {})

    def _fault_flags(self, stale: tuple[str, ...]) -> int:
        rx = self.rx
        # the error counts change only on the frames RxMonitor judges the long way, so the
        # flags they give are recounted only after one of those
        if rx.long_judged != self._flags_judged:
            self._flags_judged = rx.long_judged
            trackers = rx.trackers.values()
            crc = sum(t.crc_errors for t in trackers)
            seq = sum(t.repeated + t.wrong_sequence + t.lost for t in trackers)
            self._error_flags = (FAULT_CRC_ERRORS if crc else 0) | (
                FAULT_COUNTER_ERRORS if seq else 0)
        return (
            (FAULT_PLANT_STALE if stale else 0)
            | self._error_flags
            | (FAULT_FALLBACK if self.in_fallback else 0)
        )

    def _on_bench_control(self, signals: dict[str, float]) -> list[can.Message]:
        command = int(signals["BenchCommand"])
        if command == BENCH_SHUTDOWN:
            self.shutdown_requested = True
            return []
        if command != BENCH_START:
            return []
        # Any start ends the session that runs: a refused one leaves none.
        self.shutdown_requested = False
        nonce = int(signals["BenchSessionNonce"])
        bench_hash = int(signals["BenchDbcHash"])
        version = int(signals["BenchProtocolVersion"])
        if bench_hash != self._dbc_hash:
            why = (f"bench DBC hash {bench_hash:08x} != controller DBC hash "
                   f"{self._dbc_hash:08x}: session refused, both sides must load the same "
                   "DBC file")
        elif version != PROTOCOL_VERSION:
            why = (f"bench protocol version {version} != {PROTOCOL_VERSION}: session refused")
        else:
            self.refusal = None
            self._new_session()
            return [self.hello(nonce)]
        # Refuse but stay up, as an ECU does: the hello (strategy 0, our DBC hash, the
        # start's nonce) lets the bench say why, and a later good start is accepted.
        self.stats.refused_starts += 1
        self.refusal = why
        return [self.hello(nonce, refused=True)]


#: the node's own on_message, whose frame-by-frame work _in_step does in one go
_ON_MESSAGE = ControllerNode.on_message


@functools.lru_cache(maxsize=256)
def _reason_base(reason: str) -> str:
    """A decision reason's rule, without the modifiers ``+`` appends (a few distinct tags)."""
    return reason.split("+", 1)[0]


def _safe_memory(memory: Memory) -> Memory:
    """The memory after a safe-strategy step: engine off, mode 1, timers as ``decide`` runs them."""
    d = SAFE_DECISION
    eng = 1 if memory.engine_on != d.engine_on else memory.engine_steps + 1
    mode = 1 if memory.mode != d.mode else memory.mode_steps + 1
    return dataclasses.replace(
        memory,
        engine_on=d.engine_on,
        mode=d.mode,
        engine_speed_rpm=0.0,
        engine_torque_nm=0.0,
        engine_steps=min(eng, STEPS_SATURATED),
        mode_steps=min(mode, STEPS_SATURATED),
    )
