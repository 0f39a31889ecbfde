"""``hil-run dp CYCLE``: the dynamic-programming optimum of one cycle (docs/optimum.md)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from plant.config import PlantConfig
from plant.cycles import load_cycle

from ..calibrate import build_calibration
from ..optimum.dp import DpGrid, run_dp
from ..optimum.dp_rules import RULE_SETS
from ..optimum.dp_rules_sim import run_dp_rules
from .inputs import check_duration_soc, claim_out, default_out, in_range, positive

RULES_HELP = (
    "which rules the DP must obey. 'none' (default): the free optimum, the DP chooses engine "
    "on/off, mode and engine point (-> OUT/<cycle>_dp). 'paper': engine on/off and mode follow "
    "the controller's rules as RB and ECMS do (Figure 10 with the engaged mode and the SOC "
    "latch, zero demand, minimum on/off time, EV-infeasible override; mode = natural mode of "
    "Table 2's speed), from the calibration built for this plant; the DP chooses only the "
    "engine operating point, among ECMS's candidates (--speed-points, --torque-points and "
    "--speed-max-rpm are the free DP's) (-> OUT/<cycle>_dp_rules). free - paper = what the "
    "rules cost; paper - ECMS = what the one-step optimisation costs (docs/optimum.md)"
)


def add_dp_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``dp`` to ``hil-run``'s subparsers (``args.command == "dp"`` -> :func:`dp_main`)."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "dp", help="dynamic-programming optimum (charge-sustaining) on one cycle"
    )
    p.add_argument("cycle", help="ftp75 | udds | hwfet | path to a cycle CSV")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="folder; the run goes to DIR/<cycle>_dp[_rules] (default runs/dp-<time>)")
    p.add_argument("--force", action="store_true",
                   help="move an earlier DIR/<cycle>_dp[_rules] aside (to ....old-<time>) "
                   "instead of refusing it")
    p.add_argument("--rules", choices=RULE_SETS, default="none", help=RULES_HELP)
    p.add_argument("--quiet", action="store_true", help="print errors only")
    p.add_argument("--duration-s", type=float, default=None, help="only the first N seconds")
    p.add_argument("--soc-init", type=float, default=None, help="initial (= final) SOC")
    p.add_argument("--plant-config", type=Path, default=None, help="plant TOML")
    p.add_argument("--fixed-gears", action="store_true",
                   help="the plant's fixed gears FG1-FG4 among the DP's decisions")
    d = DpGrid()
    p.add_argument("--soc-points", type=int, default=d.soc_points,
                   help=f"SOC grid points (default {d.soc_points})")
    p.add_argument("--speed-points", type=int, default=d.speed_points,
                   help=f"engine speed set-points per stage (default {d.speed_points})")
    p.add_argument("--torque-points", type=int, default=d.torque_points,
                   help=f"engine torque set-points per stage (default {d.torque_points})")
    p.add_argument("--speed-max-rpm", type=float, default=d.speed_max_rpm,
                   help=f"highest engine speed set-point (default {d.speed_max_rpm:g} rpm)")
    p.add_argument("--stage-s", type=float, default=d.stage_s,
                   help=f"DP stage length (default {d.stage_s:g} s)")
    p.set_defaults(func=dp_main)
    return p


#: the finest grids accepted: 10x the default SOC grid is ~10x the solve time and memory
#: (about 4 GB at 2001 points on FTP-75); beyond that a value is a typo
MAX_SOC_POINTS, MAX_SET_POINTS, MAX_STAGE_S = 2001, 101, 60.0


def check_dp_args(args: argparse.Namespace) -> None:
    """Every grid option before any work: one line naming the option, value and limit."""
    check_duration_soc(args)
    in_range(args.soc_points, "--soc-points", 2, MAX_SOC_POINTS)
    in_range(args.speed_points, "--speed-points", 2, MAX_SET_POINTS)
    in_range(args.torque_points, "--torque-points", 2, MAX_SET_POINTS)
    positive(args.speed_max_rpm, "--speed-max-rpm", high=20_000.0, unit="rpm")
    positive(args.stage_s, "--stage-s", high=MAX_STAGE_S, unit="s")


def dp_main(args: argparse.Namespace) -> int:
    check_dp_args(args)
    cfg = PlantConfig.from_toml(args.plant_config) if args.plant_config else PlantConfig.default()
    if args.soc_init is not None:
        cfg = cfg.with_soc_init(args.soc_init)
    if args.fixed_gears:
        cfg = dataclasses.replace(
            cfg, transmission=dataclasses.replace(cfg.transmission, fixed_gears=True))
    load_cycle(args.cycle, dt_s=cfg.control_period_s)  # a bad cycle: now, before the folder
    grid = DpGrid(
        soc_points=args.soc_points,
        speed_points=args.speed_points,
        torque_points=args.torque_points,
        speed_max_rpm=args.speed_max_rpm,
        stage_s=args.stage_s,
    )
    out = args.out or default_out("dp")
    # the run folder is claimed before the solve (minutes): an earlier run's files are
    # refused (or moved aside with --force), never overwritten after the work
    strategy = "dp_rules" if args.rules == "paper" else "dp"
    claim_out(out / f"{Path(args.cycle).stem if args.cycle.endswith('.csv') else args.cycle}"
              f"_{strategy}", "dp", force=args.force)
    if args.rules == "paper":
        cal = build_calibration(cfg)
        s = run_dp_rules(args.cycle, cfg, cal, grid, duration_s=args.duration_s, out_dir=out)
        n_dec = s["dp"]["decisions"]
    else:
        s = run_dp(args.cycle, cfg, grid, duration_s=args.duration_s, out_dir=out)
        n_dec = s["dp"]["decisions"]
    dp = s["dp"]
    say = (lambda text: None) if args.quiet else print
    say(
        f"{s['strategy']} {args.cycle}: {s['mpg']:.2f} mpg, "
        f"SOC {s['soc_start']:.4f} -> {s['soc_end']:.4f}, NEC {s['nec_share'] * 100:+.3f} %, "
        f"trace misses {s['trace_misses']}, solve {dp['solve_s']:.1f} s, "
        f"grid {grid.soc_points} SOC x {n_dec} decisions x {dp['stages']} stages"
    )
    if "rule_violations" in dp:
        say(
            "rule check on the re-simulated states: " + json.dumps(dp["rule_violations"])
            + f"; mode shifts off the synchronous point {dp['mode_shifts_off_sync']}"
        )
    say(f"wrote {s['out_dir']}")
    adj = {k: v for k, v in dp.get("adjustments", {}).items() if v}
    if adj:
        say("plant adjustments (valid, counted): " + json.dumps(adj))
    viol = {k: v for k, v in dp["limit_violations"].items() if v}
    if viol:
        print(
            "hil-run dp: the optimum's replay left the component limits (results not valid): "
            + json.dumps(viol),
            file=sys.stderr,
        )
        return 1
    broken = {k: v for k, v in dp.get("rule_violations", {}).items() if v and k != "ev_override"}
    if broken:
        print(
            "hil-run dp: the rule DP's replay broke the rules it must obey: " + json.dumps(broken),
            file=sys.stderr,
        )
        return 1
    return 0
