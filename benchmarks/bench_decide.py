"""Python decide() per step, in the loop's own sequence of inputs (no bus, no plant timing).

An offline run records every step's Inputs and Memory (the controller node's own calls);
then each strategy's decide() is timed again over that sequence, ``--reps`` passes, and the
per-step best of the passes is kept (the machine is shared: the best of a few passes is the
step's cost without other jobs' interference). Prints p50 / p99 / max per strategy.

    python benchmarks/bench_decide.py [--cycle ftp75] [--strategies ecms-free aecms] [--reps 3]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from controller import node as _node
from controller.strategy import decide
from hil_runner.calibrate import build_calibration
from hil_runner.loop.session import RunSpec, run_cycle
from plant.config import PlantConfig


def record(cycle: str, strategy: str, duration_s: float | None) -> list[tuple]:
    calls: list[tuple] = []
    real = _node.ControllerNode.__init__

    def init(self, *a, **kw):  # type: ignore[no-untyped-def]
        real(self, *a, **kw)
        inner = self._decide

        def rec(inputs, memory, cal, strat):  # type: ignore[no-untyped-def]
            calls.append((inputs, memory, cal, strat))
            return inner(inputs, memory, cal, strat)
        self._decide = rec
    _node.ControllerNode.__init__ = init  # type: ignore[method-assign]
    cfg = PlantConfig.default()
    cal = build_calibration(cfg)
    path = Path(tempfile.mkdtemp(prefix="ahs2-bench-")) / "cal.toml"
    cal.save(path)
    try:
        run_cycle(RunSpec(cycle, strategy, duration_s=duration_s), None, plant_config=cfg,
                  calibration=cal, calibration_path=path, out_dir=None)
    finally:
        _node.ControllerNode.__init__ = real  # type: ignore[method-assign]
    return calls


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycle", default="ftp75")
    ap.add_argument("--strategies", nargs="*", default=["ecms-free", "aecms", "ecms", "rb"])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--duration-s", type=float, default=None)
    args = ap.parse_args()
    load = os.getloadavg()[0]
    print(f"| strategy | steps | p50 us | p99 us | max us |  (cycle {args.cycle}, "
          f"best of {args.reps} per step, load {load:.1f})")
    print("|---|---|---|---|---|")
    for s in args.strategies:
        calls = record(args.cycle, s, args.duration_s)
        best = np.full(len(calls), np.inf)
        for _ in range(args.reps):
            for k, (i, m, c, st) in enumerate(calls):
                t0 = time.perf_counter_ns()
                decide(i, m, c, st)
                best[k] = min(best[k], (time.perf_counter_ns() - t0) / 1e3)
        print(f"| {s} | {len(calls)} | {np.median(best):.0f} | {np.percentile(best, 99):.0f} "
              f"| {best.max():.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
