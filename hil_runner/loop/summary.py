"""A run's ``run.json``: its figures, timing, audit and the account of its faults."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from controller.calibration import Calibration
from dbc import dbc_hash
from plant.config import PlantConfig
from plant.model import Plant
from plant.node import CommandReceiver

from ..results.atomic import json_safe
from ..results.metrics import run_figures, timing_figures
from .faults import FaultInjector, FaultPlan
from .spec import RunSpec

STRATEGY_SAFE = 3  #: CTRL_DIAG StrategyId of the controller's safe fallback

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
    timing["steps"] = int(len(ts))  # every step run, not only those whose diag came back
    timing["control_period_ms"] = spec.control_period_s * 1000.0
    timing["mode"] = "realtime" if spec.realtime else "lock-step"
    timing["commands_held"] = int(ts["command_held"].sum()) if len(ts) else 0
    # A step whose command came too late or not at all missed its deadline too.
    timing["misses"] = int(ts["deadline_miss"].sum()) if len(ts) else 0
    out: dict[str, Any] = {
        "strategy": spec.strategy,
        "cycle": spec.cycle,
        "bus": bus_label,
        "controller_core": spec.core,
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
