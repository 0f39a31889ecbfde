"""Offline run cost per step beside FASTSim's, on this machine and in this one run.

    python benchmarks/bench_offline.py [--reps 3] [--strategy rb] [--cores c,python]
                                       [--no-reference] [--cli]

For each controller core it runs FTP-75 offline (18 740 steps of 0.1 s, every frame
DBC-encoded, E2E-checked and logged to can.log/can.blf, the time series streamed), as
``hil-run cycle ftp75 --bus offline --no-balance`` does, and reads ``wall_s`` (the run's
wall time: connect, every step, tear-down; not the imports, the CSV/MF4 write or the
report). The reference path (``session.FAST_PATH = False``) and the fast path alternate,
so both see the same machine load; medians of ``--reps``. ``--cli`` also times the whole
command (imports, files, report) as a subprocess.

FASTSim (``pip install '.[bench]'``; optional: a clear skip line without it) simulates
its 2016 Toyota Prius on UDDS and HWFET (its own cycles, 1 s steps): median wall per
cycle and per step. FASTSim steps a pure simulation; ours carries the CAN frames too.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _machine import cpu_model

from hil_runner.calibrate import build_calibration
from hil_runner.loop import session
from hil_runner.loop.session import RunSpec, run_cycle
from plant.config import PlantConfig


def machine() -> str:
    cpu = cpu_model()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (f"{platform.node()}, {os.cpu_count()} CPUs ({cpu}), Python "
            f"{platform.python_version()}, load {load:.2f} at start")


def ours(core: str, strategy: str, reps: int, reference: bool) -> dict[str, list[float]]:
    """wall_s of each run, by path ("fast", "reference")."""
    cfg = PlantConfig.default()
    cal = build_calibration(cfg)
    base = Path(tempfile.mkdtemp(prefix="bench-offline-"))
    cal_path = base / "calibration.toml"
    cal.save(cal_path)
    paths = ["reference", "fast"] if reference else ["fast"]
    walls: dict[str, list[float]] = {k: [] for p in paths for k in (p, p + " cpu")}
    steps = 0
    try:
        for i in range(reps):
            for p in paths:
                session.FAST_PATH = p == "fast"
                c0 = time.process_time()
                res = run_cycle(RunSpec(cycle="ftp75", strategy=strategy, core=core), None,
                                plant_config=cfg, calibration=cal, calibration_path=cal_path,
                                out_dir=base / f"{p}-{i}")
                if not res.complete:
                    raise SystemExit(f"bench_offline: {core} {p} run failed: {res.error}")
                walls[p].append(float(res.summary["wall_s"]))
                # CPU time of the whole run_cycle (files included): less moved by other load
                walls[p + " cpu"].append(time.process_time() - c0)
                steps = int(res.summary["steps_run"])
    finally:
        session.FAST_PATH = True
    walls["steps"] = [float(steps)]
    return walls


def cli_wall(core: str, strategy: str) -> float:
    out = Path(tempfile.mkdtemp(prefix="bench-offline-cli-")) / "run"
    exe = Path(sys.executable).with_name("hil-run")
    t0 = time.perf_counter()
    subprocess.run([str(exe), "cycle", "ftp75", "--strategy", strategy, "--bus", "offline",
                    "--no-balance", "--quiet", "--core", core, "--out", str(out)],
                   check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def fastsim_runs(reps: int) -> list[tuple[str, int, float]] | str:
    """(cycle, steps, median s) per FASTSim cycle, or why it was skipped."""
    try:
        import fastsim  # type: ignore[import-not-found]
    except ImportError:
        return "FASTSim not installed (pip install '.[bench]')"
    veh = fastsim.Vehicle.from_resource("2016_TOYOTA_Prius_Two.yaml")
    out = []
    for name in ("udds.csv", "hwfet.csv"):
        cyc = fastsim.Cycle.from_resource(name)
        steps = len(cyc.to_dict()["time_seconds"])
        walls = []
        for _ in range(reps):
            sd = fastsim.SimDrive(veh, cyc)
            t0 = time.perf_counter()
            sd.run()
            walls.append(time.perf_counter() - t0)
        out.append((name.removesuffix(".csv").upper(), steps, statistics.median(walls)))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--strategy", default="rb", choices=("rb", "ecms"))
    ap.add_argument("--cores", default="c,python")
    ap.add_argument("--no-reference", action="store_true", help="fast path only")
    ap.add_argument("--cli", action="store_true", help="also time the whole hil-run command")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    args = ap.parse_args()
    print(f"machine: {machine()}; {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    fs = fastsim_runs(args.reps)
    fs_us = None
    if isinstance(fs, str):
        print(f"FASTSim: skipped: {fs}")
    else:
        for cyc, steps, wall in fs:
            print(f"FASTSim 2016 Prius {cyc:5s}: {steps} steps {wall * 1000:7.1f} ms "
                  f"= {wall / steps * 1e6:6.1f} us/step")
        fs_us = sum(w for _, _, w in fs) / sum(n for _, n, _ in fs) * 1e6
        print(f"FASTSim UDDS+HWFET: {fs_us:.1f} us/step")
    report: dict[str, object] = {"machine": machine(), "fastsim_us_per_step": fs_us}
    for core in args.cores.split(","):
        walls = ours(core, args.strategy, args.reps, not args.no_reference)
        steps = walls.pop("steps")[0]
        med = {p: statistics.median(w) for p, w in walls.items()}
        for p, w in walls.items():
            us = med[p] / steps * 1e6
            vs = f", {us / fs_us:4.1f} x FASTSim" if fs_us else ""
            what = "CPU s  " if p.endswith("cpu") else "wall_s "
            print(f"ours FTP-75 {args.strategy} {core:6s} {p:13s}: {what}median {med[p]:6.3f} s "
                  f"({' / '.join(f'{x:.3f}' for x in w)}) = {us:6.1f} us/step{vs}")
        if "reference" in med:
            print(f"ours FTP-75 {args.strategy} {core:6s} fast / reference: wall "
                  f"{med['fast'] / med['reference']:.2f}, CPU "
                  f"{med['fast cpu'] / med['reference cpu']:.2f}")
        entry: dict[str, object] = {"steps": steps, "wall_s": walls, "median_s": med}
        if args.cli:
            entry["cli_s"] = cli_wall(core, args.strategy)
            print(f"ours FTP-75 {args.strategy} {core:6s} whole hil-run command: "
                  f"{entry['cli_s']:.2f} s")
        report[core] = entry
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
