"""sweep: SPEC.toml validation, and a few small runs on a local Dask cluster."""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import pytest

from hil_runner.commands.sweep import add_sweep_parser
from hil_runner.optimum.sweep import SweepSpecError, jobs_from_dict, load_spec

SPEC = """
[sweep]
cycles = ["ftp75"]
strategies = ["rb", "ecms"]
duration_s = 20

[parameters]
s_factor = [0.9, 1.1]
mass_kg = [1600.0]
battery_strings = [2]
"""


def test_jobs_are_the_product() -> None:
    jobs = jobs_from_dict(
        {
            "sweep": {"cycles": ["ftp75", "hwfet"], "strategies": ["rb", "ecms"]},
            "parameters": {"s_factor": [0.9, 1.0, 1.1], "mass_kg": [1500, 1600]},
        }
    )
    # rb ignores s_factor: 2 cycles x 2 masses x (1 rb + 3 ecms)
    assert len(jobs) == 16


@pytest.mark.parametrize("data, word", [
    ({"sweep": {"cycles": ["ftp75"], "strategies": ["rb"], "colour": 1}}, "sweep.'colour'"),
    ({"sweep": {"cycles": ["ftp75"], "strategies": ["rb"]}, "parameters": {"mass": [1]}},
     "parameters.'mass'"),
    ({"sweeps": {}}, "'sweeps'"),
    ({"sweep": {"cycles": ["ftp75"], "strategies": ["fuzzy"]}}, "fuzzy"),
    ({"sweep": {"cycles": ["ftp75"]}}, "needs cycles and strategies"),
])  # fmt: skip
def test_bad_spec_is_one_line_error(data: dict, word: str) -> None:
    with pytest.raises(SweepSpecError) as ei:
        jobs_from_dict(data, "x.toml")
    msg = str(ei.value)
    assert word in msg and "x.toml" in msg and "\n" not in msg


def test_sweep_on_local_cluster_collects_a_table(tmp_path: Path) -> None:
    pytest.importorskip("dask.distributed")
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC, encoding="utf-8")
    assert len(load_spec(spec)) == 3
    parser = argparse.ArgumentParser()
    add_sweep_parser(parser.add_subparsers(dest="command"))
    out = tmp_path / "sweep.csv"
    args = parser.parse_args(["sweep", str(spec), "--out", str(out), "--quiet"])
    assert args.func(args) == 0
    rows = list(csv.DictReader(out.open()))
    assert [(r["strategy"], r["s_factor"]) for r in rows] == [
        ("rb", "1.0"),
        ("ecms", "0.9"),
        ("ecms", "1.1"),
    ]
    assert all(r["error"] == "" and 0.4 <= float(r["soc_end"]) <= 0.6 for r in rows)
