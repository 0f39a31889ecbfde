"""The node's XCP endpoint: CAN frames in and out of the slave, and the step's internals.

The node hands over each XCP command frame between steps (:meth:`XcpEndpoint.on_frame`),
asks for the calibration at each step boundary (:meth:`commit`), notes the step
(:meth:`record`, references only), and the process loop calls :meth:`poll` once the step's
command and diagnostics are on the bus: only then are the internals computed and the DAQ
DTOs built, so XCP adds nothing to a step's command latency or ExecTime.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import can
import numpy as np

from ..calibration import Calibration
from ..ecms import aecms_factor, ecms_factors, ecms_point
from ..ecms_free import factor as free_factor
from ..interface import Decision, Inputs, Memory
from ..powerflow import battery_state
from .slave import XcpSlave

#: the DBC's messages for XCP (master -> slave, slave -> master)
CMD_MESSAGE, RES_MESSAGE = "XCP_CMD", "XCP_RES"


@dataclass(frozen=True)
class _Step:
    inputs: Inputs
    decision: Decision
    memory: Memory
    calibration: Calibration
    strategy: str
    exec_us: int


def internals(s: _Step) -> dict[str, Any]:
    """The measurement area's values for one step (inputs, decision, strategy internals)."""
    d, i, cal = s.decision, s.inputs, s.calibration
    out: dict[str, Any] = {
        "step": i.step & 0xFFFFFFFF, "chosen.engine_on": int(d.engine_on), "chosen.mode": d.mode,
        "chosen.engine_speed_rpm": d.engine_speed_rpm,
        "chosen.engine_torque_nm": d.engine_torque_nm, "chosen.fallback": int(d.fallback),
        "node.exec_time_us": min(s.exec_us, 0xFFFFFFFF),
        "node.calibration_crc": cal.hash,
        "strategy.aecms_integral": s.memory.soc_error_integral,
        "strategy.s_dis": 0.0, "strategy.s_chg": 0.0, "strategy.cost_gps": 0.0,
        "strategy.candidates_evaluated": 0, "strategy.candidates_feasible": 0,
    }
    for k, v in vars(i).items():
        if k != "step":
            out[f"in.{k}"] = int(v) if isinstance(v, bool | int) else float(v)
    if s.strategy in ("ecms", "aecms", "ecms-free") and i.finite():
        integral = s.memory.soc_error_integral  # this step's (the memory is the next one)
        if s.strategy == "aecms":
            factors = (aecms_factor(cal, i.soc, integral),) * 2
        elif s.strategy == "ecms-free":
            factors = (free_factor(cal, i.soc, integral),) * 2
        else:
            factors = ecms_factors(cal, i.soc)
        out["strategy.s_dis"], out["strategy.s_chg"] = factors
        if d.engine_on and d.mode in (1, 2) and not d.reason.startswith("safe"):
            # the candidate search of this step again, after the command went out: its
            # cost and counts are not part of the Decision the strategy returns (a fixed
            # gear's point comes from gears.py, not from this search: none then)
            r = ecms_point(cal, battery_state(cal, i.soc), i, d.mode, "+steer" in d.reason,
                           factors)
            out["strategy.cost_gps"] = r.cost_gps if np.isfinite(r.cost_gps) else 0.0
            out["strategy.candidates_evaluated"] = r.n_evaluated
            out["strategy.candidates_feasible"] = r.n_feasible
    return out


class XcpEndpoint:
    """One slave on two CAN ids (11-bit, from the DBC)."""

    def __init__(self, calibration: Calibration, cmd_id: int, res_id: int,
                 ident: str = "AHS2 python controller") -> None:
        self.slave = XcpSlave(calibration, ident)
        self.cmd_id, self.res_id = cmd_id, res_id
        self._step: _Step | None = None
        self.poll_ns_total = 0
        self.polls = 0

    def handles(self, msg: can.Message) -> bool:
        return not msg.is_extended_id and msg.arbitration_id == self.cmd_id

    def _frame(self, data: bytes) -> can.Message:
        return can.Message(arbitration_id=self.res_id, is_extended_id=False, data=data)

    def on_frame(self, msg: can.Message) -> list[can.Message]:
        res = self.slave.on_command(bytes(msg.data))
        return [] if res is None else [self._frame(res)]

    def commit(self, step: int) -> Calibration:
        return self.slave.commit(step)

    def record(self, inputs: Inputs, decision: Decision, memory: Memory,
               calibration: Calibration, strategy: str, exec_us: int) -> None:
        self._step = _Step(inputs, decision, memory, calibration, strategy, exec_us)

    def poll(self) -> list[can.Message]:
        """The step event's work, once per step: internals into memory, DAQ DTOs out."""
        s, self._step = self._step, None
        if s is None or not self.slave.connected:
            return []
        t0 = time.perf_counter_ns()
        out = [self._frame(d.ljust(8, b"\0")) for d in self.slave.sample(internals(s))]
        self.poll_ns_total += time.perf_counter_ns() - t0
        self.polls += 1
        return out

    def report(self) -> dict[str, Any]:
        sl = self.slave
        return {
            "calibration_changes": list(sl.changes),
            "commands": sl.commands, "daq_steps": sl.steps_sampled, "dtos": sl.dtos_sent,
            "poll_us_mean": round(self.poll_ns_total / self.polls / 1000, 1)
            if self.polls else None,
            "calibration_hash": f"{sl.active.hash:08x}",
        }
