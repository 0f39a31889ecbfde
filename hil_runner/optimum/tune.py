"""``hil-run tune CYCLE``: the ECMS equivalence factor that makes a run charge-balanced.

Both equivalence factors of the calibration (``ecms.s_dis`` and ``ecms.s_chg``, eqs
31-33) are scaled by one factor ``x``; ``nec_share(x)`` of an offline run (the runner's
own ``run_cycle``, no bus) is driven to zero by a bracketing root search
(:func:`scipy.optimize.brentq`). A larger ``x`` makes battery energy dearer, so the
controller discharges less: ``nec_share`` rises with ``x``. The bracket is widened
geometrically until the sign changes. Every run is kept, so the fuel economy / s-factor
curve comes out as a CSV and a printed table (``--curve-points`` adds an even sweep).
"""

from __future__ import annotations

import csv
import math
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from controller.calibration import Calibration
from plant.config import PlantConfig

from ..calibrate import build_calibration
from ..loop.session import RunSpec, run_cycle

#: |nec_share| at or below this is charge-balanced for tuning (0.1 %)
TUNE_TOLERANCE = 0.001
CURVE_COLUMNS = ("factor", "s_dis", "s_chg", "mpg", "mpg_balanced", "nec_share", "soc_end",
                 "trace_misses", "fuel_kg")  # fmt: skip


class TuneError(RuntimeError):
    """No sign change of nec_share found, or the runs failed."""


def scaled(cal: Calibration, factor: float) -> Calibration:
    """``cal`` with ``s_dis`` and ``s_chg`` both multiplied by ``factor``."""
    e = cal.ecms
    return replace(cal, ecms=replace(e, s_dis=e.s_dis * factor, s_chg=e.s_chg * factor))


@dataclass
class TuneResult:
    factor: float
    s_dis: float
    s_chg: float
    nec_share: float
    mpg: float
    converged: bool
    evaluations: int
    curve: list[dict[str, Any]]


class _Runner:
    def __init__(self, cycle: str, cfg: PlantConfig, cal: Calibration, duration_s: float | None,
                 cal_path: Path) -> None:  # fmt: skip
        self.cycle, self.cfg, self.cal, self.duration_s = cycle, cfg, cal, duration_s
        self.cal_path = cal_path
        self.rows: dict[float, dict[str, Any]] = {}

    def run(self, factor: float) -> dict[str, Any]:
        if factor in self.rows:
            return self.rows[factor]
        cal = scaled(self.cal, factor)
        spec = RunSpec(self.cycle, "ecms", control_period_s=self.cfg.control_period_s,
                       duration_s=self.duration_s, soc_init=self.cfg.soc_init)  # fmt: skip
        r = run_cycle(spec, None, plant_config=self.cfg, calibration=cal,
                      calibration_path=self.cal_path, out_dir=None)  # fmt: skip
        if r.error is not None:
            raise TuneError(f"run at factor {factor:g} failed: {r.error}")
        s = r.summary
        row = {"factor": factor, "s_dis": cal.ecms.s_dis, "s_chg": cal.ecms.s_chg,
               "mpg": s.get("mpg"), "mpg_balanced": s.get("mpg_balanced"),
               "nec_share": float(s["nec_share"]), "soc_end": s.get("soc_end"),
               "trace_misses": s.get("trace_misses"), "fuel_kg": s.get("fuel_kg")}  # fmt: skip
        self.rows[factor] = row
        return row

    def nec(self, factor: float) -> float:
        return float(self.run(factor)["nec_share"])


def tune(cycle: str, cfg: PlantConfig | None = None, cal: Calibration | None = None, *,
         duration_s: float | None = None, bracket: tuple[float, float] = (0.7, 1.4),
         tolerance: float = TUNE_TOLERANCE, curve_points: int = 0,
         max_widen: int = 6) -> TuneResult:  # fmt: skip
    """Find the factor on s_dis/s_chg with |nec_share| <= ``tolerance`` (brentq)."""
    from scipy.optimize import brentq  # here: scipy costs every hil-run command 0.2-0.3 s

    cfg = cfg or PlantConfig.default()
    cal = cal or build_calibration(cfg)
    with tempfile.TemporaryDirectory() as tmp:
        cal_path = Path(tmp) / "calibration.toml"
        r = _Runner(cycle, cfg, cal, duration_s, cal_path)
        lo, hi = bracket
        f_lo, f_hi = r.nec(lo), r.nec(hi)
        for _ in range(max_widen):
            if f_lo * f_hi <= 0.0:
                break
            # nec rises with the factor: move the end on the wrong side outwards
            if f_lo > 0.0:
                lo /= 1.5
                f_lo = r.nec(lo)
            else:
                hi *= 1.5
                f_hi = r.nec(hi)
        if f_lo * f_hi > 0.0:
            raise TuneError(f"nec_share has one sign over factors {lo:g}..{hi:g} "
                            f"({f_lo:+.4f}, {f_hi:+.4f}): no charge-balancing factor")  # fmt: skip
        if abs(f_lo) <= tolerance or abs(f_hi) <= tolerance:
            x = lo if abs(f_lo) <= abs(f_hi) else hi
        else:
            x = float(brentq(lambda v: r.nec(v), lo, hi, xtol=1e-4, rtol=1e-6, maxiter=40))
        # brentq stops on x; pick the best evaluated point (nec may step with x)
        best = min(r.rows.values(), key=lambda row: abs(row["nec_share"]))
        if abs(r.nec(x)) <= abs(best["nec_share"]):
            best = r.rows[x]
        n_eval = len(r.rows)
        for v in np.linspace(lo, hi, curve_points) if curve_points > 1 else []:
            r.run(float(v))
    curve = sorted(r.rows.values(), key=lambda row: row["factor"])
    return TuneResult(factor=best["factor"], s_dis=best["s_dis"], s_chg=best["s_chg"],
                      nec_share=best["nec_share"], mpg=best["mpg"],
                      converged=abs(best["nec_share"]) <= tolerance, evaluations=n_eval,
                      curve=curve)  # fmt: skip


def write_curve(path: Path, curve: list[dict[str, Any]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=list(CURVE_COLUMNS))
        w.writeheader()
        for row in curve:
            w.writerow({k: row.get(k) for k in CURVE_COLUMNS})


def format_curve(curve: list[dict[str, Any]]) -> str:
    def f(v: Any, spec: str) -> str:
        return (
            "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else spec.format(v)
        )

    lines = [f"{'factor':>8} {'s_dis':>7} {'s_chg':>7} {'MPG':>7} {'MPG bal':>8} "
             f"{'NEC %':>8} {'SOC end':>8}"]  # fmt: skip
    for row in curve:
        lines.append(f"{row['factor']:>8.4f} {row['s_dis']:>7.4f} {row['s_chg']:>7.4f} "
                     f"{f(row['mpg'], '{:7.2f}')} {f(row['mpg_balanced'], '{:8.2f}')} "
                     f"{row['nec_share'] * 100:>+8.3f} {f(row['soc_end'], '{:8.4f}')}")  # fmt: skip
    return "\n".join(lines)
