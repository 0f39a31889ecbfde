"""``hil-run paper`` and ``hil-run cycle``: runs, their folder, summary and printed tables."""

from __future__ import annotations

import argparse
import dataclasses
import platform
import sys
import time
from pathlib import Path
from typing import Any

from tqdm import tqdm

from plant.config import PlantConfig
from plant.cycles import load_cycle

from ..calibrate import build_calibration
from ..loop.buses import bus_endpoint, resolve_bus_name
from ..loop.session import RunResult, RunSpec, fault_plan, faults_line, run_cycle, run_name
from ..optimum.balance import Balance, find_balances
from ..report.write import write_report
from ..results.atomic import write_json_atomic
from ..results.paper import comparison, dp_text, tables_text

PAPER_RUNS = (("ftp75", "rb"), ("ftp75", "ecms"), ("hwfet", "rb"), ("hwfet", "ecms"))


def _specs(args: argparse.Namespace) -> list[RunSpec]:
    common: dict[str, Any] = dict(
        control_period_s=args.period_ms / 1000.0,
        deadline_ms=args.deadline_ms,
        response_timeout_ms=args.response_timeout_ms,
        realtime=args.realtime,
        duration_s=args.duration_s,
        soc_init=args.soc_init,
        faults=tuple(getattr(args, "fault", None) or ()),
        seed=getattr(args, "seed", 0),
    )
    if args.command == "paper":
        specs = [RunSpec(cycle=c, strategy=s, **common) for c, s in PAPER_RUNS]
    else:
        specs = [RunSpec(cycle=args.cycle, strategy=args.strategy, **common)]
    for spec in specs:  # a bad cycle file is a one-line error before anything runs
        load_cycle(spec.cycle, dt_s=spec.control_period_s)
    offline = resolve_bus_name(args.bus) == "offline"
    for spec in specs:  # a bad --fault is a one-line error before anything runs
        fault_plan(spec, bus_run=not offline)
    return specs


def run_job(args: argparse.Namespace, out: Path) -> int:
    specs = _specs(args)
    cfg = PlantConfig.from_toml(args.plant_config) if args.plant_config else PlantConfig.default()
    out.mkdir(parents=True, exist_ok=True)
    calibration = build_calibration(cfg)
    cal_path = out / "calibration.toml"
    calibration.save(cal_path)
    bus_name = resolve_bus_name(args.bus)
    summary: dict[str, Any] = {
        "command": args.command,
        "complete": False,
        "reason": "running",
        "bus_requested": args.bus,
        "machine": {
            "host": platform.node(),
            "python": platform.python_version(),
            "platform": platform.platform(),
        },
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "calibration_file": str(cal_path),
        "runs": [],
    }
    write_json_atomic(out / "summary.json", summary)
    results: list[RunResult] = []
    failed: str | None = None
    balances: list[Balance | None] = [None] * len(specs)
    try:
        if args.soc_init is None and not args.no_balance:
            balances = list(_balance(args, specs, cfg, cal_path))
            specs = [
                dataclasses.replace(spec, soc_init=b.soc_start) if b else spec
                for spec, b in zip(specs, balances, strict=True)
            ]
            summary["balance"] = [b.as_dict() if b else None for b in balances]
            write_json_atomic(out / "summary.json", summary)
        failed = _run_all(
            args, out, specs, bus_name, cfg, calibration, cal_path, summary, results, balances
        )
    except KeyboardInterrupt as exc:  # between runs (or in the hub): still mark the summary
        failed = f"interrupted ({exc or 'Ctrl-C'})"
    if failed is None and getattr(args, "dp", False):
        summary["dp"] = _dp_runs(args, out, cfg, calibration, summary["runs"])
    summary.update(comparison(summary))
    summary["complete"] = failed is None
    summary["reason"] = failed or "done"
    summary["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    write_json_atomic(out / "summary.json", summary)
    report_md = write_report(out)
    if failed:
        print(f"hil-run: run failed: {failed} (partial results in {out})", file=sys.stderr)
        for r in results:
            line = faults_line(r.summary.get("faults", {}))
            if line:
                print(
                    f"hil-run: {r.summary['cycle']} {r.summary['strategy']} {line}", file=sys.stderr
                )
        return 130 if "interrupted (" in failed else 1
    if not args.quiet:
        print()
        if args.command == "paper":
            print(tables_text(summary))
            if summary.get("dp"):
                print("\n" + dp_text(summary))
        for r in results:
            s = r.summary
            t = s["timing"]
            rtt = (
                ""
                if t["rtt_p99_ms"] is None
                else f", rtt p50/p99 {t['rtt_p50_ms']:.2f}/{t['rtt_p99_ms']:.2f} ms"
            )
            print(
                f"{s['cycle']} {s['strategy']}: {s['mpg']:.1f} MPG "
                f"(balanced {_mpg(s['mpg_balanced'])}"
                f"{', extrapolated' if s.get('balance_extrapolated') else ''}), "
                f"SOC {s['soc_start']:.3f}->{s['soc_end']:.3f}, "
                f"NEC {s['nec_share'] * 100:+.2f} % of fuel, "
                f"trace misses {s['trace_misses']}; exec p99 {t['exec_p99_ms']:.3f} ms{rtt}, "
                f"deadline misses {t['misses']} of {t['steps']} "
                f"({t['mode']}, {t['deadline_ms']:.0f} ms, on {t['bus']})"
            )
            line = faults_line(s.get("faults", {}))
            if line:
                print(f"  {line}")
        print(f"\nresults: {out / 'summary.json'}\nreport:  {report_md.with_suffix('.html')}")
    return 0


def _dp_runs(
    args: argparse.Namespace, out: Path, cfg: PlantConfig, calibration: Any,
    runs: list[dict[str, Any]],
) -> list[dict[str, Any]]:
    """Each paper cycle's free DP optimum and rule DP, written beside the runs (OUT/<cycle>_dp/,
    OUT/<cycle>_dp_rules/); the rule DP obeys the rules of the runs' own calibration.

    Both start and end at the SOC the cycle's ECMS run was balanced at (the config's SOC
    without one): the rules depend on SOC (below 0.55 they hold the engine on at 20-40 km/h),
    so the split of ECMS's gap is measured at ECMS's own SOC level."""
    from ..optimum.dp import DpGrid, run_dp
    from ..optimum.dp_rules_sim import run_dp_rules

    keep = ("cycle", "mpg", "mpg_balanced", "soc_start", "soc_end", "nec_share", "trace_misses")
    out_rows = []
    for cycle in ("ftp75", "hwfet"):
        soc = next(
            (r["soc_start"] for r in runs if (r["cycle"], r["strategy"]) == (cycle, "ecms")),
            cfg.soc_init,
        )
        at = cfg.with_soc_init(float(soc))
        if not args.quiet:
            print(f"dynamic programming optimum on {cycle} at SOC {soc:.3f}: free, then under "
                  "the rules ...", flush=True)
        s = run_dp(cycle, at, DpGrid(), duration_s=args.duration_s, out_dir=out)
        r = run_dp_rules(cycle, at, calibration, DpGrid(), duration_s=args.duration_s,
                         out_dir=out)
        rules = {k: r.get(k) for k in keep if k != "cycle"}
        rules |= {"solve_s": r["dp"]["solve_s"], "rule_violations": r["dp"]["rule_violations"]}
        out_rows.append(
            {k: s.get(k) for k in keep}
            | {"cycle": cycle, "solve_s": s["dp"]["solve_s"], "rules": rules}
        )
    return out_rows


def _mpg(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.1f}"


def _balance(
    args: argparse.Namespace, specs: list[RunSpec], cfg: PlantConfig, cal_path: Path
) -> list[Balance]:
    """Each run's charge-balanced start SOC, by offline SOC iteration (2 worker processes)."""
    if not args.quiet:
        print(
            "finding each run's charge-balanced start SOC (offline SOC iteration, SAE J1711 style)"
        )
    t0 = time.perf_counter()
    clean = [dataclasses.replace(s, faults=(), realtime=False) for s in specs]
    balances = find_balances(clean, cfg, cal_path)
    if not args.quiet:
        for b in balances:
            its = " -> ".join(f"{p.soc_start:.3f}" for p in b.points)
            print(
                f"  {b.cycle} {b.strategy}: start SOC {its}, "
                f"NEC {b.points[-1].nec_share * 100:+.2f} % of fuel"
                + ("" if b.converged else " (did not converge)")
            )
        print(f"  ({time.perf_counter() - t0:.0f} s)")
    return balances


def _run_all(
    args: argparse.Namespace,
    out: Path,
    specs: list[RunSpec],
    bus_name: str,
    cfg: PlantConfig,
    calibration: Any,
    cal_path: Path,
    summary: dict[str, Any],
    results: list[RunResult],
    balances: list[Balance | None],
) -> str | None:
    failed: str | None = None
    with bus_endpoint(bus_name) as endpoint:
        for spec, balance in zip(specs, balances, strict=True):
            bar = (
                None
                if args.quiet
                else tqdm(
                    total=1,
                    file=sys.stdout,
                    unit="step",
                    leave=True,
                    dynamic_ncols=True,
                    desc=f"{spec.cycle} {spec.strategy}",
                    bar_format="{percentage:3.0f}%|{bar:24}| {desc}",
                )
            )

            def progress(
                k: int, n: int, wall_s: float, bar: Any = bar, spec: RunSpec = spec
            ) -> None:
                if bar is None:
                    return
                bar.total = n
                bar.n = k
                bar.set_description_str(
                    f"{spec.cycle} {spec.strategy}: step {k}/{n}, "
                    f"sim {k * spec.control_period_s:.0f} s, "
                    f"wall {wall_s:.1f} s",
                    refresh=True,
                )

            res = run_cycle(
                spec,
                endpoint,
                plant_config=cfg,
                calibration=calibration,
                calibration_path=cal_path,
                out_dir=out / run_name(spec),
                progress=progress,
            )
            if bar is not None:
                bar.close()
            if balance is not None and not spec.faults:
                # The run starts at the balanced SOC; its charge-balanced MPG is the SOC
                # iteration's (same numbers offline and on the bus).
                res.summary["mpg_balanced"] = balance.mpg_at_zero_nec
                res.summary["balance_method"] = balance.method
                res.summary["balance_extrapolated"] = balance.extrapolated
            results.append(res)
            summary["runs"].append(res.summary)
            write_json_atomic(out / "summary.json", summary)
            if not res.complete:
                failed = f"{run_name(spec)}: {res.error}"
                break
    return failed
