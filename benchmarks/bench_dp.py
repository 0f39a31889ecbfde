"""DP benchmark: FTP-75 at the default grid (and optionally the convergence ladder).

    python benchmarks/bench_dp.py                 # default grid: time, peak RSS, MPG
    python benchmarks/bench_dp.py --convergence   # coarse / default / 2x-finer grids
    python benchmarks/bench_dp.py --cycle hwfet --out runs/dp-bench

Targets (issue 8): <= 60 s and <= 2 GB on a 2-core machine for FTP-75 at the default grid.
Peak RSS is the process high-water mark (``resource.getrusage``), so each grid of the
convergence ladder runs in its own child process.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hil_runner.optimum.dp import DpGrid, run_dp  # noqa: E402
from plant.config import PlantConfig  # noqa: E402


def one(cycle: str, grid: DpGrid, out: Path | None) -> dict[str, object]:
    t0 = time.perf_counter()
    s = run_dp(cycle, PlantConfig.default(), grid, out_dir=out)
    wall = time.perf_counter() - t0
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    dp = s["dp"]
    return {
        "cycle": cycle,
        "grid": asdict(grid),
        "decisions": grid.decisions,
        "stages": dp["stages"],
        "wall_s": round(wall, 2),
        "solve_s": dp["solve_s"],
        "peak_rss_mb": round(rss_mb, 1),
        "mpg": s["mpg"],
        "mpg_balanced": s["mpg_balanced"],
        "fuel_plant_g": dp["fuel_plant_g"],
        "fuel_predicted_g": dp["fuel_predicted_g"],
        "soc_start": s["soc_start"],
        "soc_end": s["soc_end"],
        "nec_share": s["nec_share"],
        "trace_misses": s["trace_misses"],
        "limit_violations": dp["limit_violations"],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycle", default="ftp75")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--convergence", action="store_true")
    ap.add_argument("--grid-json", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.grid_json:
        r = one(a.cycle, DpGrid(**json.loads(a.grid_json)), a.out)
        print(json.dumps(r))
        return 0
    grids = [DpGrid()]
    if a.convergence:
        grids = [DpGrid().coarsened(2), DpGrid(), DpGrid().refined(2)]
    rows = []
    for g in grids:
        cmd = [sys.executable, __file__, "--cycle", a.cycle, "--grid-json", json.dumps(asdict(g))]
        if a.out is not None:
            cmd += ["--out", str(a.out)]
        res = subprocess.run(cmd, check=True, capture_output=True, text=True)
        rows.append(json.loads(res.stdout.strip().splitlines()[-1]))
    print(
        f"{'SOC pts':>7} {'speeds':>6} {'torques':>7} {'decisions':>9} {'stages':>6} "
        f"{'wall s':>7} {'peak MB':>8} {'MPG':>7} {'fuel g':>8} {'pred g':>8} "
        f"{'SOC end':>8} {'misses':>6}"
    )
    for r in rows:
        g = r["grid"]
        print(
            f"{g['soc_points']:>7} {g['speed_points']:>6} {g['torque_points']:>7} "
            f"{r['decisions']:>9} {r['stages']:>6} {r['wall_s']:>7.1f} {r['peak_rss_mb']:>8.0f} "
            f"{r['mpg']:>7.2f} {r['fuel_plant_g']:>8.1f} {r['fuel_predicted_g']:>8.1f} "
            f"{r['soc_end']:>8.4f} {r['trace_misses']:>6}"
        )
    print(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
