"""This tree's offline runs against another commit's: the same frames, time series and results?

    python benchmarks/offline_equal.py [COMMIT] [--duration-s 300]

COMMIT (default ``HEAD~1``) is exported with ``git archive`` into a temporary folder and run
from ``PYTHONPATH``, this tree likewise, the same ``hil-run cycle ... --bus offline`` commands
for both: ECMS and RB on the Python core, RB on the C core, RB with five kinds of faults.
Compared: ``can.log`` without its CTRL_DIAG frames and ``timeseries.csv`` without ``exec_us`` /
``deadline_miss`` (the controller's execution time is the one timing value in them), and
run.json's MPG, SOC, fuel, steps and fault counters (without the controller's ``overruns``,
steps over its execution budget: timing too, which a loaded host moves). Exit 1 if any
differs.

The tests compare the fast path with the reference path inside one tree
(``tests/hil_runner/loop/test_offline_fast.py``); this compares whole trees, e.g. a branch
with the commit it started from, for the changes both paths share (the controller node's
single decode, the tracker). Physics changes between the commits show up here, as they should.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CASES = (
    ("ecms", ["--core", "python"]),
    ("rb", ["--core", "python"]),
    ("rb", ["--core", "c"]),
    ("rb", ["--core", "python", "--seed", "7", *[a for f in ("drop", "corrupt", "dlc", "dup",
                                                              "replay")
                                                  for a in ("--fault", f"{f}=3%")]]),
)
DIAG = " 210#"  # CTRL_DIAG's id in the candump log
RESULTS = ("mpg", "soc_end", "fuel_kg", "steps_run", "faults", "complete", "error")


def _run(src: Path, out: Path, strategy: str, extra: list[str], duration_s: float) -> Path:
    env = {**os.environ, "PYTHONPATH": str(src)}
    exe = Path(sys.executable).with_name("hil-run")
    subprocess.run([str(exe), "cycle", "ftp75", "--bus", "offline", "--no-balance", "--quiet",
                    "--strategy", strategy, "--duration-s", str(duration_s), *extra,
                    "--out", str(out)], env=env, cwd=out.parent, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL, check=False)
    return out / f"ftp75_{strategy}"


def _files(run: Path) -> tuple[list[str], list[list[str]], dict[str, object]]:
    log = [line for line in (run / "can.log").read_text().splitlines() if DIAG not in line]
    rows = list(csv.reader((run / "timeseries.csv").open()))
    drop = {rows[0].index("exec_us"), rows[0].index("deadline_miss")}
    ts = [[v for i, v in enumerate(r) if i not in drop] for r in rows]
    info = json.loads((run / "run.json").read_text())
    controller = (info.get("faults") or {}).get("controller") or {}
    controller.pop("overruns", None)
    return log, ts, {k: info.get(k) for k in RESULTS}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("commit", nargs="?", default="HEAD~1")
    ap.add_argument("--duration-s", type=float, default=300.0)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="offline-equal-"))
    old = tmp / "old-tree"
    old.mkdir()
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.commit],
                             capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(old)], input=archive, check=True)
    bad = 0
    for i, (strategy, extra) in enumerate(CASES):
        a = _files(_run(old, tmp / f"old-{i}", strategy, extra, args.duration_s))
        b = _files(_run(ROOT, tmp / f"new-{i}", strategy, extra, args.duration_s))
        same = [x == y for x, y in zip(a, b, strict=True)]
        bad += not all(same)
        print(f"{strategy} {' '.join(extra)[:48]:48s} can.log {same[0]} ({len(b[0])} frames), "
              f"timeseries.csv {same[1]}, results {same[2]} (mpg {b[2]['mpg']})")
    print("equal" if not bad else f"{bad} case(s) differ (folders in {tmp})")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
