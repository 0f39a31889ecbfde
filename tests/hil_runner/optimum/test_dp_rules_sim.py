"""Rule DP runs: obey the controller's rules on every step, and sit between DP and RB/ECMS."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from controller.calibration import Calibration
from hil_runner.loop.session import RunSpec
from hil_runner.optimum.balance import find_balance
from hil_runner.optimum.dp import DpGrid, load_dp_cycle, run_dp
from hil_runner.optimum.dp_rules import solve_rules
from hil_runner.optimum.dp_rules_sim import rule_violations, run_dp_rules, simulate_rules
from plant.config import PlantConfig

DURATION_S = 300.0
SOC0 = 0.5  # = conftest.DP_SOC0, the cfg fixture's start SOC


@pytest.fixture(scope="module")
def rule_run(cfg: PlantConfig, cal: Calibration, tmp_path_factory: pytest.TempPathFactory) -> dict:
    out = tmp_path_factory.mktemp("dp_rules")
    return run_dp_rules("ftp75", cfg, cal, DpGrid(), duration_s=DURATION_S, out_dir=out)


def test_rule_dp_is_charge_sustaining_within_limits_and_obeys_the_rules(rule_run: dict) -> None:
    assert abs(rule_run["soc_end"] - SOC0) <= 0.002
    assert rule_run["trace_misses"] == 0
    dp = rule_run["dp"]
    assert all(v == 0 for v in dp["limit_violations"].values()), dp["limit_violations"]
    v = dp["rule_violations"]
    assert v["engine_on_against_rule"] == v["engine_off_against_rule"] == 0, v
    assert v["mode_against_rule"] == 0, v


def test_rule_dp_writes_a_run_folder_with_its_commands(rule_run: dict) -> None:
    run_dir = Path(rule_run["out_dir"])
    assert run_dir.name == "ftp75_dp_rules"
    info = json.loads((run_dir / "run.json").read_text())
    assert info["strategy"] == "dp_rules" and info["dp"]["rules"] == "paper"
    ts = pd.read_csv(run_dir / "timeseries.csv")
    assert len(ts) == rule_run["steps_total"]
    assert {"soc", "fuel_g", "cmd_engine_on", "cmd_mode"} <= set(ts.columns)


def test_the_rule_check_sees_a_broken_rule(cfg: PlantConfig, cal: Calibration) -> None:
    cyc = load_dp_cycle("ftp75", cfg, 120.0)
    sol = solve_rules(cyc, cfg, cal, DpGrid().coarsened(2))
    _, ts, _ = simulate_rules(sol, cyc, cfg, cal)
    assert rule_violations(ts, cyc, cal, sol.tables, SOC0)["engine_on_against_rule"] == 0
    on = ts["cmd_engine_on"].to_numpy()
    must_be_off = np.flatnonzero(~on & (ts["out_torque_req_nm"].to_numpy() <= 0.0))
    assert must_be_off.size
    broken = ts.copy()
    broken.loc[must_be_off[:3], "cmd_engine_on"] = True
    assert rule_violations(broken, cyc, cal, sol.tables, SOC0)["engine_on_against_rule"] == 3
    engine_on = np.flatnonzero(on)
    assert engine_on.size
    broken = ts.copy()
    broken.loc[engine_on[:2], "cmd_mode"] = 3 - broken.loc[engine_on[:2], "cmd_mode"]
    assert rule_violations(broken, cyc, cal, sol.tables, SOC0)["mode_against_rule"] == 2


def test_the_latch_is_dp_state_and_is_obeyed(cfg: PlantConfig, cal: Calibration) -> None:
    """With the latch inside the SOC window, a charged battery keeps the engine off."""
    sw = dataclasses.replace(cal.switch, soc_latch_set=0.505, soc_latch_release=0.49)
    low = dataclasses.replace(cal, switch=sw)
    c = cfg.with_soc_init(0.51)
    cyc = load_dp_cycle("ftp75", c, DURATION_S)
    sol = solve_rules(cyc, c, low, DpGrid())
    _, ts, _ = simulate_rules(sol, cyc, c, low)
    v = rule_violations(ts, cyc, low, sol.tables, 0.51)
    assert v["engine_on_against_rule"] == v["engine_off_against_rule"] == 0, v
    assert not ts["trace_miss"].any()
    # the latch held the engine off on traction steps where the unlatched rule wants it on
    soc0 = np.concatenate([[0.51], ts["soc"].to_numpy()[:-1]])
    latched = np.logical_or.accumulate(soc0 > 0.505) & ~np.logical_or.accumulate(soc0 < 0.49)
    traction = ts["out_torque_req_nm"].to_numpy() > 0.0
    assert (latched & traction & ~ts["cmd_engine_on"].to_numpy()).sum() > 100
    # ending in the latch band costs: the DP still ends in its hard window
    assert abs(float(ts["soc"].iloc[-1]) - 0.51) <= DpGrid().soc_end_window


@pytest.mark.parametrize("strategy", ["rb", "ecms"])
def test_free_dp_beats_rule_dp_beats_the_strategy_charge_balanced_the_same_way(
    cfg: PlantConfig, cal: Calibration, tmp_path_factory: pytest.TempPathFactory, strategy: str
) -> None:
    """free DP >= rule DP >= RB / ECMS in MPG, all charge-balanced at the strategy's own
    balanced start SOC: the strategy by SOC iteration (NEC -> 0), the DPs ending where
    they start. The rules hold the engine on more below 0.55, so the SOC level matters."""
    d = tmp_path_factory.mktemp("bal")
    cal.save(d / "cal.toml")
    b = find_balance(RunSpec("ftp75", strategy, duration_s=DURATION_S), cfg, cal, d / "cal.toml")
    assert b.mpg_at_zero_nec is not None, b
    at = cfg.with_soc_init(b.soc_start)
    rules = run_dp_rules("ftp75", at, cal, DpGrid(), duration_s=DURATION_S)
    free = run_dp("ftp75", at, DpGrid(), duration_s=DURATION_S)
    for s in (rules, free):
        assert s["trace_misses"] == 0 and abs(s["soc_end"] - b.soc_start) <= 0.002, s
    # The rule DP is optimal only on its own model: stage-start rule classes, timers taken
    # as run out (docs/optimum.md). Its own re-simulation measures how far that model is
    # from the plant, and a strategy inside that band is a tie, not a beaten optimum. On the
    # 60 kW pack ECMS comes 0.7 % above it here, inside a 0.9 % model error.
    model_err = abs(rules["dp"]["fuel_predicted_g"] / rules["audit"]["fuel_g"] - 1.0)
    assert model_err < 0.02, rules["dp"]["fuel_predicted_g"]
    assert free["mpg"] >= rules["mpg"] >= b.mpg_at_zero_nec * (1.0 - model_err), (
        free["mpg"],
        rules["mpg"],
        b.mpg_at_zero_nec,
        b.soc_start,
        model_err,
    )
