"""One run: a cycle, a strategy, a bus. The plant steps in lock-step with the controller.

Per step k: the plant's state frames of step k go out, the controller's command
for step k comes back (the step index ties them), the plant applies it and
advances. With ``realtime`` the steps are paced at the control period on the wall
clock against absolute deadlines, and a command that misses its deadline is
replaced by the last valid one.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from controller.calibration import Calibration
from controller.node import ControllerNode
from dbc import dbc_hash, load_database
from dbc.codec import Codec
from plant.config import PlantConfig
from plant.cycles import load_cycle
from plant.model import Plant
from plant.node import PlantNode

from .atomic import write_csv_atomic, write_json_atomic
from .buses import BusEndpoint, open_bus
from .canlog import CanLog
from .controller_proc import ControllerProcess
from .errors import ControllerTimeoutError, RunnerError
from .metrics import run_figures, timing_figures
from .transport import BusTransport, OfflineTransport, Reply, Transport


@dataclass(frozen=True)
class RunSpec:
    cycle: str
    strategy: str
    control_period_s: float = 0.1
    deadline_ms: float = 10.0
    response_timeout_ms: float | None = None
    realtime: bool = False
    duration_s: float | None = None
    soc_init: float | None = None
    #: fault injection: SIGKILL the controller process when this step is reached
    kill_controller_at_step: int | None = None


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


def run_cycle(
    spec: RunSpec,
    endpoint: BusEndpoint | None,
    *,
    plant_config: PlantConfig,
    calibration: Calibration,
    calibration_path: Path,
    out_dir: Path | None,
    progress: Callable[[int, int, float], None] | None = None,
) -> RunResult:
    """Drive one cycle; always leave the results so far in ``out_dir`` (incomplete on error)."""
    cycle = load_cycle(spec.cycle, dt_s=spec.control_period_s)
    if spec.duration_s is not None:
        cycle = cycle.truncated(spec.duration_s)
    cfg = plant_config if spec.soc_init is None else plant_config.with_soc_init(spec.soc_init)
    plant = Plant(cfg, cycle)
    db = load_database()
    the_hash = dbc_hash()
    codec_plant = Codec(db)
    node = PlantNode(codec_plant)
    log = CanLog(out_dir)
    n_steps = plant.n_steps
    exec_us = np.full(n_steps, np.nan)
    rtt_ms = np.full(n_steps, np.nan)
    strategy_id = np.zeros(n_steps, dtype=np.int8)
    held = np.zeros(n_steps, dtype=bool)
    proc: ControllerProcess | None = None
    bus = None
    transport: Transport
    error: str | None = None
    bus_label = "offline"
    timeout_s = (
        spec.response_timeout_ms if spec.response_timeout_ms is not None else 5 * spec.deadline_ms
    ) / 1000.0
    t_wall0 = time.perf_counter()
    k = 0
    try:
        if endpoint is None:
            cnode = ControllerNode(
                calibration,
                spec.strategy,
                Codec(db),
                dbc_hash=the_hash,
                deadline_s=spec.deadline_ms / 1000.0,
            )
            transport = OfflineTransport(cnode, codec_plant, log, spec.control_period_s)
        else:
            bus_label = endpoint.label
            bus = open_bus(endpoint.spec)
            proc = ControllerProcess(
                strategy=spec.strategy,
                calibration=calibration_path,
                spec=endpoint.spec,
                log_path=(out_dir or Path(".")) / "controller.log",
                deadline_ms=spec.deadline_ms,
            )
            proc.handshake(bus, codec_plant, the_hash, calibration.hash)
            transport = BusTransport(
                bus,
                codec_plant,
                log,
                bus_label,
                response_timeout_s=timeout_s,
                alive=proc.exit_reason,
            )
        last: Reply | None = None
        t_next = time.perf_counter()
        while not plant.done:
            if spec.realtime:
                t_next += spec.control_period_s
            if proc is not None and k == spec.kill_controller_at_step:
                proc.kill()
            demand, measured = plant.demand(), plant.measured()
            frames = node.state_frames(demand, measured)
            try:
                reply = transport.exchange(k, frames)
            except ControllerTimeoutError:
                if not spec.realtime or last is None:
                    raise
                reply, held[k] = last, True
            if (
                spec.realtime
                and reply.rtt_ms is not None
                and reply.rtt_ms > spec.deadline_ms
                and last
            ):
                reply, held[k] = (
                    last,
                    True,
                )  # too late: the plant already acted on the last valid command
            rcv = PlantNode.command_from(reply.command)
            plant.step(rcv.command)
            if reply.diag is not None:
                exec_us[k] = float(reply.diag.signals["ExecTime"])
                strategy_id[k] = int(reply.diag.signals["StrategyId"])
            if reply.rtt_ms is not None:
                rtt_ms[k] = reply.rtt_ms
            last = reply
            k += 1
            if progress is not None and (k % 200 == 0 or plant.done):
                progress(k, n_steps, time.perf_counter() - t_wall0)
            if spec.realtime:
                delay = t_next - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
    except (RunnerError, OSError, ValueError) as exc:
        error = f"{type(exc).__name__}: {exc}"
    except KeyboardInterrupt:
        error = "interrupted (Ctrl-C)"
    finally:
        if proc is not None:
            proc.shutdown(bus, codec_plant, the_hash)
        if bus is not None:
            bus.shutdown()
        log.close()
    wall_s = time.perf_counter() - t_wall0

    ts = plant.results()
    n = len(ts)
    ts["exec_us"] = exec_us[:n]
    ts["rtt_ms"] = rtt_ms[:n]
    ts["strategy_id"] = strategy_id[:n]
    ts["command_held"] = held[:n]
    deadline_miss = (
        (rtt_ms[:n] > spec.deadline_ms)
        if endpoint is not None
        else (exec_us[:n] / 1000.0 > spec.deadline_ms)
    )
    ts["deadline_miss"] = deadline_miss
    summary = build_run_summary(spec, bus_label, ts, plant, cfg, calibration, wall_s, error)
    if proc is not None:
        summary["controller_peak_rss_mb"] = proc.last_peak_rss_mb
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        write_csv_atomic(out_dir / "timeseries.csv", ts)
        write_json_atomic(out_dir / "run.json", summary)
    return RunResult(spec, bus_label, summary, ts, out_dir, complete=error is None, error=error)


def build_run_summary(
    spec: RunSpec,
    bus_label: str,
    ts: pd.DataFrame,
    plant: Plant,
    cfg: PlantConfig,
    calibration: Calibration,
    wall_s: float,
    error: str | None,
) -> dict[str, Any]:
    figs = (
        run_figures(ts, spec.control_period_s, soc_start=cfg.soc_init).as_dict() if len(ts) else {}
    )
    rtt = ts["rtt_ms"].to_numpy()
    rtt = rtt[~np.isnan(rtt)]
    exec_us = ts["exec_us"].to_numpy()
    exec_us = exec_us[~np.isnan(exec_us)]
    timing = timing_figures(exec_us, rtt if rtt.size else None, spec.deadline_ms, bus_label)
    timing["control_period_ms"] = spec.control_period_s * 1000.0
    timing["mode"] = "realtime" if spec.realtime else "lock-step"
    timing["commands_held"] = int(ts["command_held"].sum()) if len(ts) else 0
    audit = plant.audit()
    out: dict[str, Any] = {
        "strategy": spec.strategy,
        "cycle": spec.cycle,
        "bus": bus_label,
        "complete": error is None,
        "error": error,
        **figs,
        "steps_run": int(len(ts)),
        "steps_total": int(plant.n_steps),
        "wall_s": round(wall_s, 3),
        "timing": timing,
        "audit": audit.as_dict() if hasattr(audit, "as_dict") else dict(vars(audit)),
        "calibration_hash": f"{calibration.hash:08x}",
        "dbc_hash": f"{dbc_hash():08x}",
        "component_files": cfg.component_files() if hasattr(cfg, "component_files") else {},
    }
    return _finite(out)


def _finite(obj: Any) -> Any:
    """JSON has no NaN/inf: write them as null."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if isinstance(obj, np.generic):
        return _finite(obj.item())
    return obj


def stderr_line(text: str) -> None:
    print(text, file=sys.stderr)
