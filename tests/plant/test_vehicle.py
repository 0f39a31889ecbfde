"""Road load (eqs 1-4), equivalent mass (eq 17), backward step and its inverse."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plant.config import PlantConfig, TransmissionParams, VehicleParams
from plant.cycles import load_cycle
from plant.vehicle import VehicleModel, cycle_demand, equivalent_mass_kg, road_load_n

VP = VehicleParams()
TP = TransmissionParams()


def test_road_load_terms() -> None:
    f_r, f_w, f_g = road_load_n(20.0, 0.0, VP)
    assert float(f_r) == pytest.approx(0.01 * 1600 * 9.81)
    assert float(f_w) == pytest.approx(0.5 * 1.29 * 2.642 * 0.386 * 400)
    assert float(f_g) == 0.0
    f_r, _, f_g = road_load_n(10.0, 0.05, VP)
    a = math.atan(0.05)
    assert float(f_r) == pytest.approx(0.01 * 1600 * 9.81 * math.cos(a))
    assert float(f_g) == pytest.approx(1600 * 9.81 * math.sin(a))


def test_rolling_resistance_only_while_moving() -> None:
    f_r, f_w, f_g = road_load_n(np.array([0.0, 0.0, 1e-6]), np.array([0.0, 0.1, 0.0]), VP)
    assert f_r[0] == 0.0 and f_w[0] == 0.0 and f_g[1] == 0.0  # standing: brakes hold, also uphill
    assert f_r[2] > 0.0
    s = VehicleModel(VP, TP).step(0.0, 0.0, 0.1, 0.1)
    assert s.out_torque_nm == 0.0 and s.out_speed_radps == 0.0


def test_equivalent_mass_includes_wheels_and_output_shaft() -> None:
    m = equivalent_mass_kg(VP, TP)
    assert m == pytest.approx(1600 + 3.26 / 0.352**2 + 0.005 * 9 / 0.352**2)


def test_backward_step_uses_mean_speed_and_finite_difference() -> None:
    vm = VehicleModel(VP, TP)
    s = vm.step(10.0, 11.0, 0.0, 0.1)
    assert s.v_mean_mps == 10.5 and s.accel_mps2 == pytest.approx(10.0)
    f = 0.01 * 1600 * 9.81 + 0.5 * 1.29 * 2.642 * 0.386 * 10.5**2 + vm.m_eq_kg * 10.0
    assert s.out_torque_nm == pytest.approx(f * 0.352 / 3.0)
    assert s.out_speed_radps == pytest.approx(10.5 * 3.0 / 0.352)


@settings(max_examples=300, deadline=None)
@given(st.floats(0.0, 40.0), st.floats(0.5, 40.0), st.floats(-0.08, 0.08))
def test_end_speed_for_force_inverts_the_step(v0: float, v1: float, grade: float) -> None:
    vm = VehicleModel(VP, TP)
    s = vm.step(v0, v1, grade, 0.1)
    f = s.out_torque_nm * vm.kf / vm.r
    assert vm.end_speed_for_force(v0, f, grade, 0.1) == pytest.approx(v1, abs=1e-9)


def test_cycle_demand_matches_scalar_steps() -> None:
    cfg = PlantConfig.default()
    c = load_cycle("hwfet", dt_s=0.1)
    d = cycle_demand(c, cfg)
    vm = VehicleModel(cfg.vehicle, cfg.transmission)
    for k in (0, 30, 1000, 5000, c.n_steps - 1):
        s = vm.step(c.speed_mps[k], c.speed_mps[k + 1], 0.0, 0.1)
        assert d.out_torque_nm[k] == pytest.approx(s.out_torque_nm, abs=1e-9)
        assert d.out_speed_radps[k] == pytest.approx(s.out_speed_radps)
    e = d.road_load_energy_j()
    assert e["total_j"] == pytest.approx(e["rolling_j"] + e["aero_j"] + e["grade_j"])
    assert e["grade_j"] == 0.0
    # the kinetic energy term over a cycle that starts and ends at rest is zero
    assert float(np.sum(d.inertial_n * d.v_mean_mps) * 0.1) == pytest.approx(0.0, abs=1e-6)
