"""``hil-run replay LOG``: re-feed a log's plant frames to a controller, compare its answers."""

from __future__ import annotations

import argparse

from controller.calibration import Calibration

from ..errors import RunnerError
from ..loop.replay import replay_log


def replay_main(args: argparse.Namespace) -> int:
    if args.bus != "offline":
        raise RunnerError("replay over a bus is not supported yet; use --bus offline")
    cal_path = args.calibration or args.log.parent.parent / "calibration.toml"
    if not cal_path.exists():
        cal_path = args.log.parent / "calibration.toml"
    calibration = Calibration.load(cal_path) if cal_path.exists() else Calibration.load_default()
    res = replay_log(args.log, args.strategy, calibration)
    print(
        f"replay {args.log}: {res.commands_logged} commands logged, "
        f"{res.commands_replayed} replayed, "
        f"{res.mismatches} differ"
        + (f"; first: {res.first_mismatch}" if res.first_mismatch else "")
    )
    return 0 if res.identical else 1
