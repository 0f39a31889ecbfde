"""The six-row table of docs/optimum.md (issue 20): free DP, rule DP, ecms-free, A-ECMS, ECMS, RB.

Every strategy row is charge-balanced by SOC iteration (``find_balance``, offline bus) and run
once more from its balanced start SOC for its trace figures (strict misses: steps short of the
trace; tolerance violations: steps outside 2 mph / 1 s, the EPA dynamometer band). Both DPs
start and end at ECMS's balanced start SOC (as ``hil-run paper --dp`` does) and are run with
``hil-run dp`` itself. Prints markdown: the table, the gap split, and the trace figures.

Usage (about 16 balances and 8 DP solves; 15-30 min on 2 cores)::

    python benchmarks/optimum_table.py [--core c] [--workers 2] [--cycles ftp75 ...] \\
        [--json out.json] > optimum_table.md
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import pandas as pd  # noqa: E402
from _balanced import Variant, balanced  # noqa: E402

from hil_runner.results.trace import judge_trace  # noqa: E402

CYCLES = ("ftp75", "hwfet", "udds", "us06")
STRATEGIES = ("ecms-free", "aecms", "ecms", "rb")
NAMES = {"dp": "free DP", "dp_rules": "rule DP", "ecms-free": "ecms-free", "aecms": "A-ECMS",
         "ecms": "ECMS", "rb": "RB"}
ROWS = ("dp", "dp_rules") + STRATEGIES
DT_S = 0.1
BALANCE_SHARE = 0.01


#: each row's repo command (SOC: ECMS's balanced start SOC of that cycle, in the trace table)
COMMANDS = {"dp": "hil-run dp CYCLE --soc-init SOC",
            "dp_rules": "hil-run dp CYCLE --soc-init SOC --rules paper",
            **{s: f"hil-run cycle CYCLE --strategy {s} --bus offline" for s in STRATEGIES}}


def _strategy_job(job: tuple[str, str, str]) -> dict[str, Any]:
    cycle, strategy, core = job
    b, r = balanced(Variant("new defaults"), cycle, strategy, rerun=True, core=core)
    assert r is not None
    s = r.summary
    ctrl = (s.get("faults") or {}).get("controller") or {}
    return {"row": strategy, "cycle": cycle, "mpg": b.mpg_at_zero_nec, "soc": b.soc_start,
            "soc_end": s["soc_end"], "nec": s["nec_share"], "misses": s["trace_misses"],
            "violations": judge_trace(r.timeseries, DT_S).violations, "steps": s["steps_run"],
            "overrides": ctrl.get("drivability_overrides", {})}


def _dp_job(job: tuple[str, str, float]) -> dict[str, Any]:
    cycle, row, soc = job
    with tempfile.TemporaryDirectory(prefix="ahs2-dp-") as tmp:
        cmd = ["hil-run", "dp", cycle, "--soc-init", f"{soc:.4f}", "--out", tmp, "--quiet"]
        if row == "dp_rules":
            cmd += ["--rules", "paper"]
        done = subprocess.run(cmd, capture_output=True, text=True, check=False)
        found = list(Path(tmp).glob("*/run.json"))
        if not found:
            return {"row": row, "cycle": cycle, "error": done.stderr.strip()[-300:]}
        s = json.loads(found[0].read_text())
        ts = pd.read_csv(found[0].parent / "timeseries.csv")
    return {"row": row, "cycle": cycle, "mpg": s["mpg"], "soc": s["soc_start"],
            "soc_end": s["soc_end"], "nec": s["nec_share"], "misses": s["trace_misses"],
            "violations": judge_trace(ts, DT_S).violations, "steps": s["steps_run"],
            "exit": done.returncode}


def _fmt(x: float | None, spec: str = ".2f") -> str:
    return "n/a" if x is None else format(x, spec)


def _balanced_ok(r: dict[str, Any]) -> bool:
    """Charge-balanced in the SAE J1711 sense: |NEC| <= 1 % of the fuel energy."""
    return abs(float(r.get("nec", 1.0))) <= BALANCE_SHARE


def _pct(a: float | None, b: float | None) -> str:
    return f"{(a / b - 1) * 100:+.1f} %" if a and b else "n/a"


def _print(got: dict[tuple[str, str], dict[str, Any]], cycles: tuple[str, ...]) -> None:
    print("| strategy | " + " | ".join(cycles) + " | command |")
    print("|---|" + "---|" * len(cycles) + "---|")
    for row in ROWS:
        cells = []
        for c in cycles:
            r = got.get((row, c), {})
            if "error" in r or "mpg" not in r:
                cells.append("failed")
            elif not row.startswith("dp") and not _balanced_ok(r):
                # no start SOC balances it: the SOC iteration's MPG interpolated to NEC = 0
                cells.append(f"{_fmt(r['mpg'])} (interpolated to NEC 0)")
            elif not _balanced_ok(r):
                cells.append(f"not balanced (SOC {r['soc']:.2f} -> {r['soc_end']:.2f})")
            else:
                cells.append(_fmt(r["mpg"]))
        print(f"| {NAMES[row]} | " + " | ".join(cells) + f" | `{COMMANDS[row]}` |")
    print("\n| strategy | cycle | SOC start -> end | NEC / fuel | strict misses | 2 mph violations "
          "| drivability overrides (DP: exit code) |")
    print("|---|---|---|---|---|---|---|")
    for row in ROWS:
        for c in cycles:
            r = got.get((row, c))
            if not r or "error" in r:
                print(f"| {NAMES[row]} | {c} | {r.get('error', 'not run') if r else 'not run'} "
                      "| | | | |")
                continue
            ov = ", ".join(f"{k} {v}" for k, v in sorted(r.get("overrides", {}).items())) or "-"
            if row.startswith("dp"):
                ov = "n/a"
            if row.startswith("dp") and r.get("exit"):
                ov = f"hil-run dp exit {r['exit']}"
            print(f"| {NAMES[row]} | {c} | {r['soc']:.4f} -> {r['soc_end']:.4f} | "
                  f"{r['nec']:+.2%} | {r['misses']} of {r['steps']} | "
                  f"{_fmt(r.get('violations'), 'd')} | {ov} |")
    print("\n| cycle | rules (rule DP vs free DP) | one-step optimisation (ECMS vs rule DP) "
          "| adaptive factor (A-ECMS vs ECMS) | ecms-free vs free DP | ecms-free vs ECMS |")
    print("|---|---|---|---|---|---|")
    pairs = (("dp_rules", "dp"), ("ecms", "dp_rules"), ("aecms", "ecms"), ("ecms-free", "dp"),
             ("ecms-free", "ecms"))
    for c in cycles:
        m = {row: got[(row, c)]["mpg"] if (row, c) in got and "mpg" in got[(row, c)]
             and (_balanced_ok(got[(row, c)]) or not row.startswith("dp")) else None
             for row in ROWS}
        print(f"| {c} | " + " | ".join(_pct(m[a], m[b]) for a, b in pairs) + " |")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--core", choices=("python", "c"), default="c")
    ap.add_argument("--cycles", nargs="*", choices=CYCLES, default=list(CYCLES))
    ap.add_argument("--json", type=Path, default=None, help="also write every figure here")
    ap.add_argument("--from-json", type=Path, default=None,
                    help="print the tables of an earlier --json file, run nothing")
    args = ap.parse_args()
    cycles = tuple(args.cycles)
    if args.from_json is not None:
        rows = json.loads(args.from_json.read_text())
        _print({(r["row"], r["cycle"]): r for r in rows},
               tuple(c for c in cycles if any(r["cycle"] == c for r in rows)))
        return 0
    t0 = time.perf_counter()
    jobs = [(c, s, args.core) for c in cycles for s in STRATEGIES]
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        res = list(pool.map(_strategy_job, jobs))
        got = {(r["row"], r["cycle"]): r for r in res}
        dp_jobs = [(c, row, got[("ecms", c)]["soc"]) for c in cycles for row in ("dp", "dp_rules")]
        for r in pool.map(_dp_job, dp_jobs):
            got[(r["row"], r["cycle"])] = r
    _print(got, cycles)
    if args.json is not None:
        args.json.write_text(json.dumps([got[k] for k in sorted(got)], indent=1, default=str))
    print(f"\nCharge-balanced MPG (SOC iteration, offline bus, {args.core} core). "
          f"{len(jobs)} balances and {len(dp_jobs)} DPs in {time.perf_counter() - t0:.0f} s.",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
