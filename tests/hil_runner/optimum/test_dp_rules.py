"""Rule DP tables: the SOC classes, the rule's mode sequence, the vectorised EV mode rule."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from controller.calibration import Calibration
from controller.mode import ev_mode
from hil_runner.optimum.dp import load_dp_cycle
from hil_runner.optimum.dp_rules import RuleDpError, ev_modes, rule_modes, soc_classes
from plant.config import PlantConfig
from plant.vehicle import cycle_demand


def test_soc_classes_split_at_the_rule_thresholds(cal: Calibration) -> None:
    soc = np.linspace(0.4, 0.6, 201)
    c = soc_classes(cal, soc)
    # the shipped thresholds: 0.45 (mode 1, < 20 km/h), 0.55 (20-40 km/h), 0.6 (>= 40 km/h)
    assert [round(float(s), 3) for s in c.reps] == [0.4, 0.45, 0.55, 0.6]
    assert c.ids[49] == 0 and c.ids[50] == 1 and c.ids[149] == 1 and c.ids[150] == 2
    assert c.class_of(cal, 0.5234, soc) == 1


def test_rule_modes_follow_table2_speed_with_hysteresis(cal: Calibration, cfg: PlantConfig) -> None:
    cyc = load_dp_cycle("hwfet", cfg, None)
    dem = cycle_demand(cyc, cfg)
    modes = rule_modes(cal, dem.out_torque_nm, dem.out_speed_radps)
    assert modes[0] == 1  # standstill: mode 1
    cruise = cyc.speed_mps[:-1] > 80 / 3.6
    assert (modes[cruise] == 2).mean() > 0.9  # the paper: mode 2 at the higher speeds
    shifts = np.flatnonzero(np.diff(modes) != 0)
    assert np.all(np.diff(shifts) * cal.control_period_s >= cal.mode.min_dwell_s - 1e-9)


def test_rule_modes_refuse_a_soc_dependent_table2_speed(cal: Calibration) -> None:
    rows = [list(r) for r in cal.rb.engine_speed_rpm]
    rows[3][0] += 100.0
    bad = dataclasses.replace(
        cal, rb=dataclasses.replace(cal.rb, engine_speed_rpm=tuple(tuple(r) for r in rows))
    )
    with pytest.raises(RuleDpError, match="engine_speed_rpm"):
        rule_modes(bad, np.zeros(3), np.zeros(3))


def test_ev_modes_is_the_controllers_ev_mode_vectorised() -> None:
    rng = np.random.default_rng(3)
    cases = list(itertools.product((1, 2), (False, True), (False, True), (False, True)))
    for engaged, ok1, ok2, sync in cases:
        p = rng.normal(0.0, 4000.0, size=(50, 2))
        ok = np.tile([ok1, ok2], (50, 1))
        got = ev_modes(np.full(50, engaged), p, ok, np.full(50, sync), 3000.0)
        want = [
            ev_mode((a, b), (0.0 if ok1 else 1.0, 0.0 if ok2 else 1.0), engaged, sync, True,
                    3000.0)
            for a, b in p
        ]  # fmt: skip
        assert got.tolist() == want, (engaged, ok1, ok2, sync)
