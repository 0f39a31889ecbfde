"""The offline plant loop with a chosen ``decide`` and an optional shadow core (tests, bench).

Per step the plant's four state frames go through the DBC codec into a
:class:`controller.node.ControllerNode` (as ``hil-run run --bus offline`` does, without fault
injection); the node's ``decide_fn`` drives the plant. With ``shadow`` the other core decides
on the very same inputs and memory at every step and every difference is listed, so the
comparison is per step and not blurred by diverging trajectories.

hil_runner is used for one thing only, the run's figures: ``hil_runner.results.metrics.run_figures``
(MPG, SOC, NEC as every run reports them).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

from controller.calibration import Calibration
from controller.node import ControllerNode, DecideFn
from controller.strategy import Decision, Inputs, Memory
from dbc import dbc_hash
from dbc.codec import Codec
from hil_runner.results.metrics import run_figures
from plant.config import PlantConfig
from plant.cycles import load_cycle
from plant.model import Plant
from plant.node import PlantNode

DECISION_FIELDS = ("engine_on", "mode", "engine_speed_rpm", "engine_torque_nm", "fallback",
                   "reason")
MEMORY_FIELDS = ("engine_on", "mode", "engine_speed_rpm", "engine_torque_nm", "engine_steps",
                 "mode_steps", "soc_latch", "soc_error_integral")


@dataclass(frozen=True)
class Difference:
    step: int
    what: str           # "decision.<field>" or "memory.<field>"
    driver: Any         # value of the core that drives the loop
    shadow: Any

    @property
    def size(self) -> float | None:
        """|driver - shadow| for numbers, None for tags."""
        if isinstance(self.driver, bool | str) or isinstance(self.shadow, bool | str):
            return None
        return abs(float(self.driver) - float(self.shadow))


@dataclass
class LoopResult:
    cycle: str
    strategy: str
    steps: int
    wall_s: float
    figures: dict[str, Any]
    compared: int = 0
    differences: list[Difference] = field(default_factory=list)
    inputs: list[tuple[Inputs, Memory]] = field(default_factory=list)

    @property
    def differing_steps(self) -> int:
        return len({d.step for d in self.differences})


def _diff(step: int, kind: str, names: tuple[str, ...], a: Any, b: Any) -> list[Difference]:
    return [Difference(step, f"{kind}.{n}", getattr(a, n), getattr(b, n))
            for n in names if getattr(a, n) != getattr(b, n)]


def run_loop(cal: Calibration, strategy: str, cycle: str, decide_fn: DecideFn, *,
             shadow: DecideFn | None = None, record_inputs: bool = False,
             duration_s: float | None = None, config: PlantConfig | None = None) -> LoopResult:
    dt = cal.control_period_s
    cfg = config or PlantConfig.default()
    cyc = load_cycle(cycle, dt_s=dt)
    if duration_s is not None:
        cyc = cyc.truncated(duration_s)
    plant = Plant(cfg, cyc)
    codec = Codec()
    pnode = PlantNode(codec)
    res = LoopResult(cycle, strategy, 0, 0.0, {})
    step = 0

    def decide(inputs: Inputs, memory: Memory, c: Calibration,
               s: str) -> tuple[Decision, Memory]:
        d, m = decide_fn(inputs, memory, c, s)
        if record_inputs:
            res.inputs.append((inputs, memory))
        if shadow is not None:
            d2, m2 = shadow(inputs, memory, c, s)
            res.compared += 1
            res.differences += _diff(step, "decision", DECISION_FIELDS, d, d2)
            res.differences += _diff(step, "memory", MEMORY_FIELDS, m, m2)
        return d, m

    node = ControllerNode(cal, strategy, Codec(), dbc_hash=dbc_hash(), decide_fn=decide)
    cmd_id = codec.frame_id("CTRL_COMMAND")
    t0 = time.perf_counter()
    while not plant.done:
        frames = pnode.state_frames(plant.demand(), plant.measured())
        out = []
        for f in frames:
            out += node.on_message(f, step * dt)
        cmd = next(m for m in out if m.arbitration_id == cmd_id)
        plant.step(PlantNode.command_from(codec.decode(cmd)).command)
        step += 1
    res.wall_s = time.perf_counter() - t0
    res.steps = step
    ts = plant.results()
    res.figures = run_figures(ts, dt, soc_start=cfg.soc_init,
                              nec_j=float(plant.audit().battery_chemical_change_j)).as_dict()
    return res
