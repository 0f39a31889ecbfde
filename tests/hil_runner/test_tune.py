"""tune: brentq on the ECMS equivalence factor gives a charge-balanced run."""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import pytest

from hil_runner.calibrate import build_calibration
from hil_runner.tune import TUNE_TOLERANCE, add_tune_parser, scaled, tune
from plant.config import PlantConfig


def test_scaled_scales_both_factors() -> None:
    cal = build_calibration(PlantConfig.default())
    s = scaled(cal, 1.5)
    assert s.ecms.s_dis == pytest.approx(1.5 * cal.ecms.s_dis)
    assert s.ecms.s_chg == pytest.approx(1.5 * cal.ecms.s_chg)
    assert s.hash != cal.hash


def test_tune_converges_on_a_short_cycle() -> None:
    res = tune("ftp75", duration_s=100.0)
    assert res.converged
    assert abs(res.nec_share) <= TUNE_TOLERANCE
    assert res.evaluations <= 25
    factors = [r["factor"] for r in res.curve]
    assert factors == sorted(factors)
    # nec_share rises with the factor (the search relies on it)
    assert res.curve[0]["nec_share"] < 0 < res.curve[-1]["nec_share"]


def test_tune_cli_writes_curve(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    add_tune_parser(sub)
    args = parser.parse_args(["tune", "ftp75", "--duration-s", "100", "--out", str(tmp_path)])
    assert args.func(args) == 0
    rows = list(csv.DictReader((tmp_path / "tune_curve.csv").open()))
    assert len(rows) >= 3 and {"factor", "mpg", "nec_share"} <= set(rows[0])
    assert "charge-balanced" in capsys.readouterr().out
