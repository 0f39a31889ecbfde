"""``hil-run replay LOG``: re-feed a run's plant frames to a controller, check it answers the same.

The log's CTRL_COMMAND frames are the reference. The plant frames (PLANT_*) are
fed, in order, to a fresh controller with the run's calibration; every command
it produces is compared signal by signal with the logged one for the same step.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import can

from controller.calibration import Calibration
from controller.node import ControllerNode
from dbc import dbc_hash, load_database
from dbc.codec import Codec, DecodeError

from ..errors import RunnerError


@dataclass(frozen=True)
class ReplayResult:
    commands_logged: int
    commands_replayed: int
    mismatches: int
    first_mismatch: str | None

    @property
    def identical(self) -> bool:
        return self.mismatches == 0 and self.commands_logged == self.commands_replayed


def replay_log(
    log_path: Path, strategy: str, calibration: Calibration, *, step_clock_s: float | None = 0.1
) -> ReplayResult:
    """``step_clock_s``: the lock-step run's control period (its controller judged freshness
    on step time); None for a ``--realtime`` log, whose frame timestamps are the clock."""
    if not log_path.exists():
        raise RunnerError(f"replay: no such log file {log_path}")
    db = load_database()
    codec = Codec(db)
    node = ControllerNode(calibration, strategy, Codec(db), dbc_hash=dbc_hash(),
                          step_clock_s=step_clock_s)
    logged: dict[int, dict[str, float]] = {}
    replayed: dict[int, dict[str, float]] = {}
    try:
        reader = can.LogReader(str(log_path))
    except Exception as exc:
        raise RunnerError(f"replay: cannot read {log_path}: {exc}") from exc
    for msg in reader:
        try:
            dec = codec.decode(msg)
        except DecodeError:
            continue
        if dec.name == "CTRL_COMMAND":
            logged.setdefault(int(dec.signals["CmdStep"]), dict(dec.signals))
        elif dec.name.startswith("PLANT_"):
            for out in node.on_message(msg, msg.timestamp):
                o = codec.decode(out)
                if o.name == "CTRL_COMMAND":
                    replayed[int(o.signals["CmdStep"])] = dict(o.signals)
    mismatches = 0
    first: str | None = None
    for step in sorted(logged):
        got = replayed.get(step)
        if got != logged[step]:
            mismatches += 1
            if first is None:
                first = f"step {step}: logged {logged[step]} replayed {got}"
    return ReplayResult(len(logged), len(replayed), mismatches, first)
