"""``hil-run sweep SPEC.toml``: many offline runs on Dask, collected into one CSV table.

SPEC.toml (every key optional except ``cycles`` and ``strategies``; unknown keys are an
error naming the key and the file)::

    [sweep]
    cycles = ["ftp75", "hwfet"]
    strategies = ["rb", "ecms"]        # rb | ecms | aecms | dp
    duration_s = 300                   # only the first N seconds of each cycle
    soc_init = 0.5

    [parameters]                       # the product of all lists is run
    s_factor = [0.9, 1.0, 1.1]         # scales ecms.s_dis and ecms.s_chg (ECMS only)
    mass_kg = [1500.0, 1600.0]         # vehicle.mass_kg
    battery_strings = [2, 3]           # battery.strings_in_parallel (pack size)

Runs go to a local cluster by default (2 worker processes, 1 thread each, bound to
127.0.0.1, no dashboard) or to ``--scheduler tcp://HOST:PORT``; ``--serial`` runs them
one after another in this process (the baseline of the speed-up figure).
"""

from __future__ import annotations

import csv
import itertools
import tempfile
import time
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

SWEEP_KEYS = {"cycles", "strategies", "duration_s", "soc_init"}
PARAM_KEYS = {"s_factor", "mass_kg", "battery_strings"}
STRATEGIES = ("rb", "ecms", "aecms", "dp")
RESULT_COLUMNS = ("cycle", "strategy", "s_factor", "mass_kg", "battery_strings", "mpg",
                  "mpg_balanced", "fuel_kg", "soc_start", "soc_end", "nec_share",
                  "trace_misses", "wall_s", "error")  # fmt: skip


class SweepSpecError(ValueError):
    """A SPEC.toml that cannot be run (one line: file, key, problem)."""


@dataclass(frozen=True)
class Job:
    cycle: str
    strategy: str
    s_factor: float = 1.0
    mass_kg: float | None = None
    battery_strings: int | None = None
    duration_s: float | None = None
    soc_init: float | None = None


def load_spec(path: Path) -> list[Job]:
    """Read and validate SPEC.toml; returns the job list (product of the parameter lists)."""
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SweepSpecError(f"{path}: sweep spec not found") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise SweepSpecError(f"{path}: unreadable sweep spec ({exc})") from None
    return jobs_from_dict(data, str(path))


def _list(where: str, key: str, v: Any, kind: type | tuple[type, ...]) -> list[Any]:
    vals = v if isinstance(v, list) else [v]
    if not vals or any(isinstance(x, bool) or not isinstance(x, kind) for x in vals):
        raise SweepSpecError(f"{where}: {key} = {v!r}: must be a non-empty list of {kind}")
    return vals


def jobs_from_dict(data: dict[str, Any], where: str = "<spec>") -> list[Job]:
    for k in data:
        if k not in ("sweep", "parameters"):
            raise SweepSpecError(f"{where}: unknown key {k!r} (allowed: sweep, parameters)")
    sw = data.get("sweep")
    if not isinstance(sw, dict):
        raise SweepSpecError(f"{where}: missing [sweep] table")
    pr = data.get("parameters", {})
    if not isinstance(pr, dict):
        raise SweepSpecError(f"{where}: [parameters] must be a table")
    for k in sw:
        if k not in SWEEP_KEYS:
            raise SweepSpecError(f"{where}: unknown key sweep.{k!r} "
                                 f"(allowed: {', '.join(sorted(SWEEP_KEYS))})")  # fmt: skip
    for k in pr:
        if k not in PARAM_KEYS:
            raise SweepSpecError(f"{where}: unknown key parameters.{k!r} "
                                 f"(allowed: {', '.join(sorted(PARAM_KEYS))})")  # fmt: skip
    if "cycles" not in sw or "strategies" not in sw:
        raise SweepSpecError(f"{where}: [sweep] needs cycles and strategies")
    cycles = _list(where, "sweep.cycles", sw["cycles"], str)
    strategies = _list(where, "sweep.strategies", sw["strategies"], str)
    for s in strategies:
        if s not in STRATEGIES:
            raise SweepSpecError(f"{where}: sweep.strategies: {s!r} is not one of {STRATEGIES}")
    num = (int, float)
    dur = sw.get("duration_s")
    if dur is not None and (isinstance(dur, bool) or not isinstance(dur, num) or dur <= 0):
        raise SweepSpecError(f"{where}: sweep.duration_s = {dur!r}: must be a number > 0")
    soc = sw.get("soc_init")
    if soc is not None and (isinstance(soc, bool) or not isinstance(soc, num)
                            or not 0.0 <= soc <= 1.0):  # fmt: skip
        raise SweepSpecError(f"{where}: sweep.soc_init = {soc!r}: must be in [0, 1]")
    s_f = [float(x) for x in _list(where, "parameters.s_factor", pr.get("s_factor", [1.0]), num)]
    if any(x <= 0 for x in s_f):
        raise SweepSpecError(f"{where}: parameters.s_factor must be > 0")
    mass = pr.get("mass_kg")
    masses: list[float | None] = [None]
    if mass is not None:
        masses = [float(x) for x in _list(where, "parameters.mass_kg", mass, num)]
    bs = pr.get("battery_strings")
    strings = [None] if bs is None else _list(where, "parameters.battery_strings", bs, int)
    if any(x is not None and x < 1 for x in strings):
        raise SweepSpecError(f"{where}: parameters.battery_strings must be integers >= 1")
    jobs: list[Job] = []
    for c, s, m, b in itertools.product(cycles, strategies, masses, strings):
        for f in s_f if s == "ecms" else [1.0]:  # s_factor only changes ECMS
            jobs.append(Job(c, s, f, m, b, None if dur is None else float(dur),
                            None if soc is None else float(soc)))  # fmt: skip
    return jobs


def run_job(job: Job) -> dict[str, Any]:
    """One offline run (executed on a worker); never raises, errors go in the row."""
    from plant.config import PlantConfig

    from ..calibrate import build_calibration
    from ..loop.session import RunSpec, run_cycle
    from .tune import scaled

    t0 = time.perf_counter()
    row: dict[str, Any] = {"cycle": job.cycle, "strategy": job.strategy,
                           "s_factor": job.s_factor, "mass_kg": job.mass_kg,
                           "battery_strings": job.battery_strings, "error": None}  # fmt: skip
    try:
        cfg = PlantConfig.default()
        if job.mass_kg is not None:
            cfg = replace(cfg, vehicle=replace(cfg.vehicle, mass_kg=job.mass_kg))
        if job.battery_strings is not None:
            bat = replace(cfg.battery, strings_in_parallel=job.battery_strings)
            cfg = replace(cfg, battery=bat)
        if job.soc_init is not None:
            cfg = cfg.with_soc_init(job.soc_init)
        if job.strategy == "dp":
            from .dp import run_dp

            s = run_dp(job.cycle, cfg, duration_s=job.duration_s)
        else:
            cal = scaled(build_calibration(cfg), job.s_factor)
            with tempfile.TemporaryDirectory() as tmp:
                spec = RunSpec(job.cycle, job.strategy, duration_s=job.duration_s,
                               soc_init=cfg.soc_init)  # fmt: skip
                r = run_cycle(spec, None, plant_config=cfg, calibration=cal,
                              calibration_path=Path(tmp) / "cal.toml", out_dir=None)  # fmt: skip
            s = r.summary
            row["error"] = r.error
        for k in ("mpg", "mpg_balanced", "fuel_kg", "soc_start", "soc_end", "nec_share",
                  "trace_misses"):  # fmt: skip
            row[k] = s.get(k)
    except Exception as exc:  # a bad job must not take the sweep down
        row["error"] = f"{type(exc).__name__}: {exc}"
    row["wall_s"] = round(time.perf_counter() - t0, 3)
    return row


def run_serial(jobs: list[Job], progress: bool = True) -> list[dict[str, Any]]:
    from tqdm import tqdm

    return [run_job(j) for j in tqdm(jobs, disable=not progress, desc="sweep", unit="run")]


def run_dask(jobs: list[Job], scheduler: str | None = None, n_workers: int = 2,
             progress: bool = True) -> list[dict[str, Any]]:  # fmt: skip
    """Run ``jobs`` on a Dask cluster (local, loopback-only, by default); rows in job order."""
    from dask.distributed import Client, LocalCluster, as_completed
    from tqdm import tqdm

    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=None)  # fmt: skip
        client = Client(cluster)
    else:
        client = Client(scheduler)
    try:
        futures = client.map(run_job, jobs, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        rows: list[dict[str, Any] | None] = [None] * len(jobs)
        with tqdm(total=len(jobs), disable=not progress, desc="sweep", unit="run") as bar:
            for fut in as_completed(futures):
                rows[index[fut.key]] = fut.result()
                bar.update(1)
        return [r for r in rows if r is not None]
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def write_table(path: Path, rows: list[dict[str, Any]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=list(RESULT_COLUMNS))
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k) for k in RESULT_COLUMNS})
