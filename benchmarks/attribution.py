"""The issue-15 and issue-19 attributions and the charge-balanced figures of docs/results.md.

Every run is charge-balanced by SOC iteration (offline bus, ``find_balance``) and, where its
time series is needed, run once more from the balanced start SOC. Prints, as markdown:

* the attribution table (section 3): each issue-15 change turned back on its own, and all
  three together (the pre-issue-15 bench);
* the A-ECMS rows of sections 1 and the charge-balance table (SOC start -> end, NEC);
* the energy shares of the charge-balanced runs (plant energy audit);
* UDDS and US06 (section 4), new defaults and pre-issue-15, with trace-miss steps;
* ``--only issue19``: each issue-19 plant change turned back on its own (the 40 x 2 pack,
  the signed shift booking) and Table 2 read on wheel torque.

Usage (about 30 balances; ~10 min on 2 cores)::

    python benchmarks/attribution.py [--workers 2] [--only TABLE ...] > attribution.md
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _balanced import Variant, balanced  # noqa: E402

from hil_runner.results.metrics import composite_mpg  # noqa: E402

NEW = Variant("new defaults")
ADVISOR = Variant("motor: eq 18 -> ADVISOR loss grid",
                  plant={"motor": {"power_model": "advisor_loss_grid"}})
COST = Variant("ECMS mode: first by RB's rule -> by cost", cost_mode=True)
OLD_S = {"ecms": {"s_dis": 1.2, "s_chg": 0.8, "soc_ref": 0.50}}
FACTORS = Variant("ECMS factor: one 0.905, soc_ref 0.575 -> 1.2 / 0.8, soc_ref 0.50", cal=OLD_S)
ALL_BACK = Variant("all three back (the pre-issue-15 bench)",
                   plant=ADVISOR.plant, cal=OLD_S, cost_mode=True)
PACK_BACK = Variant("pack: 40 x 3 (60 kW) -> 40 x 2 (44 kW, preset nimh6_40s2p)",
                    plant={"battery": {"strings_in_parallel": 2}})
SHIFT_BACK = Variant("shifts: energy-conserving -> signed booking (pre-issue-19)",
                     signed_shift=True)
WHEEL = Variant("Table 2 band read on wheel torque (--band-reading wheel)", band_reading="wheel")
STRATEGY = {"rb": "RB", "ecms": "ECMS", "aecms": "A-ECMS"}
EPA = ("ftp75", "hwfet")

#: (variant, strategies, cycles) for each printed table
TABLES: dict[str, list[tuple[Variant, tuple[str, ...], tuple[str, ...]]]] = {
    "attribution": [(NEW, ("rb", "ecms", "aecms"), EPA), (ADVISOR, ("rb", "ecms", "aecms"), EPA),
                    (COST, ("ecms",), EPA), (FACTORS, ("ecms",), EPA),
                    (ALL_BACK, ("rb", "ecms"), EPA)],
    "unseen": [(NEW, ("rb", "ecms", "aecms"), ("udds", "us06")),
               (ALL_BACK, ("rb", "ecms"), ("udds", "us06"))],
    "issue19": [(NEW, ("rb", "ecms", "aecms"), EPA), (PACK_BACK, ("rb", "ecms", "aecms"), EPA),
                (SHIFT_BACK, ("rb", "ecms", "aecms"), EPA), (WHEEL, ("rb",), EPA)],
}

Job = tuple[Variant, str, str]


def _job(job: Job) -> dict[str, Any]:
    v, cycle, strategy = job
    b, r = balanced(v, cycle, strategy, rerun=v.name == NEW.name)
    out: dict[str, Any] = {"variant": v.name, "cycle": cycle, "strategy": strategy,
                           "mpg0": b.mpg_at_zero_nec, "soc": b.soc_start,
                           "soc_end": b.points[-1].soc_end if b.points else float("nan"),
                           "nec": b.points[-1].nec_share if b.points else float("nan")}
    if r is not None:
        a, s = r.summary["audit"], r.summary
        f = a["fuel_energy_j"]
        out.update(misses=s["trace_misses"], steps=s["steps_run"],
                   shares=(a["engine_loss_j"] / f,
                           (a["mg1_loss_j"] + a["mg2_loss_j"] + a["inverter_loss_j"]) / f,
                           (a["battery_resistive_loss_j"] + a["battery_coulombic_loss_j"]) / f,
                           a["road_load_j"] / f, a["friction_brake_j"] / f),
                   engine_eff=s["engine_efficiency_mean"])
    return out


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.2f}"


def _attribution(got: dict[tuple[str, str, str], dict[str, Any]], table: str) -> None:
    print("| variant | strategy | FTP-75 | HWFET | composite | Δ composite vs new defaults |")
    print("|---|---|---|---|---|---|")
    for v, strategies, _ in TABLES[table]:
        for s in strategies:
            c, h = got[(v.name, "ftp75", s)]["mpg0"], got[(v.name, "hwfet", s)]["mpg0"]
            comp = composite_mpg(c, h) if c and h else None
            c0, h0 = got[(NEW.name, "ftp75", s)]["mpg0"], got[(NEW.name, "hwfet", s)]["mpg0"]
            base = composite_mpg(c0, h0) if c0 and h0 else None
            delta = (f"{comp - base:+.2f} ({(comp / base - 1) * 100:+.1f} %)"
                     if comp and base and v != NEW else "")
            print(f"| {v.name} | {STRATEGY[s]} | {_fmt(c)} | {_fmt(h)} | {_fmt(comp)} | {delta} |")


def _balance_and_energy(got: dict[tuple[str, str, str], dict[str, Any]]) -> None:
    print("\n| run | SOC start -> end | NEC / fuel | MPG at NEC = 0 | trace misses |")
    print("|---|---|---|---|---|")
    for s in ("rb", "ecms", "aecms"):
        for c in EPA:
            r = got[(NEW.name, c, s)]
            print(f"| {c} {STRATEGY[s]} | {r['soc']:.3f} -> {r['soc_end']:.3f} | "
                  f"{r['nec']:+.2%} | {_fmt(r['mpg0'])} | {r['misses']} |")
    print("\n| run | engine loss | MG loss | battery loss | road load | friction brakes "
          "| mean engine efficiency |")
    print("|---|---|---|---|---|---|---|")
    for s in ("rb", "ecms"):
        for c in EPA:
            r = got[(NEW.name, c, s)]
            e, m, b, road, fr = r["shares"]
            print(f"| {c} {STRATEGY[s]} | {e:.1%} | {m:.1%} | {b:.1%} | {road:.1%} | {fr:.1%} | "
                  f"{r['engine_eff']:.3f} |")


def _unseen(got: dict[tuple[str, str, str], dict[str, Any]]) -> None:
    print("\n| cycle | variant | RB | ECMS | A-ECMS | ECMS vs RB | trace-miss steps |")
    print("|---|---|---|---|---|---|---|")
    for v, strategies, cycles in TABLES["unseen"]:
        for c in cycles:
            rows = {s: got[(v.name, c, s)] for s in strategies}
            mpg = {s: rows[s]["mpg0"] for s in strategies}
            gain = (f"{(mpg['ecms'] / mpg['rb'] - 1) * 100:+.1f} %"
                    if mpg.get("rb") and mpg.get("ecms") else "n/a")
            misses = " / ".join(f"{rows[s]['misses']} of {rows[s]['steps']}" for s in strategies
                                if "misses" in rows[s]) or "not rerun"
            print(f"| {c} | {v.name} | {_fmt(mpg.get('rb'))} | {_fmt(mpg.get('ecms'))} | "
                  f"{_fmt(mpg.get('aecms'))} | {gain} | {misses} |")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--only", nargs="*", choices=sorted(TABLES), default=sorted(TABLES))
    args = ap.parse_args()
    unique = {(v.name, c, s): (v, c, s) for t in args.only
              for v, strategies, cycles in TABLES[t] for c in cycles for s in strategies}
    jobs = list(unique.values())
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        res = list(pool.map(_job, jobs))
    got = {(r["variant"], r["cycle"], r["strategy"]): r for r in res}
    if "attribution" in args.only:
        _attribution(got, "attribution")
        _balance_and_energy(got)
    if "issue19" in args.only:
        _attribution(got, "issue19")
    if "unseen" in args.only:
        _unseen(got)
    print(f"\nMPG at NEC = 0 (SOC iteration, offline). {len(jobs)} balances in "
          f"{time.perf_counter() - t0:.0f} s.", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
