"""DP benchmark: charge-sustaining, within every limit, and no worse than RB or ECMS."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from hil_runner.calibrate import build_calibration
from hil_runner.loop.session import RunSpec, run_cycle
from hil_runner.optimum.balance import find_balance
from hil_runner.optimum.dp import DpGrid, run_dp
from plant.config import PlantConfig

DURATION_S = 300.0
SOC0 = 0.5  # = conftest.DP_SOC0, the cfg fixture's start SOC


@pytest.fixture(scope="module")
def dp_run(cfg: PlantConfig, tmp_path_factory: pytest.TempPathFactory) -> dict:
    out = tmp_path_factory.mktemp("dp")
    return run_dp("ftp75", cfg, DpGrid(), duration_s=DURATION_S, out_dir=out)


@pytest.fixture(scope="module")
def baseline(cfg: PlantConfig, tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    d = tmp_path_factory.mktemp("cal")
    cal = build_calibration(cfg)
    cal.save(d / "cal.toml")
    out = {}
    for strategy in ("rb", "ecms"):
        r = run_cycle(
            RunSpec("ftp75", strategy, duration_s=DURATION_S, soc_init=SOC0),
            None,
            plant_config=cfg,
            calibration=cal,
            calibration_path=d / "cal.toml",
            out_dir=None,
        )
        assert r.error is None
        out[strategy] = r.summary
    return out


def test_dp_is_charge_sustaining_and_within_limits(dp_run: dict) -> None:
    assert abs(dp_run["soc_end"] - SOC0) <= 0.002
    assert dp_run["trace_misses"] == 0
    assert all(v == 0 for v in dp_run["dp"]["limit_violations"].values()), dp_run["dp"]


def test_dp_writes_a_run_folder(dp_run: dict) -> None:
    run_dir = Path(dp_run["out_dir"])
    assert run_dir.name == "ftp75_dp"
    info = json.loads((run_dir / "run.json").read_text())
    for key in ("mpg", "soc_start", "soc_end", "nec_share", "strategy"):
        assert key in info
    ts = pd.read_csv(run_dir / "timeseries.csv")
    assert len(ts) == dp_run["steps_total"]
    assert {"soc", "fuel_g", "engine_speed_rpm", "batt_power_w", "exec_us"} <= set(ts.columns)


# RB's own run missed the trace at 192 s on the 40 x 2 pack (~44 kW, preset nimh6_40s2p: the
# battery hit its discharge limit); on the 60 kW default pack it is clean (issue 19)
@pytest.mark.parametrize("strategy", ["rb", "ecms"])
def test_dp_beats_strategy_at_equal_soc_start_and_end(
    cfg: PlantConfig, baseline: dict, strategy: str
) -> None:
    """DP solved for the strategy's own final SOC: same start and end, compare raw fuel."""
    ref = baseline[strategy]
    assert ref["trace_misses"] == 0
    s = run_dp("ftp75", cfg, DpGrid(), duration_s=DURATION_S, soc_target=ref["soc_end"])
    assert abs(s["soc_end"] - ref["soc_end"]) <= 0.002
    assert s["trace_misses"] == 0
    # charge the DP for any SOC it ends short of the strategy's end (fuel value ~1 kg/unit)
    short = max(0.0, ref["soc_end"] - s["soc_end"])
    assert s["fuel_kg"] + short * 1.0 <= ref["fuel_kg"], (s["fuel_kg"], short, ref["fuel_kg"])


def test_dp_mpg_beats_both_charge_balanced(
    cfg: PlantConfig, dp_run: dict, tmp_path_factory: pytest.TempPathFactory
) -> None:
    """DP >= ECMS >= RB, each charge-balanced (SOC-iterated, fuel interpolated to NEC = 0)."""
    d = tmp_path_factory.mktemp("bal")
    cal = build_calibration(cfg)
    cal.save(d / "cal.toml")
    mpg = {}
    for strategy in ("rb", "ecms"):
        spec = RunSpec("ftp75", strategy, duration_s=DURATION_S)
        b = find_balance(spec, cfg, cal, d / "cal.toml")
        assert b.mpg_at_zero_nec is not None, b
        mpg[strategy] = b.mpg_at_zero_nec
    assert dp_run["mpg"] >= mpg["ecms"] >= mpg["rb"], (dp_run["mpg"], mpg)


def test_refining_the_grid_changes_the_optimum_little(cfg: PlantConfig, dp_run: dict) -> None:
    coarse = run_dp("ftp75", cfg, DpGrid().coarsened(2), duration_s=DURATION_S)
    a, b = coarse["dp"]["fuel_predicted_g"], dp_run["dp"]["fuel_predicted_g"]
    assert b <= a * 1.005  # a finer grid is (nearly) never worse
    assert abs(a - b) / b < 0.02
    assert abs(coarse["mpg"] - dp_run["mpg"]) / dp_run["mpg"] < 0.03
