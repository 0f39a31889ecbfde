"""One run asked for (``RunSpec``) and what it gave (``RunResult``); its folder name, its faults."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from dbc.codec import Codec

from .faults import FaultPlan, FaultSpecError


@dataclass(frozen=True)
class RunSpec:
    cycle: str
    strategy: str
    control_period_s: float = 0.1
    deadline_ms: float = 10.0
    #: realtime: how long the plant waits for each step's command (default: the
    #: deadline; a miss = the last valid command is held)
    response_timeout_ms: float | None = None
    realtime: bool = False
    #: lock-step: how long the plant waits for a step's command before it counts as
    #: missing; a command is normally settled long before (it arrives, its CTRL_DIAG
    #: arrives alone = lost, or the step's demand never went out intact)
    liveness_timeout_ms: float = 2000.0
    #: --rt: plant and controller pinned to separate CPUs, SCHED_FIFO where permitted
    rt: bool = False
    duration_s: float | None = None
    soc_init: float | None = None
    #: fault injection: SIGKILL the controller process when this step is reached
    #: (kept for callers; the same as ``faults=("kill@N",)``)
    kill_controller_at_step: int | None = None
    #: ``--fault`` specs (hil_runner/loop/faults.py grammar) and the seed of their RNG
    faults: tuple[str, ...] = ()
    seed: int = 0
    #: the controller's decide(): "python" (controller/strategy.py) or "c" (the C firmware
    #: core through controller/ccore.py; same decisions, built by make -C controller/firmware)
    core: str = "python"
    #: the spawned controller serves XCP (python -m controller --xcp); the run's summary
    #: then carries its calibration changes
    xcp: bool = False
    #: ``--xcp-set STEP:NAME=VALUE``: the runner DOWNLOADs these before their step (needs xcp)
    xcp_set: tuple[str, ...] = ()


@dataclass
class RunResult:
    spec: RunSpec
    bus: str
    summary: dict[str, Any]
    timeseries: pd.DataFrame
    out_dir: Path | None
    complete: bool = True
    error: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def run_name(spec: RunSpec) -> str:
    cyc = Path(spec.cycle).stem if spec.cycle.endswith(".csv") else spec.cycle
    return f"{cyc}_{spec.strategy}"


def fault_plan(
    spec: RunSpec, *, bus_run: bool | None = None, controller_process: bool = True
) -> FaultPlan:
    """The spec's faults, parsed and checked (``FaultSpecError``: one line).

    ``controller_process`` False: the controller is external (no process to kill or freeze).
    """
    specs = list(spec.faults)
    if spec.kill_controller_at_step is not None:
        specs.append(f"kill@{spec.kill_controller_at_step}")
    plan = FaultPlan.parse(specs, spec.seed, message_names=Codec().message_names)
    if bus_run is False and plan.process_faults:
        kinds = sorted({p.kind for p in plan.process_faults})
        raise FaultSpecError(
            f"--fault {'/'.join(kinds)} needs a controller process: use a bus run "
            "(--bus loopback or vcan0), not --bus offline"
        )
    if not controller_process and plan.process_faults:
        kinds = sorted({p.kind for p in plan.process_faults})
        raise FaultSpecError(
            f"--fault {'/'.join(kinds)} needs a controller process the runner started, "
            "not --controller external"
        )
    return plan
