"""One control step as an ECU does it: receive, check, decide, send.

:class:`ControllerNode` holds no bus and reads no clock of its own (the clock is
injected), so the same object runs inside the controller process, in the
offline runner and in tests. Three separate places do the work, as in opendbc:
``carstate`` decodes CAN into state, ``strategy.decide`` decides, ``carcontroller``
builds the messages.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from dbc.codec import Codec, DecodeError
from dbc.tracker import RxMonitor

from .calibration import Calibration
from .carcontroller import (
    FAULT_COUNTER_ERRORS,
    FAULT_CRC_ERRORS,
    FAULT_PLANT_STALE,
    CarController,
)
from .carstate import STATE_MESSAGES, CarState
from .strategy import Memory, decide

BENCH_START = 1
BENCH_SHUTDOWN = 2


class DbcMismatchError(RuntimeError):
    """The bench announced a DBC other than the one this controller was started with."""


@dataclass
class NodeStats:
    steps: int = 0
    overruns: int = 0
    rx_errors: Counter[str] = field(default_factory=Counter)
    stale_steps: int = 0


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
    ) -> None:
        if strategy not in ("rb", "ecms"):
            raise ValueError(f"unknown strategy {strategy!r}; expected 'rb' or 'ecms'")
        self.strategy = strategy
        self.calibration = calibration
        self._codec = codec
        self._dbc_hash = dbc_hash
        self._deadline_ns = int(deadline_s * 1e9)
        self._clock_ns = clock_ns
        self._state = CarState()
        self.rx = RxMonitor(codec, STATE_MESSAGES)
        self._cc = CarController(codec)
        self._memory = Memory.initial() if hasattr(Memory, "initial") else Memory()
        self.stats = NodeStats()
        self.shutdown_requested = False

    def hello(self) -> can.Message:
        return self._cc.hello(self.strategy, self._dbc_hash, self.calibration.hash)

    def on_message(self, msg: can.Message, now_s: float) -> list[can.Message]:
        """Handle one received frame; return the frames to send in answer (maybe none)."""
        t0 = self._clock_ns()
        name = self._codec.name_of(msg.arbitration_id) if not msg.is_extended_id else None
        if name == "BENCH_CONTROL":
            try:
                bench = self._codec.decode(msg)
            except DecodeError as exc:
                self.stats.rx_errors[type(exc).__name__] += 1
                return []
            return self._on_bench_control(bench.signals)
        if name is None or not name.startswith("PLANT_"):
            return []  # our own frames echoed back, or traffic that is not ours
        decoded = self.rx.feed(msg, now_s)  # drops bad CRC / repeated / out-of-range frames
        if decoded is None:
            return []
        step_state = self._state.update(decoded)
        if step_state is None:
            return []
        if step_state.stale:
            self.stats.stale_steps += 1
        decision, self._memory = decide(
            step_state.inputs, self._memory, self.calibration, self.strategy
        )
        command = self._cc.command(step_state.inputs.step, decision)
        exec_ns = self._clock_ns() - t0
        self.stats.steps += 1
        if exec_ns > self._deadline_ns:
            self.stats.overruns += 1
        flags = self._fault_flags(step_state.stale)
        diag = self._cc.diag(
            step_state.inputs.step, self.strategy, exec_ns // 1000, self.stats.overruns, flags
        )
        return [command, diag]

    def _fault_flags(self, stale: tuple[str, ...]) -> int:
        trackers = self.rx.trackers.values()
        crc = sum(t.crc_errors for t in trackers)
        seq = sum(t.repeated + t.wrong_sequence + t.lost for t in trackers)
        return (
            (FAULT_PLANT_STALE if stale else 0)
            | (FAULT_CRC_ERRORS if crc else 0)
            | (FAULT_COUNTER_ERRORS if seq else 0)
        )

    def _on_bench_control(self, signals: dict[str, float]) -> list[can.Message]:
        command = int(signals["BenchCommand"])
        if command == BENCH_SHUTDOWN:
            self.shutdown_requested = True
            return []
        if command == BENCH_START:
            bench_hash = int(signals["BenchDbcHash"])
            if bench_hash != self._dbc_hash:
                raise DbcMismatchError(
                    f"bench DBC hash {bench_hash:08x} != controller DBC hash {self._dbc_hash:08x}: "
                    "both sides must load the same DBC file"
                )
            return [self.hello()]
        return []
