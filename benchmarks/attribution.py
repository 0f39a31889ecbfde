"""Where the RB-vs-official gap comes from: an energy attribution of the charge-balanced runs.

For RB and ECMS on FTP-75 and HWFET, each at its charge-balanced start SOC (offline SOC
iteration, hil_runner.optimum.balance), prints where the fuel energy goes (plant energy audit) and
the fuel burnt at the rule-based table's low-load points; then what-if variants that remove
one loss at a time (idealisations, not plausible parameters) with the balanced MPG they give.
Usage::

    python benchmarks/attribution.py > attribution.md
"""

from __future__ import annotations

import dataclasses as dc
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import pandas as pd

from hil_runner.calibrate import build_calibration
from hil_runner.loop.session import RunSpec, run_cycle
from hil_runner.optimum.balance import find_balance
from hil_runner.results.metrics import composite_mpg
from plant.config import PlantConfig

RUNS = (("ftp75", "rb"), ("hwfet", "rb"), ("ftp75", "ecms"), ("hwfet", "ecms"))


def flat_motor_map(efficiency: float) -> Path:
    """The PM58 map's shape with one efficiency everywhere (an ideal-machine what-if)."""
    from importlib.resources import files

    src = Path(str(files("plant") / "data" / "components" / "motor_pm58_efficiency.csv"))
    df = pd.read_csv(src)
    df["efficiency"] = efficiency
    out = Path(tempfile.mkdtemp(prefix="attr")) / "motor_flat.csv"
    df.to_csv(out, index=False)
    return out


def _config(variant: str) -> PlantConfig:
    cfg = PlantConfig.default()
    if variant == "MG + inverter at 0.92 everywhere (map peak)":
        cfg = dc.replace(cfg, motor=dc.replace(cfg.motor, efficiency_file=flat_motor_map(0.92)))
    return cfg


def _job(job: tuple[str, str, str]) -> dict[str, Any]:
    variant, cycle, strategy = job
    cfg = _config(variant)
    cal = build_calibration(cfg)
    path = Path(tempfile.mkdtemp(prefix="attr")) / "cal.toml"
    cal.save(path)
    b = find_balance(RunSpec(cycle, strategy), cfg, cal, path)
    out: dict[str, Any] = {
        "variant": variant,
        "cycle": cycle,
        "strategy": strategy,
        "mpg0": b.mpg_at_zero_nec,
        "soc": b.soc_start,
    }
    if variant == "shipped defaults":
        r = run_cycle(
            RunSpec(cycle, strategy, soc_init=b.soc_start),
            None,
            plant_config=cfg,
            calibration=cal,
            calibration_path=path,
            out_dir=None,
        )
        a = r.summary["audit"]
        ts = r.timeseries
        on = ts["engine_on"].astype(bool)
        out.update(
            fuel_j=a["fuel_energy_j"],
            engine_loss=a["engine_loss_j"],
            mg_loss=a["mg1_loss_j"] + a["mg2_loss_j"] + a["inverter_loss_j"],
            batt_loss=a["battery_resistive_loss_j"] + a["battery_coulombic_loss_j"],
            friction=a["friction_brake_j"],
            road=a["road_load_j"],
            lowload_fuel_share=float(
                ts.loc[on & (ts["engine_torque_nm"] <= 30.0), "fuel_g"].sum() / ts["fuel_g"].sum()
            ),
            engine_eff=r.summary["engine_efficiency_mean"],
        )
    return out


def main() -> int:
    variants = ["shipped defaults", "MG + inverter at 0.92 everywhere (map peak)"]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=2) as pool:
        res = list(pool.map(_job, [(v, c, s) for v in variants for c, s in RUNS]))
    base = [r for r in res if r["variant"] == "shipped defaults"]
    print("Where the fuel energy goes (charge-balanced runs, shares of fuel energy)\n")
    print(
        "| run | start SOC | engine loss | MG + inverter loss | battery loss | friction brakes "
        "| road load | fuel at engine torque <= 30 Nm | mean engine eff. |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in base:
        f = r["fuel_j"]
        print(
            f"| {r['cycle']} {r['strategy']} | {r['soc']:.3f} | {r['engine_loss'] / f:.1%} | "
            f"{r['mg_loss'] / f:.1%} | {r['batt_loss'] / f:.1%} | {r['friction'] / f:.1%} | "
            f"{r['road'] / f:.1%} | {r['lowload_fuel_share']:.1%} | {r['engine_eff']:.3f} |"
        )
    print("\nWhat-if (idealisations), MPG at NEC = 0\n")
    print("| variant | RB city / hwy / comp | ECMS city / hwy / comp |")
    print("|---|---|---|")
    for v in variants:
        got = {(r["cycle"], r["strategy"]): r["mpg0"] for r in res if r["variant"] == v}
        cells = []
        for s in ("rb", "ecms"):
            c, h = got[("ftp75", s)], got[("hwfet", s)]
            comp = composite_mpg(c, h) if c and h else float("nan")
            cells.append(f"{c or float('nan'):.1f} / {h or float('nan'):.1f} / {comp:.1f}")
        print(f"| {v} | {cells[0]} | {cells[1]} |")
    print(f"\n({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
