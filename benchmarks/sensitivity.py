"""Sensitivity of the charge-balanced comparison to the parameters the paper leaves open.

For each variant (one parameter moved over its plausible range, everything else at the
shipped defaults) the four runs RB/ECMS x FTP-75/HWFET are charge-balanced by SOC
iteration (hil_runner.optimum.balance, offline) and the MPG at NEC = 0 is tabulated. RB and ECMS
always share the variant's plant; the calibration is rebuilt from it. Usage::

    python benchmarks/sensitivity.py [--only NAME ...] > sensitivity.md
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from hil_runner.calibrate import build_calibration
from hil_runner.loop.session import RunSpec
from hil_runner.optimum.balance import find_balance
from hil_runner.results.metrics import composite_mpg
from plant.config import PlantConfig

Mods = dict[str, dict[str, Any]]

VARIANTS: list[tuple[str, Mods, Mods]] = [
    ("defaults", {}, {}),
    ("i1 = 0.35", {"transmission": {"i1": 0.35}}, {}),
    ("i1 = 0.45", {"transmission": {"i1": 0.45}}, {}),
    ("i2 = 0.45", {"transmission": {"i2": 0.45}}, {}),
    ("i2 = 0.55", {"transmission": {"i2": 0.55}}, {}),
    ("final drive 2.6", {"transmission": {"final_drive": 2.6}}, {}),
    ("final drive 3.5", {"transmission": {"final_drive": 3.5}}, {}),
    ("eta_con 0.95 (SPEC default)", {"motor": {"inverter_efficiency": 0.95}}, {}),
    ("MG speed scale 2.0", {"motor": {"speed_scale": 2.0}}, {}),
    ("wheel inertia 0", {"vehicle": {"wheel_inertia_kgm2": 0.0}}, {}),
    ("mass 1700 kg", {"vehicle": {"mass_kg": 1700.0}}, {}),
    ("engine switch v_low 15 km/h", {}, {"switch": {"v_low_kph": 15.0}}),
    ("motor ADVISOR loss grid (pre-issue-15 plant)",
     {"motor": {"power_model": "advisor_loss_grid"}}, {}),
    ("ECMS s 0.815 (x0.9)", {}, {"ecms": {"s_dis": 0.815, "s_chg": 0.815}}),
    ("ECMS s 0.996 (x1.1)", {}, {"ecms": {"s_dis": 0.996, "s_chg": 0.996}}),
    ("ECMS s 1.2 / 0.8, soc_ref 0.50 (pre-issue-15)", {},
     {"ecms": {"s_dis": 1.2, "s_chg": 0.8, "soc_ref": 0.50}}),
]
RUNS = (("ftp75", "rb"), ("hwfet", "rb"), ("ftp75", "ecms"), ("hwfet", "ecms"))


def _make(plant: Mods, cal: Mods) -> tuple[PlantConfig, Any]:
    cfg = PlantConfig.default()
    for sec, kv in plant.items():
        cfg = dc.replace(cfg, **{sec: dc.replace(getattr(cfg, sec), **kv)})
    c = build_calibration(cfg)
    for sec, kv in cal.items():
        c = dc.replace(c, **{sec: dc.replace(getattr(c, sec), **kv)})
    return cfg, c


def _job(job: tuple[str, Mods, Mods, str, str]) -> tuple[str, str, str, float | None, int, bool]:
    name, plant, cal, cycle, strategy = job
    cfg, c = _make(plant, cal)
    path = Path(tempfile.mkdtemp(prefix="sens")) / "cal.toml"
    c.save(path)
    b = find_balance(RunSpec(cycle, strategy), cfg, c, path)
    return name, cycle, strategy, b.mpg_at_zero_nec, len(b.points), b.extrapolated


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--only", nargs="*", default=None, help="variant names to run")
    args = ap.parse_args()
    variants = [v for v in VARIANTS if not args.only or v[0] in args.only]
    jobs = [(n, p, c, cyc, s) for n, p, c in variants for cyc, s in RUNS]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=2) as pool:
        res = list(pool.map(_job, jobs))
    got = {(n, cyc, s): (m, e) for n, cyc, s, m, _, e in res}
    print("| variant | RB city / hwy / comp | ECMS city / hwy / comp | ECMS gain comp |")
    print("|---|---|---|---|")
    for n, _, _ in variants:
        cells = []
        comp = {}
        for s in ("rb", "ecms"):
            c, h = got[(n, "ftp75", s)][0], got[(n, "hwfet", s)][0]
            comp[s] = composite_mpg(c, h) if c and h else None
            ext = "*" if got[(n, "ftp75", s)][1] or got[(n, "hwfet", s)][1] else ""
            cells.append(
                f"{c or float('nan'):.1f} / {h or float('nan'):.1f} / "
                f"{comp[s] or float('nan'):.1f}{ext}"
            )
        gain = (
            f"{(comp['ecms'] / comp['rb'] - 1) * 100:+.1f} %"
            if comp["rb"] and comp["ecms"]
            else "n/a"
        )
        print(f"| {n} | {cells[0]} | {cells[1]} | {gain} |")
    print(
        f"\nMPG at NEC = 0 (SOC iteration, offline); * = extrapolated. "
        f"{len(jobs)} balances in {time.perf_counter() - t0:.0f} s.",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
