"""One run: a cycle, a strategy, a bus. The plant steps in lock-step with the controller.

Per step k: the plant's state frames of step k go out, the controller's command
for step k comes back (the step index ties them), the plant applies it and
advances. With ``realtime`` the steps are paced at the control period on the wall
clock against absolute deadlines, and a command that misses its deadline is
replaced by the last valid one.
"""

from __future__ import annotations

import contextlib
import gc
import sys
import tempfile
import time
import traceback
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
from plant.node import COMMAND_HOLD_STEPS, CommandReceiver, PlantNode

from ..errors import ControllerTimeoutError, RunnerError
from ..results.atomic import json_safe, write_csv_atomic, write_json_atomic, write_text_atomic
from ..results.metrics import run_figures, timing_figures
from .buses import BusEndpoint, open_bus
from .canlog import CanLog
from .controller_proc import ControllerProcess
from .faults import FaultInjector, FaultPlan, FaultSpecError
from .transport import BusTransport, OfflineTransport, Transport

STRATEGY_SAFE = 3  #: CTRL_DIAG StrategyId of the controller's safe fallback


@dataclass(frozen=True)
class RunSpec:
    cycle: str
    strategy: str
    control_period_s: float = 0.1
    deadline_ms: float = 10.0
    #: lock-step and realtime: how long the plant waits for each step's command
    #: (default: the deadline; a miss = the last valid command is held)
    response_timeout_ms: float | None = None
    realtime: bool = False
    duration_s: float | None = None
    soc_init: float | None = None
    #: fault injection: SIGKILL the controller process when this step is reached
    #: (kept for callers; the same as ``faults=("kill@N",)``)
    kill_controller_at_step: int | None = None
    #: ``--fault`` specs (hil_runner/loop/faults.py grammar) and the seed of their RNG
    faults: tuple[str, ...] = ()
    seed: int = 0


class ControllerLostError(ControllerTimeoutError):
    """No valid command for longer than the plant may hold one: the plant is in its safe state."""


class RunInterrupted(KeyboardInterrupt):
    """SIGTERM (or another signal) asked the runner to stop; handled like Ctrl-C."""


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


def fault_plan(spec: RunSpec, *, bus_run: bool | None = None) -> FaultPlan:
    """The spec's faults, parsed and checked (``FaultSpecError``: one line)."""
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
    return plan


def _response_timeout_s(spec: RunSpec) -> float:
    ms = spec.response_timeout_ms if spec.response_timeout_ms is not None else spec.deadline_ms
    return ms / 1000.0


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
    plan = fault_plan(spec, bus_run=endpoint is not None)
    cycle = load_cycle(spec.cycle, dt_s=spec.control_period_s)
    if spec.duration_s is not None:
        cycle = cycle.truncated(spec.duration_s)
    cfg = plant_config if spec.soc_init is None else plant_config.with_soc_init(spec.soc_init)
    plant = Plant(cfg, cycle)
    db = load_database()
    the_hash = dbc_hash()
    codec_plant = Codec(db)
    node = PlantNode(codec_plant)
    dt = spec.control_period_s
    injector = FaultInjector(plan, codec_plant, dt)
    receiver = CommandReceiver(codec_plant, dt)
    log = CanLog(out_dir)
    n_steps = plant.n_steps
    exec_us = np.full(n_steps, np.nan)
    rtt_ms = np.full(n_steps, np.nan)
    strategy_id = np.zeros(n_steps, dtype=np.int8)
    held = np.zeros(n_steps, dtype=bool)
    proc: ControllerProcess | None = None
    cnode: ControllerNode | None = None
    bus = None
    transport: Transport | None = None
    error: str | None = None
    bus_label = "offline"
    timeout_s = _response_timeout_s(spec)
    ev: dict[str, Any] = {
        "late_commands": 0,
        "safe_state_entries": 0,
        "safe_state_step": None,
        "max_consecutive_held": 0,
        "process": [],
    }
    t_kill: float | None = None
    resume_at: float | None = None
    t_wall0 = time.perf_counter()
    k = 0
    switch_interval = sys.getswitchinterval()
    try:
        if endpoint is None:
            cnode = ControllerNode(
                calibration,
                spec.strategy,
                Codec(db),
                dbc_hash=the_hash,
                deadline_s=spec.deadline_ms / 1000.0,
            )
            transport = OfflineTransport(
                cnode, codec_plant, log, dt,
                injector=injector, receiver=receiver, response_timeout_s=timeout_s,
            )
        else:
            bus_label = endpoint.label
            bus = open_bus(endpoint.spec)
            proc = ControllerProcess(
                strategy=spec.strategy,
                calibration=calibration_path,
                spec=endpoint.spec,
                log_path=(out_dir or Path(tempfile.mkdtemp(prefix="hil-run-"))) / "controller.log",
                deadline_ms=spec.deadline_ms,
            )
            proc.handshake(bus, codec_plant, the_hash, calibration.hash)
            transport = BusTransport(
                bus,
                codec_plant,
                log,
                bus_label,
                response_timeout_s=timeout_s,
                dt_s=dt,
                injector=injector,
                receiver=receiver,
                alive=proc.exit_reason,
            )
        last_cmd = Plant.safe_command()  # before the first valid command the plant is safe
        misses = 0
        t_next = time.perf_counter()
        # No cyclic-GC pauses inside the timed loop: a full collection over the run's
        # records takes tens of ms, longer than the deadline. Re-enabled in finally.
        gc.freeze()
        gc.disable()
        # The loopback hub's threads share this process's GIL with the plant: hand it
        # over within 0.5 ms instead of Python's default 5 ms, or a frame can wait a
        # whole switch interval per hop.
        sys.setswitchinterval(0.0005)
        while not plant.done:
            if spec.realtime:
                t_next += dt
            if proc is not None:
                for pf in plan.process_fault_at(k):
                    t_pf = time.perf_counter()
                    if pf.kind == "kill":
                        t_kill = t_pf
                        proc.kill()
                    else:
                        proc.freeze()
                        t_kill = t_pf
                        if pf.duration_ms is not None:
                            resume_at = t_pf + pf.duration_ms / 1000.0
                    ev["process"].append({"kind": pf.kind, "step": k})
                if resume_at is not None and time.perf_counter() >= resume_at:
                    proc.resume()
                    resume_at, t_kill = None, None
                    ev["process"][-1]["resumed_at_step"] = k
            demand, measured = plant.demand(), plant.measured()
            frames = node.state_frames(demand, measured)
            reply = transport.exchange(k, frames)
            cmd = reply.command
            if (
                cmd is not None
                and spec.realtime
                and reply.rtt_ms is not None
                and reply.rtt_ms > spec.deadline_ms
            ):
                cmd = None  # too late: the plant already acted on the last valid command
                ev["late_commands"] += 1
            if cmd is None:
                misses += 1
                dead = proc is not None and proc.proc.poll() is not None
                if dead or misses > COMMAND_HOLD_STEPS:
                    t_det = time.perf_counter()
                    ev["safe_state_entries"] += 1
                    ev["safe_state_step"] = k
                    if t_kill is not None:
                        ev["detect_ms"] = round((t_det - t_kill) * 1000.0, 3)
                        ev["detect_deadlines"] = round(
                            (t_det - t_kill) * 1000.0 / spec.deadline_ms, 2
                        )
                    raise ControllerLostError(
                        _lost_line(k, misses, timeout_s, bus_label, proc, receiver, dt, dead)
                    )
                held[k] = True
                command = last_cmd
            else:
                misses = 0
                command = PlantNode.command_from(cmd).command
                last_cmd = command
            ev["max_consecutive_held"] = max(ev["max_consecutive_held"], misses)
            plant.step(command)
            if reply.diag is not None:
                exec_us[k] = float(reply.diag.signals["ExecTime"])
                strategy_id[k] = int(reply.diag.signals["StrategyId"])
            if reply.rtt_ms is not None:
                rtt_ms[k] = reply.rtt_ms
            k += 1
            if progress is not None and (k % 200 == 0 or plant.done):
                progress(k, n_steps, time.perf_counter() - t_wall0)
            if spec.realtime:
                delay = t_next - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
    except (RunnerError, OSError, ValueError) as exc:
        error = f"{type(exc).__name__}: {exc}"
        if not isinstance(exc, RunnerError):
            _save_traceback(out_dir)
    except KeyboardInterrupt as exc:
        error = f"interrupted ({exc})" if isinstance(exc, RunInterrupted) else (
            "interrupted (Ctrl-C)"
        )
    except Exception as exc:  # a bug: keep the files, say so in one line, log the traceback
        error = f"internal error: {type(exc).__name__}: {exc}".splitlines()[0]
        tb = _save_traceback(out_dir)
        stderr_line(f"hil-run: internal error at step {k}; traceback in {tb or 'stderr'}")
        if tb is None:
            traceback.print_exc()
    finally:
        gc.enable()
        gc.unfreeze()
        sys.setswitchinterval(switch_interval)
        with contextlib.suppress(Exception):
            if proc is not None:
                proc.shutdown(bus, codec_plant, the_hash)
        with contextlib.suppress(Exception):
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
    use_rtt = endpoint is not None or plan.has_delay
    deadline_miss = (
        (rtt_ms[:n] > spec.deadline_ms) if use_rtt else (exec_us[:n] / 1000.0 > spec.deadline_ms)
    ) | held[:n]
    ts["deadline_miss"] = deadline_miss
    summary = build_run_summary(spec, bus_label, ts, plant, cfg, calibration, wall_s, error)
    controller_counts = cnode.report() if cnode is not None else (
        proc.counters() if proc is not None else None
    )
    summary["faults"] = json_safe(
        fault_summary(plan, injector, receiver, controller_counts, ts, ev)
    )
    if proc is not None:
        summary["controller_peak_rss_mb"] = proc.last_peak_rss_mb
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        write_csv_atomic(out_dir / "timeseries.csv", ts)
        write_json_atomic(out_dir / "run.json", summary)
    return RunResult(spec, bus_label, summary, ts, out_dir, complete=error is None, error=error)


def _lost_line(
    k: int,
    misses: int,
    timeout_s: float,
    label: str,
    proc: ControllerProcess | None,
    receiver: CommandReceiver,
    dt: float,
    dead: bool,
) -> str:
    why = proc.exit_reason() if proc is not None else None
    first = k - misses + 1
    wait = f"{timeout_s * 1000:.0f} ms"
    if dead:
        head = f"controller lost at step {k}: no valid CTRL_COMMAND within {wait} on {label}"
    else:
        head = (
            f"no valid CTRL_COMMAND for {misses} steps (steps {first}..{k}, {wait} wait each) "
            f"on {label}, held the last command {misses - 1} steps"
        )
    stale = receiver.rx.faults(k * dt)
    parts = [head, *(f"[{why}]" for _ in (0,) if why), *stale[:1]]
    return "; ".join(parts) + "; plant in safe state (engine off, zero torque, friction brakes)"


def _save_traceback(out_dir: Path | None) -> Path | None:
    if out_dir is None:
        return None
    try:
        path = out_dir / "traceback.txt"
        write_text_atomic(path, traceback.format_exc())
        return path
    except OSError:
        return None


DETECTED_KEYS = (
    "crc_errors", "repeated", "wrong_sequence", "lost", "format_errors", "range_errors",
    "timeouts", "wrong_step",
)


def _nonzero(counters: dict[str, dict[str, int]] | None) -> dict[str, dict[str, int]]:
    out: dict[str, dict[str, int]] = {}
    for msg, c in (counters or {}).items():
        if msg == "_bus":
            kept = {k: int(v) for k, v in c.items() if v}
        else:
            kept = {k: int(c[k]) for k in DETECTED_KEYS if c.get(k)}
        if kept:
            out[msg] = kept
    return out


def fault_summary(
    plan: FaultPlan,
    injector: FaultInjector,
    receiver: CommandReceiver,
    controller: dict[str, Any] | None,
    ts: pd.DataFrame,
    ev: dict[str, Any],
) -> dict[str, Any]:
    """The run summary's ``faults`` section: injected, detected (both sides), reactions."""
    n = len(ts)
    sid = ts["strategy_id"].to_numpy() if n else np.zeros(0)
    ctrl_rx = controller.get("rx") if controller else None
    out: dict[str, Any] = {
        "specs": list(plan.specs),
        "seed": plan.seed,
        "injected": injector.stats.as_dict(),
        "detected": {
            "plant": _nonzero(receiver.counters()),
            "controller": _nonzero(ctrl_rx) if controller else None,
        },
        "commands_held": int(ts["command_held"].sum()) if n else 0,
        "max_consecutive_held": ev["max_consecutive_held"],
        "late_commands": ev["late_commands"],
        "safe_state_entries": ev["safe_state_entries"],
        "safe_state_step": ev["safe_state_step"],
        "controller_fallback_steps": int((sid == STRATEGY_SAFE).sum()),
        "controller": (
            {k: v for k, v in controller.items() if k != "rx"} if controller else None
        ),
        "process_faults": ev["process"],
        "rx_counters": {"plant": receiver.counters(), "controller": ctrl_rx},
    }
    for key in ("detect_ms", "detect_deadlines"):
        if key in ev:
            out[key] = ev[key]
    return out


def faults_line(faults: dict[str, Any]) -> str:
    """The printed one-line account of a run's faults ('' when nothing happened)."""
    inj = ", ".join(f"{k} {v['total']}" for k, v in faults.get("injected", {}).items())

    def side(d: dict[str, dict[str, int]] | None) -> str:
        if d is None:
            return "n/a"
        tot: dict[str, int] = {}
        for msg, c in d.items():
            if msg == "_bus":
                continue
            for k, v in c.items():
                tot[k] = tot.get(k, 0) + v
        return " ".join(f"{k} {v}" for k, v in tot.items()) or "none"

    det = faults.get("detected", {})
    text = (
        f"faults: injected {inj or 'none'}; detected plant {side(det.get('plant'))}, "
        f"controller {side(det.get('controller'))}; held {faults.get('commands_held', 0)}, "
        f"controller fallback {faults.get('controller_fallback_steps', 0)}, "
        f"safe state {faults.get('safe_state_entries', 0)}"
    )
    if "detect_ms" in faults:
        text += f", detected {faults['detect_ms']:.1f} ms after kill/freeze"
    quiet = (
        not faults.get("specs")
        and not faults.get("commands_held")
        and side(det.get("plant")) in ("none", "n/a")
        and side(det.get("controller")) in ("none", "n/a")
    )
    return "" if quiet else text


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
    audit = plant.audit()
    # NEC is the stored (chemical) energy change, as SAE J1711's Ah x nominal voltage: the
    # terminal energy would also count the battery's resistive loss as "charge".
    nec_j = float(audit.battery_chemical_change_j)
    figs = (
        run_figures(ts, spec.control_period_s, soc_start=cfg.soc_init, nec_j=nec_j).as_dict()
        if len(ts)
        else {}
    )
    rtt = ts["rtt_ms"].to_numpy()
    rtt = rtt[~np.isnan(rtt)]
    exec_us = ts["exec_us"].to_numpy()
    exec_us = exec_us[~np.isnan(exec_us)]
    timing = timing_figures(exec_us, rtt if rtt.size else None, spec.deadline_ms, bus_label)
    timing["control_period_ms"] = spec.control_period_s * 1000.0
    timing["mode"] = "realtime" if spec.realtime else "lock-step"
    timing["commands_held"] = int(ts["command_held"].sum()) if len(ts) else 0
    # A step whose command came too late or not at all missed its deadline too.
    timing["misses"] = int(ts["deadline_miss"].sum()) if len(ts) else 0
    out: dict[str, Any] = {
        "strategy": spec.strategy,
        "cycle": spec.cycle,
        "bus": bus_label,
        "complete": error is None,
        "error": error,
        "reason": error or "done",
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
    return json_safe(out)




def stderr_line(text: str) -> None:
    print(text, file=sys.stderr)
