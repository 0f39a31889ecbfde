"""``Plant.step`` alone, per step, on the commands of real offline runs; a digest of its results.

    python benchmarks/bench_plant.py [--reps 5] [--core c] [--commands FILE]

First each case runs once offline (``hil-run cycle --bus offline --no-balance`` as
run_cycle does it), recording the command of every step; ``--commands FILE`` keeps them
(pickle) so another tree replays the very same commands:
``PYTHONPATH=<other tree> python benchmarks/bench_plant.py --commands FILE``. Then each case is
replayed on a fresh plant ``--reps`` times, ``demand()``, ``measured()`` and ``step()`` per step
as the session calls them, ``step()`` timed alone (GC off), on the wall clock and on this
thread's CPU clock (what other processes take of the CPU does not count; steadier on a
shared machine). The digest (sha256 over every step
record, demand, measurement and the audit, floats bit for bit) must be the same for two trees
whose plants give the same results.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import hashlib
import os
import pickle
import statistics
import struct
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from hil_runner.calibrate import build_calibration
from hil_runner.loop.session import RunSpec, run_cycle
from plant import model
from plant.config import PlantConfig
from plant.cycles import load_cycle

#: (cycle, strategy, fixed gears on)
CASES = (("ftp75", "rb", False), ("ftp75", "ecms", False), ("us06", "ecms", False),
         ("us06", "rb", True))


def _config(gears: bool) -> PlantConfig:
    cfg = PlantConfig.default()
    if not gears:
        return cfg
    return dataclasses.replace(
        cfg, transmission=dataclasses.replace(cfg.transmission, fixed_gears=True))


def record(core: str) -> dict[tuple[str, str, bool], list[tuple[Any, ...]]]:
    """Every step's command of one offline run per case (fixed gears: the Python core, whose
    calibration the C core was not built for)."""
    seen: list[model.Command] = []
    step = model.Plant.step

    def recording(self: model.Plant, command: model.Command) -> model.StepRecord:
        seen.append(command)
        return step(self, command)

    out = {}
    base = Path(tempfile.mkdtemp(prefix="bench-plant-"))
    model.Plant.step = recording  # type: ignore[method-assign]
    try:
        for cyc, strategy, gears in CASES:
            cfg = _config(gears)
            cal = build_calibration(cfg)
            cal.save(base / "cal.toml")
            seen.clear()
            res = run_cycle(RunSpec(cycle=cyc, strategy=strategy,
                                    core="python" if gears else core), None,
                            plant_config=cfg, calibration=cal,
                            calibration_path=base / "cal.toml", out_dir=None)
            if not res.complete:
                raise SystemExit(f"bench_plant: {cyc} {strategy} run failed: {res.error}")
            out[(cyc, strategy, gears)] = [dataclasses.astuple(c) for c in seen]
    finally:
        model.Plant.step = step  # type: ignore[method-assign]
    return out


def _feed(h: Any, value: Any) -> None:
    h.update(struct.pack("<d", value) if type(value) is float else str(value).encode())
    h.update(b"|")


def _cpu_clock_cost(n: int = 20000) -> float:
    """What one thread_time() pair itself adds to a timed interval (s)."""
    cpu = time.thread_time
    spent = 0.0
    for _ in range(n):
        c0 = cpu()
        spent += cpu() - c0
    return spent / n


def replay(cfg: PlantConfig, cyc: str,
           commands: list[tuple[Any, ...]]) -> tuple[float, float, str]:
    """(wall s in step(), CPU s of this thread in step(), digest) of one replay."""
    plant = model.Plant(cfg, load_cycle(cyc, dt_s=cfg.control_period_s))
    h = hashlib.sha256()
    clock, cpu = time.perf_counter, time.thread_time
    wall = spent = 0.0
    for c in [model.Command(*c) for c in commands]:
        for v in dataclasses.astuple(plant.demand()) + dataclasses.astuple(plant.measured()):
            _feed(h, v)
        c0 = cpu()
        t0 = clock()
        rec = plant.step(c)
        wall += clock() - t0
        spent += cpu() - c0
        for v in dataclasses.astuple(rec):
            _feed(h, v)
    for v in dataclasses.astuple(plant.audit()):
        _feed(h, v)
    return wall, spent, h.hexdigest()[:16]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--core", default="c", choices=("c", "python"))
    ap.add_argument("--commands", type=Path, help="pickle of the commands (read if it exists)")
    args = ap.parse_args()
    if args.commands is not None and args.commands.exists():
        cases = pickle.loads(args.commands.read_bytes())
    else:
        cases = record(args.core)
        if args.commands is not None:
            args.commands.write_bytes(pickle.dumps(cases))
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    print(f"plant from {Path(model.__file__).parent}; {when}")
    gc.disable()
    pair = _cpu_clock_cost()
    print(f"load {os.getloadavg()[0]:.2f}; the CPU clock's own cost per step, subtracted: "
          f"{pair * 1e6:.2f} us")
    for (cyc, strategy, gears), commands in cases.items():
        cfg = _config(gears)
        runs = []
        for _ in range(args.reps):
            runs.append(replay(cfg, cyc, commands))
            gc.collect()
        digests = {d for _, _, d in runs}
        n = len(commands)
        wall = [w / n * 1e6 for w, _, _ in runs]
        cpu = [(c / n - pair) * 1e6 for _, c, _ in runs]
        print(f"{cyc:6s} {strategy:4s} gears {'on ' if gears else 'off'} {n:6d} steps: step() "
              f"wall median {statistics.median(wall):5.1f} us (min {min(wall):5.1f}), CPU median "
              f"{statistics.median(cpu):5.1f} us (min {min(cpu):5.1f}); "
              f"digest {' '.join(sorted(digests))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
