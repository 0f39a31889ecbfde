"""Charge-sustaining comparison: find each strategy's own charge-balanced start SOC.

SAE J1711 compares hybrids charge-sustaining: the battery's net energy change (NEC)
must be within 1 % of the fuel energy, or the result is corrected. We do what a
test engineer does on a dynamometer, offline and in seconds:

1. *SOC iteration* (zero-delta-SOC): run the cycle, start the next run at the SOC
   the previous one ended with, until ``|NEC| <= tol`` (the strategy's own
   equilibrium; RB ends near the engine switch's hysteresis band whatever it
   starts from). When it cycles instead (a start of 0.596 ending at 0.570 and 0.570
   ending at 0.596: RB on HWFET with the 60 kW pack), the start SOC is bisected between
   the two runs that bracket NEC = 0, up to ``MAX_BISECTIONS`` more runs.
2. *NEC interpolation*: fuel is linear in NEC near zero, so the MPG at NEC = 0 is
   read off the line through two runs, preferably bracketing zero (J1711's
   regression method with two points). ``extrapolated`` says when they do not
   bracket it.

The runs are offline (in-process, through the DBC codec), which gives the same
numbers as a bus run (tests show it), so the bus run itself can then start at the
balanced SOC. They decide on the C core when it is there for the calibration, since it
gives the Python core's decisions bit for bit in a third to half of the time
(:func:`balance_core`).
"""

from __future__ import annotations

import math
import multiprocessing
import os
import time
from collections.abc import Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from controller import ccore
from controller.calibration import Calibration
from plant.config import PlantConfig

from ..loop.session import RunSpec, run_cycle
from ..loop.stop import worker_ignores_signals
from ..results.metrics import mpg_from

SOC_MIN, SOC_MAX = 0.40, 0.60
#: a start SOC may sit a little above the window: RB's engine switch keeps SOC near 0.57-0.6
SOC_START_MAX = 0.70
NEC_TOLERANCE = 0.005  # iterate to within half of J1711's 1 % so the bus run is clearly balanced
MAX_ITERATIONS = 6
MAX_BISECTIONS = 5
#: extrapolate fuel to NEC = 0 only from runs this close to it (fuel is linear in NEC only near 0)
MAX_EXTRAPOLATION = 0.05


@dataclass(frozen=True)
class BalancePoint:
    soc_start: float
    soc_end: float
    fuel_kg: float
    distance_km: float
    nec_j: float
    nec_share: float
    mpg: float


@dataclass(frozen=True)
class Balance:
    cycle: str
    strategy: str
    soc_start: float  # the charge-balanced start SOC the real run should use
    points: tuple[BalancePoint, ...]
    mpg_at_zero_nec: float | None
    extrapolated: bool
    converged: bool
    method: str = "SOC iteration + linear interpolation of fuel to NEC = 0 (SAE J1711 style)"
    core: str = "python"  #: the controller core the offline runs decided on
    #: wall time of each offline run (s), in order (as ``points``, plus a last run that did
    #: not complete, if one did not): what the balance phase is made of
    run_wall_s: tuple[float, ...] = ()

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["points"] = [asdict(p) for p in self.points]
        return d


def _point(summary: dict[str, Any]) -> BalancePoint:
    return BalancePoint(
        soc_start=summary["soc_start"],
        soc_end=summary["soc_end"],
        fuel_kg=summary["fuel_kg"],
        distance_km=summary["distance_km"],
        nec_j=summary["nec_j"],
        nec_share=summary["nec_share"],
        mpg=summary["mpg"],
    )


def mpg_at_zero_nec(points: tuple[BalancePoint, ...]) -> tuple[float | None, bool]:
    """MPG at NEC = 0, and whether it was extrapolated.

    Two runs bracketing NEC = 0: linear interpolation of fuel. Otherwise the run
    closest to zero if it is within J1711's 1 % (no correction needed); otherwise a
    linear extrapolation through the two runs closest to zero when their NECs differ
    enough to define a line and the closer is within 5 % (flagged); otherwise None.
    """
    pts = [p for p in points if math.isfinite(p.nec_j)]
    if not pts:
        return None, False
    pos = [p for p in pts if p.nec_j >= 0]
    neg = [p for p in pts if p.nec_j < 0]
    if pos and neg:
        a = min(pos, key=lambda p: p.nec_j)
        b = max(neg, key=lambda p: p.nec_j)
        return _fuel_line_mpg(a, b), False
    best = min(pts, key=lambda p: abs(p.nec_share))
    if abs(best.nec_share) <= 0.01:
        return best.mpg, False
    a, b = sorted(pts, key=lambda p: abs(p.nec_share))[:2] if len(pts) > 1 else (best, best)
    if abs(a.nec_share - b.nec_share) < 0.002 or abs(best.nec_share) > MAX_EXTRAPOLATION:
        return None, True
    return _fuel_line_mpg(a, b), True


def _fuel_line_mpg(a: BalancePoint, b: BalancePoint) -> float:
    slope = (a.fuel_kg - b.fuel_kg) / (a.nec_j - b.nec_j)
    fuel0 = a.fuel_kg - slope * a.nec_j
    return mpg_from(fuel0, a.distance_km * 1000.0)


@dataclass
class _Runs:
    """The offline runs of one balance, each timed."""

    spec: RunSpec
    plant_config: PlantConfig
    calibration: Calibration
    calibration_path: Path
    points: list[BalancePoint] = field(default_factory=list)
    walls: list[float] = field(default_factory=list)

    def run(self, soc: float) -> BalancePoint | None:
        """One offline run from ``soc``, appended to ``points``; None if it did not complete."""
        t0 = time.perf_counter()
        res = run_cycle(replace(self.spec, soc_init=soc, realtime=False), None,
                        plant_config=self.plant_config, calibration=self.calibration,
                        calibration_path=self.calibration_path, out_dir=None)
        self.walls.append(round(time.perf_counter() - t0, 3))
        if not res.complete:
            return None
        self.points.append(_point(res.summary))
        return self.points[-1]


def find_balance(
    spec: RunSpec,
    plant_config: PlantConfig,
    calibration: Calibration,
    calibration_path: Path,
    *,
    tolerance: float = NEC_TOLERANCE,
    max_iterations: int = MAX_ITERATIONS,
) -> Balance:
    soc = plant_config.soc_init if spec.soc_init is None else spec.soc_init
    runs = _Runs(spec, plant_config, calibration, calibration_path)
    points = runs.points
    converged = False
    for _ in range(max_iterations):
        p = runs.run(soc)
        if p is None:
            break
        if abs(p.nec_share) <= tolerance:
            converged = True
            break
        nxt = min(max(p.soc_end, SOC_MIN), SOC_START_MAX)
        if any(abs(nxt - q.soc_start) < 1e-4 for q in points):
            break  # a fixed point or a cycle that is still not balanced: bisect, or report it
        soc = nxt
    if not converged:
        converged = _bisect(runs, tolerance)
    best = min(points, key=lambda q: abs(q.nec_share)) if points else None
    mpg0, extrapolated = mpg_at_zero_nec(tuple(points))
    return Balance(
        cycle=spec.cycle,
        strategy=spec.strategy,
        soc_start=best.soc_start if best else soc,
        points=tuple(points),
        mpg_at_zero_nec=mpg0,
        extrapolated=extrapolated,
        converged=converged,
        core=spec.core,
        run_wall_s=tuple(runs.walls),
    )


def _bisect(runs: _Runs, tolerance: float) -> bool:
    """Bisect the start SOC between the closest runs on either side of NEC = 0 (appending
    to ``runs.points``); True when a run lands within ``tolerance``."""
    points = runs.points
    for _ in range(MAX_BISECTIONS):
        pos = [p for p in points if math.isfinite(p.nec_j) and p.nec_j >= 0]
        neg = [p for p in points if math.isfinite(p.nec_j) and p.nec_j < 0]
        if not (pos and neg):
            return False
        a, b = min(pos, key=lambda p: p.nec_j), max(neg, key=lambda p: p.nec_j)
        soc = 0.5 * (a.soc_start + b.soc_start)
        if abs(a.soc_start - b.soc_start) < 2e-4:
            return False  # NEC jumps across zero here: the interpolation is what is left
        if any(q.soc_start == soc for q in points):
            # NEC is not monotone in the start SOC (RB's hysteresis): the midpoint landed
            # outside the bracket and the bracket did not move, so the (deterministic) run
            # would repeat one already made, and so would every one after it
            return False
        p = runs.run(soc)
        if p is None:
            return False
        if abs(p.nec_share) <= tolerance:
            return True
    return False


def balance_core(core: str, cal_hash: int, strategies: Iterable[str]) -> tuple[str, str | None]:
    """The core the balance's offline runs decide on, and why not the C core if not.

    The job's own core, except that a job on the Python core balances on the C core when it
    is built (or builds: ``make lib`` once, about 3 s, cached per user) for the job's
    calibration and has each strategy: the two are bit-exact on whole cycles
    (tests/controller/firmware), so the balanced start SOC is the same float, in half the
    time or less. No compiler, another calibration, a strategy it lacks: the Python core."""
    if core != "python":
        return core, None
    missing = sorted(set(strategies) - set(ccore.STRATEGY_IDS))
    if missing:
        return "python", f"the C core has no {', '.join(missing)}"
    try:
        c = ccore.load()
    except (ccore.CCoreError, OSError) as exc:  # OSError: a cache folder it cannot write
        return "python", str(exc)
    if c.calibration_crc32 != cal_hash:
        return "python", ccore.calibration_mismatch(c.path, c.calibration_crc32, cal_hash)
    return "c", None


def _find_balance_job(args: tuple[RunSpec, PlantConfig, Path]) -> Balance:
    spec, cfg, cal_path = args
    return find_balance(spec, cfg, Calibration.load(cal_path), cal_path)


def balance_workers(jobs: int, cpus: int | None = None) -> int:
    """Worker processes for ``jobs`` balances: one per job, up to twice the CPUs.

    The jobs are unequal (a 6-run HWFET RB bisection beside 2-run FTP-75 ones): with one
    worker per CPU the last long job runs alone on one CPU while the other idles. One per
    job lets the kernel share the CPUs until only the long pole is left (paper job, 2 CPUs:
    8.6-10.0 s against 9.4-10.8 s with 2 workers, 3 alternating pairs)."""
    cpus = cpus if cpus is not None else (os.cpu_count() or 1)
    return max(1, min(jobs, 2 * cpus))


def find_balances(
    specs: list[RunSpec], plant_config: PlantConfig, calibration_path: Path,
    workers: int | None = None,
) -> list[Balance]:
    """:func:`find_balance` for several runs, in parallel worker processes
    (:func:`balance_workers` of them unless ``workers`` says).

    Interrupted (SIGINT, SIGTERM, any error) the workers are terminated at once: the
    executor's own exit waits for the running jobs, which kept a SIGTERMed ``hil-run``
    alive 17 s. The workers ignore SIGINT; the parent decides for them. (An executor, not
    ``multiprocessing.Pool``: a worker that dies, e.g. out of memory, breaks it with an
    error instead of hanging the map forever.)"""
    jobs = [(s, plant_config, calibration_path) for s in specs]
    workers = balance_workers(len(jobs)) if workers is None else workers
    if workers <= 1 or len(jobs) == 1:
        return [_find_balance_job(j) for j in jobs]
    before = set(multiprocessing.active_children())
    with ProcessPoolExecutor(max_workers=workers, initializer=worker_ignores_signals) as pool:
        try:
            return list(pool.map(_find_balance_job, jobs))
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            for worker in set(multiprocessing.active_children()) - before:
                worker.terminate()
            raise
