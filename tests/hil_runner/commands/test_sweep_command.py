"""hil-run sweep: a few small runs on a local Dask cluster, collected into one table."""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import pytest

from hil_runner.commands.sweep import add_sweep_parser
from hil_runner.optimum.sweep import load_spec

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
