"""``hil-run dp CYCLE``: the dynamic-programming optimum of one cycle (docs/optimum.md)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from plant.config import PlantConfig

from ..optimum.dp import DpGrid, run_dp


def add_dp_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``dp`` to ``hil-run``'s subparsers (``args.command == "dp"`` -> :func:`dp_main`)."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "dp", help="dynamic-programming optimum (charge-sustaining) on one cycle"
    )
    p.add_argument("cycle", help="ftp75 | udds | hwfet | path to a cycle CSV")
    p.add_argument("--out", type=Path, required=True, help="folder; the run goes to OUT/<cycle>_dp")
    p.add_argument("--duration-s", type=float, default=None, help="only the first N seconds")
    p.add_argument("--soc-init", type=float, default=None, help="initial (= final) SOC")
    p.add_argument("--plant-config", type=Path, default=None, help="plant TOML")
    d = DpGrid()
    p.add_argument("--soc-points", type=int, default=d.soc_points)
    p.add_argument("--speed-points", type=int, default=d.speed_points)
    p.add_argument("--torque-points", type=int, default=d.torque_points)
    p.add_argument("--speed-max-rpm", type=float, default=d.speed_max_rpm)
    p.add_argument("--stage-s", type=float, default=d.stage_s)
    p.set_defaults(func=dp_main)
    return p


def dp_main(args: argparse.Namespace) -> int:
    cfg = PlantConfig.from_toml(args.plant_config) if args.plant_config else PlantConfig.default()
    if args.soc_init is not None:
        cfg = cfg.with_soc_init(args.soc_init)
    grid = DpGrid(
        soc_points=args.soc_points,
        speed_points=args.speed_points,
        torque_points=args.torque_points,
        speed_max_rpm=args.speed_max_rpm,
        stage_s=args.stage_s,
    )
    s = run_dp(args.cycle, cfg, grid, duration_s=args.duration_s, out_dir=args.out)
    dp = s["dp"]
    print(
        f"dp {args.cycle}: {s['mpg']:.2f} mpg, "
        f"SOC {s['soc_start']:.4f} -> {s['soc_end']:.4f}, NEC {s['nec_share'] * 100:+.3f} %, "
        f"trace misses {s['trace_misses']}, solve {dp['solve_s']:.1f} s, "
        f"grid {grid.soc_points} SOC x {grid.decisions} decisions x {dp['stages']} stages"
    )
    print(f"wrote {s['out_dir']}")
    viol = {k: v for k, v in dp["limit_violations"].items() if v}
    if viol:
        print("limit problems: " + json.dumps(viol))
        return 1
    return 0
