"""The free DP with the fixed gears: it uses them, stays in every limit, beats every strategy.

The plant with ``fixed_gears = true`` and the calibration built for it, 300 s from SOC 0.5.
HWFET (the gears' ground, mode 2 at a steady speed) shows the DP takes them. The comparison
runs on FTP-75 as test_dp.py's does: each strategy runs on the same plant and the DP is
solved for that run's own final SOC (same start and end, raw fuel). On the first 300 s of
HWFET the DP's stage model (0.5 s held decisions, quasi-static) loses to ECMS with and
without the gears alike (306.1 / 306.5 g vs 301.1 / 300.7 g), a limit of the DP grid, not of
the gears (docs/optimum.md).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pandas as pd
import pytest

from controller.calibration import Calibration
from hil_runner.calibrate import build_calibration
from hil_runner.loop.session import RunSpec, run_cycle
from hil_runner.optimum.dp import DpGrid, run_dp
from hil_runner.optimum.dp_rules_sim import run_dp_rules
from plant.config import PlantConfig

DURATION_S = 300.0
SOC0 = 0.5


@pytest.fixture(scope="module")
def gears_cfg(cfg: PlantConfig) -> PlantConfig:
    return dataclasses.replace(
        cfg, transmission=dataclasses.replace(cfg.transmission, fixed_gears=True))


@pytest.fixture(scope="module")
def gears_cal(gears_cfg: PlantConfig) -> Calibration:
    return build_calibration(gears_cfg)


@pytest.fixture(scope="module")
def strategy_runs(gears_cfg: PlantConfig, gears_cal: Calibration,
                  tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    d = tmp_path_factory.mktemp("gears-cal")
    gears_cal.save(d / "cal.toml")
    out = {}
    for strategy in ("rb", "ecms", "aecms"):
        r = run_cycle(RunSpec("ftp75", strategy, duration_s=DURATION_S, soc_init=SOC0), None,
                      plant_config=gears_cfg, calibration=gears_cal,
                      calibration_path=d / "cal.toml", out_dir=None)
        assert r.error is None
        out[strategy] = r.summary
    return out


def test_dp_with_gears_uses_them_within_every_limit(
        gears_cfg: PlantConfig, tmp_path_factory: pytest.TempPathFactory) -> None:
    s = run_dp("hwfet", gears_cfg, DpGrid(), duration_s=DURATION_S,
               out_dir=tmp_path_factory.mktemp("dp-gears"))
    assert all(v == 0 for v in s["dp"]["limit_violations"].values()), s["dp"]
    ts = pd.read_csv(Path(s["out_dir"]) / "timeseries.csv")
    assert (ts["mode"] >= 3).sum() > 100


@pytest.mark.parametrize("strategy", ["rb", "ecms", "aecms"])
def test_dp_with_gears_beats_strategy_at_equal_soc_start_and_end(
        gears_cfg: PlantConfig, strategy_runs: dict[str, dict], strategy: str) -> None:
    ref = strategy_runs[strategy]
    s = run_dp("ftp75", gears_cfg, DpGrid(), duration_s=DURATION_S, soc_target=ref["soc_end"])
    assert abs(s["soc_end"] - ref["soc_end"]) <= 0.002
    assert s["trace_misses"] == 0
    short = max(0.0, ref["soc_end"] - s["soc_end"])  # fuel value ~1 kg per unit SOC
    assert s["fuel_kg"] + short * 1.0 <= ref["fuel_kg"], (s["fuel_kg"], short, ref["fuel_kg"])


def test_rule_dp_with_gears_uses_them_and_keeps_the_rules(
        gears_cfg: PlantConfig, gears_cal: Calibration) -> None:
    s = run_dp_rules("hwfet", gears_cfg, gears_cal, DpGrid(), duration_s=DURATION_S)
    dp = s["dp"]
    assert all(v == 0 for v in dp["limit_violations"].values()), dp
    assert all(v == 0 for k, v in dp["rule_violations"].items() if k != "ev_override"), dp
    assert dp["fixed_gear_share_engine_on"] > 0.05, dp
