"""The free DP pays for engine starts as the plant does (issue 20: a fair optimum)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil_runner.optimum.dp import DpGrid, StartCost, _stage_terms, build_tables, solve
from plant.components import load_components
from plant.config import RPM_TO_RADPS, PlantConfig
from plant.cycles import load_cycle
from plant.model import Command, Plant

DURATION_S = 60.0


def test_crank_steps_are_the_plants(cfg: PlantConfig) -> None:
    """The plant cranks a cold engine for exactly ``crank_steps`` steps (eng_cranking, no
    fuel), at the speed-rate limit from rest."""
    comps = load_components(cfg)
    sc = StartCost.of(cfg, comps.battery, np.array([5]), cfg.control_period_s, 300.0)
    cycle = load_cycle("hwfet", dt_s=cfg.control_period_s).truncated(20.0)
    plant = Plant(cfg, cycle, comps)
    for _ in range(50):  # up to speed in EV first, engine at rest
        plant.step(Command(False, 2, 0.0, 0.0))
    cranked = 0
    for _ in range(10):
        rec = plant.step(Command(True, 2, 1500.0, 50.0))
        if "eng_cranking" not in rec.events:
            break
        cranked += 1
        assert rec.fuel_rate_gps == 0.0
    assert cranked == sc.crank_steps == 3
    w = cfg.engine.min_running_speed_rpm * RPM_TO_RADPS
    assert sc.dsoc < 0.0
    assert -sc.dsoc * 300.0 * comps.battery.capacity_c == pytest.approx(
        0.5 * (cfg.transmission.engine_inertia_kgm2 + cfg.transmission.ring1_inertia_kgm2)
        * w * w)
    assert sc.fraction[0] == pytest.approx(3 / 5)


def test_a_decision_from_rest_costs_the_start(cfg: PlantConfig) -> None:
    comps = load_components(cfg)
    cycle = load_cycle("ftp75", dt_s=cfg.control_period_s).truncated(DURATION_S)
    tab = build_tables(cycle, cfg, DpGrid(), comps)
    st = int(np.flatnonzero(tab.feasible[:, 10:].any(axis=1))[5])
    d = np.flatnonzero(tab.feasible[st])
    on = tab.dec_on[d]
    w = np.full((1, tab.soc_nodes.size), 1.0 / tab.soc_nodes.size)
    ds = w @ tab.dsoc[st, d, :].astype(float).T
    fuel_run, ds_run = _stage_terms(tab, st, d, ds, w, True)
    fuel_rest, ds_rest = _stage_terms(tab, st, d, ds, w, False)
    assert np.array_equal(fuel_run, tab.fuel_g[st, d])
    # engine-off decisions: the same from rest; engine-on: less fuel (cranking), more charge
    assert np.array_equal(fuel_rest[~on], fuel_run[~on])
    assert np.all(fuel_rest[on] < fuel_run[on])
    f = tab.start.fraction[st]
    assert f > 0 and math.isclose(float(fuel_rest[on][0]), (1 - f) * float(fuel_run[on][0]))
    # the first crank_steps run as EV in the decision's base mode, and the crank energy is paid
    ev = (w @ tab.dsoc[st, :2, :].astype(float).T)[0]
    k = int(np.flatnonzero(on)[0])
    base = int(tab.dec_mode[d[k]]) - 1
    want = (1 - f) * ds_run[0, k] + f * ev[base] + tab.start.dsoc
    assert ds_rest[0, k] == pytest.approx(want, rel=1e-12)
    assert np.array_equal(ds_rest[0, ~on], ds_run[0, ~on])


def test_the_value_knows_whether_the_engine_runs(cfg: PlantConfig,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """With starts free the cost-to-go is the same from rest and running; with the plant's
    start cost it is higher from rest (interpolation of the value over SOC can make single
    grid points cheaper, so the typical point is judged)."""
    cycle = load_cycle("ftp75", dt_s=cfg.control_period_s).truncated(DURATION_S)
    grid = DpGrid(soc_points=51)
    sol = solve(cycle, cfg, grid)
    v = sol.value
    assert v.shape[1:3] == (2, 2)
    ok = (v[:-1, :, 0] < 1e4) & (v[:-1, :, 1] < 1e4)
    diff = v[:-1, :, 0][ok] - v[:-1, :, 1][ok]
    # the median point pays about one crank (~0.07 g of fuel for 1.1 kJ)
    assert np.median(diff) > 0.02 and np.mean(diff > -1e-9) > 0.8

    real = StartCost.of

    def free_start(*a: object, **kw: object) -> StartCost:
        sc = real(*a, **kw)  # type: ignore[arg-type]
        return StartCost(sc.crank_steps, 0.0, np.zeros_like(sc.fraction))

    monkeypatch.setattr(StartCost, "of", staticmethod(free_start))
    free = solve(cycle, cfg, grid).value
    assert np.array_equal(free[:, :, 0], free[:, :, 1])
