"""Component maps: scaling, lookups (clamping at edges), motor losses, battery root and limits."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plant.components import (
    BatteryPack,
    Components,
    load_battery,
    load_components,
    load_engine,
    load_motor,
)
from plant.config import BatteryParams, EngineParams, MotorParams, PlantConfig
from plant.errors import ComponentFileError
from plant.lookup import Table1D

RPM = math.pi / 30.0


# ------------------------------------------------------------------ engine


def test_engine_scaled_to_157_kw(components: Components) -> None:
    e = components.engine
    assert e.peak_power_w == pytest.approx(157e3, rel=2e-3)
    assert e.torque_axis_nm[0] == 0.0
    assert e.torque_axis_nm[1] == pytest.approx(15.6 * 157 / 95)
    assert e.max_torque_curve_nm.max() == pytest.approx(165.36 * 157 / 95)
    assert e.fuel_rate_gps_grid.shape == (e.speed_axis_rpm.size, e.torque_axis_nm.size)


def test_engine_fuel_rate_is_bsfc_times_power_at_nodes(components: Components) -> None:
    e = components.engine
    # Saturn map: 244.8 g/kWh at 2500 rpm, 124.8 N m (published torque row)
    t = 124.8 * 157 / 95
    p_kw = t * 2500 * RPM / 1000
    assert e.fuel_rate_gps(2500.0, t) == pytest.approx(244.8 * p_kw / 3600)
    assert e.bsfc_g_per_kwh(2500.0, t) == pytest.approx(244.8)
    assert e.brake_efficiency(2500.0, t) == pytest.approx(3600 / (244.8 * 42.6), rel=1e-9)


def test_engine_best_bsfc_is_plausible(components: Components) -> None:
    e = components.engine
    s, t = np.meshgrid(e.speed_axis_rpm, e.torque_axis_nm[1:], indexing="ij")
    assert np.nanmin(e.bsfc_g_per_kwh(s, t)) >= 225.0  # SPEC 7: port-injected SI floor


def test_engine_zero_torque_row_is_willans_idle(components: Components) -> None:
    e = components.engine
    f = e.fuel_rate_gps_grid
    t = e.torque_axis_nm
    expect = f[:, 1] - (f[:, 2] - f[:, 1]) * t[1] / (t[2] - t[1])
    np.testing.assert_allclose(f[:, 0], np.maximum(expect, 0.0))
    assert np.all(f[:, 0] > 0)  # an idling engine burns fuel
    assert np.all(np.diff(f, axis=1) >= 0)  # more torque, never less fuel


def test_engine_lookups_clamp_at_and_beyond_edges(components: Components) -> None:
    e = components.engine
    top = e.torque_axis_nm[-1]
    assert e.fuel_rate_gps(6000.0, top) == pytest.approx(e.fuel_rate_gps_grid[-1, -1])
    assert e.fuel_rate_gps(9000.0, 1e4) == pytest.approx(e.fuel_rate_gps_grid[-1, -1])
    assert e.fuel_rate_gps(100.0, -5.0) == pytest.approx(e.fuel_rate_gps_grid[0, 0])
    assert e.max_torque_nm(8000.0) == pytest.approx(e.max_torque_curve_nm[-1])
    assert e.max_torque_nm(0.0) == pytest.approx(e.max_torque_curve_nm[0])
    assert e.fuel_lookup.at(9000 * RPM, 1e4) == pytest.approx(e.fuel_rate_gps_grid[-1, -1])


def test_engine_vectorised_matches_scalar(components: Components) -> None:
    e = components.engine
    s = np.linspace(500, 6500, 37)
    t = np.linspace(-10, 300, 37)
    vec = e.fuel_rate_gps(s, t)
    sca = [e.fuel_lookup.at(a * RPM, max(b, 0.0)) for a, b in zip(s, t, strict=True)]
    np.testing.assert_allclose(vec, sca, rtol=1e-12)


# ------------------------------------------------------------------ motor


def test_motor_scaled_to_60_kw_and_10000_rpm(components: Components) -> None:
    m = components.motor
    assert m.peak_power_w == pytest.approx(60e3, rel=1e-6)
    assert m.speed_axis_rpm[-1] == pytest.approx(10000.0)
    assert m.torque_scale == pytest.approx(60e3 / (3750 * 148 * RPM * 2.5), rel=1e-6)
    assert m.max_torque_nm(0.0) == pytest.approx(340 * m.torque_scale)
    assert m.max_torque_nm(10001.0) == 0.0 and m.max_torque_at(10001 * RPM) == 0.0


def test_motoring_power_is_eq18_with_inverter(components: Components) -> None:
    m = components.motor
    assert m.params.power_model == "eq18"  # the default
    # an interior grid node: 2500 rpm (1000 file rpm), torque row 100 (file N m)
    s, t = 1000 * 2.5, 100 * m.torque_scale
    eta = 0.871
    p_mech = s * RPM * t
    assert m.efficiency(s, t) == pytest.approx(eta)
    e = m.inverter_efficiency  # default 1.0: the PM58 map includes its controller
    assert e == pytest.approx(1.0)
    assert m.elec_power_w(s, t) == pytest.approx(p_mech / eta / e)
    p_dc, loss, inv = m.power_at(s * RPM, t)
    assert p_dc == pytest.approx(p_mech / eta / e)
    assert loss == pytest.approx(p_mech * (1 / eta - 1))
    assert inv == pytest.approx(p_dc - p_mech - loss)


def test_eq18_generating_multiplies_by_eta(components: Components) -> None:
    m = components.motor
    s, t = 1000 * 2.5, 100 * m.torque_scale
    eta = 0.871
    p_mech = s * RPM * t
    assert m.elec_power_w(s, -t) == pytest.approx(-p_mech * eta)
    assert m.elec_power_w(-s, t) == pytest.approx(-p_mech * eta)
    assert m.efficiency(s, -t) == pytest.approx(eta)
    p_dc, loss, _ = m.power_at(s * RPM, -t)
    assert p_dc == pytest.approx(-p_mech * eta)
    assert loss == pytest.approx(p_mech * (1 - eta))


@settings(max_examples=200, deadline=None)
@given(st.floats(-10500, 10500), st.floats(-200, 200))
def test_eq18_zero_torque_draws_nothing_and_losses_are_positive(
    speed: float, torque: float
) -> None:
    m = _MOTOR
    assert m.elec_power_w(speed, 0.0) == 0.0 and m.power_at(speed * RPM, 0.0) == (0.0, 0.0, 0.0)
    assert m.elec_power_w(0.0, torque) == 0.0
    p_mech = speed * RPM * torque
    p_dc = float(m.elec_power_w(speed, torque))
    assert p_dc >= p_mech - 1e-9  # never more out than in
    assert m.power_at(speed * RPM, torque)[0] == pytest.approx(p_dc, abs=1e-9)
    assert float(m.machine_loss_w(speed, torque)) == pytest.approx(p_dc - p_mech, abs=1e-9)
    if p_mech != 0.0:  # the efficiency is the map's, the same magnitude in each quadrant
        eta = float(m.efficiency(abs(speed), abs(torque)))
        assert abs(p_dc) == pytest.approx(abs(p_mech) * (1 / eta if p_mech > 0 else eta))


def test_eq18_placeholders_never_enter_the_lookup(components: Components) -> None:
    m = components.motor
    eta = m.eta_grid
    assert eta.min() > 0.5  # the file's 0.3 placeholders are all replaced
    np.testing.assert_allclose(eta[:, 0], eta[:, 1])
    np.testing.assert_allclose(eta[0, :], eta[1, :])
    np.testing.assert_allclose(eta[-1, :], eta[-2, :])
    np.testing.assert_allclose(eta[1:-1, 1:], m.efficiency_grid[1:-1, 1:])  # data kept


def test_unknown_motor_power_model_is_rejected() -> None:
    from plant.config import ConfigError

    with pytest.raises(ConfigError, match="motor.power_model = 'eq17'.*'eq18'"):
        MotorParams(power_model="eq17")


@settings(max_examples=200, deadline=None)
@given(st.floats(0, 10500), st.floats(0, 200))
def test_advisor_generating_has_same_loss_as_motoring(speed: float, torque: float) -> None:
    m = _ADVISOR
    lm = m.machine_loss_w(speed, torque)
    for s, t in ((speed, -torque), (-speed, torque), (-speed, -torque)):
        assert m.machine_loss_w(s, t) == pytest.approx(lm)
    # electrical power: mechanical + the same loss, then the inverter
    p_ac = -speed * RPM * torque + lm
    e = m.inverter_efficiency
    expect = p_ac / e if p_ac > 0 else p_ac * e
    assert m.elec_power_w(speed, -torque) == pytest.approx(expect, abs=1e-9)
    assert m.power_at(speed * RPM, -torque)[0] == pytest.approx(expect, abs=1e-9)


def test_advisor_motor_loss_grid_follows_advisor() -> None:
    m = _ADVISOR
    loss = m.loss_grid_w
    np.testing.assert_allclose(loss[1:, 0], loss[1:, 1])  # zero torque = lowest positive torque
    np.testing.assert_allclose(loss[0, 1:], loss[1, 1:])  # zero speed = lowest positive speed
    assert loss[0, 0] == 0.0
    np.testing.assert_allclose(loss[-1, :], loss[-2, :])  # 4000 rpm file row: no torque there
    assert m.machine_loss_w(0.0, 0.0) == 0.0  # at rest and unloaded: nothing drawn
    assert m.machine_loss_w(1e-6, 1e-6) < 1e-3  # ... and losses fade continuously towards rest
    assert m.machine_loss_w(0.0, 50.0) > 0.0  # stalled with torque: copper loss
    assert m.machine_loss_w(5000.0, 0.0) > 0.0  # spinning unloaded: no-load loss
    # generating recovers |T w| (2 - 1/eta), less than eq 18's |T w| eta
    s, t = 1000 * 2.5, 100 * m.torque_scale
    p_mech, eta = s * RPM * t, 0.871
    assert m.elec_power_w(s, -t) == pytest.approx(-p_mech * (2 - 1 / eta))


def test_motor_lookups_clamp_beyond_edges() -> None:
    m, a = _MOTOR, _ADVISOR
    top_t, top_s = m.torque_axis_nm[-1], m.speed_axis_rpm[-1]
    assert m.efficiency(20000.0, 5 * top_t) == pytest.approx(m.eta_grid[-1, -1])  # eq 18: eta
    assert a.machine_loss_w(top_s, top_t) == pytest.approx(a.loss_grid_w[-1, -1])  # ADVISOR: loss
    assert a.machine_loss_w(20000.0, 5 * top_t) == pytest.approx(a.loss_grid_w[-1, -1])
    for x in (m, a):
        assert x.max_torque_nm(-3000.0) == pytest.approx(x.max_torque_nm(3000.0))


# ------------------------------------------------------------------ battery


def test_pack_scaling(components: Components) -> None:
    b = components.battery
    assert b.nominal_voltage_v == pytest.approx(40 * 7.6909)
    assert b.capacity_ah == 18.0
    assert b.r_dis_ohm[5] == pytest.approx(40 * 0.0268 / 3)
    assert b.r_chg_ohm[5] == pytest.approx(40 * 0.0196 / 3)
    assert 5.4e3 < b.energy_capacity_wh < 5.7e3  # about 5.5 kWh (docs/model.md)


def _max_power_w(b: BatteryPack, soc: np.ndarray, r: Table1D) -> np.ndarray:
    voc = b.open_circuit_voltage_v(soc)
    return np.asarray(voc * voc / (4.0 * r(soc)))


_WINDOW = np.linspace(0.4, 0.6, 201)  # finer than the 0.1 breakpoints: covers every segment


def test_default_pack_reaches_60_kw_over_the_whole_soc_window(components: Components) -> None:
    """Section 3.3: +-60 kW. Voc^2/(4R) clears it everywhere in 0.4-0.6, both directions,
    so the eq (28) clamp at 60 kW is the limit that binds."""
    b = components.battery
    assert float(np.min(_max_power_w(b, _WINDOW, b.r_dis_lookup))) > 63e3  # 63.8 kW at 0.4
    assert float(np.min(_max_power_w(b, _WINDOW, b.r_chg_lookup))) > 88e3
    assert np.all(b.discharge_power_limit_w(_WINDOW) == 60e3)
    assert all(b.power_limits_at(float(s)) == (-60e3, 60e3) for s in _WINDOW)


def test_preset_nimh6_40s2p_keeps_the_old_44_kw_pack() -> None:
    b = load_components(PlantConfig.preset("nimh6_40s2p")).battery
    assert b.capacity_ah == 12.0
    p_dis = _max_power_w(b, _WINDOW, b.r_dis_lookup)
    assert float(np.min(p_dis)) == pytest.approx(42.5e3, abs=0.1e3)  # at SOC 0.4
    assert float(np.max(p_dis)) == pytest.approx(44.4e3, abs=0.1e3)
    assert float(b.discharge_power_limit_w(0.5)) == pytest.approx(44.1e3, abs=0.1e3)


def test_current_root_goes_to_zero_with_power(components: Components) -> None:
    b = components.battery
    voc = b.nominal_voltage_v
    for p in (1e-9, 1e-3, 1.0, -1e-9, -1.0):
        i = float(b.current_a(p, 0.5))
        assert i == pytest.approx(p / voc, rel=1e-5)
        assert math.copysign(1, i) == math.copysign(1, p)
    assert float(b.current_a(0.0, 0.5)) == 0.0
    assert b.current_at(0.0, 0.5)[0] == 0.0


@settings(max_examples=300, deadline=None)
@given(st.floats(-60e3, 60e3), st.floats(0.0, 1.0))
def test_current_satisfies_eq19_and_is_the_small_root(p: float, soc: float) -> None:
    b = _BATT
    i, voc, r = b.current_at(p, soc)
    p_lim = voc * voc / (4 * r)
    if p <= p_lim:
        assert voc * i - r * i * i == pytest.approx(p, abs=1e-6 * max(1.0, abs(p)))
        assert abs(i) <= voc / (2 * r) + 1e-9  # the root on the physical branch
    # vectorised path: same root (loose only near the sqrt singularity at maximum power)
    assert float(b.current_a(p, soc)) == pytest.approx(i, rel=1e-6, abs=1e-9)


def test_stable_form_beats_naive_at_tiny_power(components: Components) -> None:
    b = components.battery
    voc, r, p = b.nominal_voltage_v, float(b.r_dis_ohm[5]), 1e-7
    naive = (voc - math.sqrt(voc * voc - 4 * r * p)) / (2 * r)
    stable = float(b.current_a(p, 0.5))
    assert stable == pytest.approx(p / voc, rel=1e-9)
    assert abs(naive - p / voc) > abs(stable - p / voc)


def test_power_limits(components: Components) -> None:
    b = components.battery
    voc, r = b.voc_lookup.at(0.5), b.r_dis_lookup.at(0.5)
    assert float(b.discharge_power_limit_w(0.5)) == pytest.approx(min(60e3, voc * voc / (4 * r)))
    # at SOC 0.05 (below the window) Voc^2/4R binds for this pack: 41.7 kW at SOC 0
    voc_lo, r_lo = b.voc_lookup.at(0.05), b.r_dis_lookup.at(0.05)
    assert voc_lo * voc_lo / (4 * r_lo) < 60e3
    assert b.power_limits_at(0.05) == (pytest.approx(-60e3), pytest.approx(voc_lo**2 / (4 * r_lo)))
    assert b.power_limits_at(0.0)[1] == 0.0 and b.power_limits_at(1.0)[0] == 0.0
    # beyond the limit the current stays at the maximum-power current
    assert float(b.current_a(1e9, 0.5)) == pytest.approx(voc / (2 * r))


def test_battery_lookups_clamp(components: Components) -> None:
    b = components.battery
    assert float(b.open_circuit_voltage_v(-0.2)) == pytest.approx(b.voc_v[0])
    assert float(b.open_circuit_voltage_v(1.3)) == pytest.approx(b.voc_v[-1])
    assert b.voc_lookup.at(1.0) == pytest.approx(b.voc_v[-1])


def test_chemical_energy_is_integral_of_voc(components: Components) -> None:
    b = components.battery
    s = np.linspace(0.4, 0.6, 2001)
    num = np.trapezoid(b.open_circuit_voltage_v(s), s) * b.capacity_c
    assert float(b.chemical_energy_j(0.6) - b.chemical_energy_j(0.4)) == pytest.approx(
        num, rel=1e-6
    )


def test_battery_efficiency_eq24(components: Components) -> None:
    b = components.battery
    assert float(b.efficiency(20e3, 0.5)) < 1.0
    assert float(b.efficiency(-20e3, 0.5)) < 1.0
    assert float(b.efficiency(0.0, 0.5)) == 1.0


# ------------------------------------------------------------------ bad files


def _write(tmp_path: Path, name: str, text: str) -> Path:
    f = tmp_path / name
    f.write_text(text)
    return f


def test_bad_component_files(tmp_path: Path, data_path: Callable[[str], Path]) -> None:
    f = _write(tmp_path, "e.csv", "speed_rpm,torque_nm\n1000,10\n")
    with pytest.raises(
        ComponentFileError, match=r"e\.csv, line 1: missing column 'bsfc_g_per_kwh'"
    ):
        load_engine(EngineParams(fuel_map_file=f))
    rows = data_path("components/engine_si95_bsfc.csv").read_text().splitlines()
    f = _write(tmp_path, "holes.csv", "\n".join(rows[:-1]) + "\n")
    with pytest.raises(ComponentFileError, match="not a full grid"):
        load_engine(EngineParams(fuel_map_file=f))
    f = _write(tmp_path, "dup.csv", "\n".join(rows + rows[-1:]) + "\n")
    with pytest.raises(ComponentFileError, match=rf"line {len(rows) + 1}: duplicate point"):
        load_engine(EngineParams(fuel_map_file=f))
    f = _write(
        tmp_path, "m.csv", "speed_rpm,torque_nm,efficiency\n0,0,0.5\n0,1,1.2\n1,0,0.5\n1,1,0.5\n"
    )
    with pytest.raises(ComponentFileError, match="line 3: efficiency is 1.2"):
        load_motor(MotorParams(efficiency_file=f))
    f = _write(tmp_path, "t.csv", "speed_rpm,max_torque_nm\n0,10\n0,10\n")
    with pytest.raises(
        ComponentFileError, match="line 3: speed_rpm 0 after 0, must strictly increase"
    ):
        load_motor(MotorParams(max_torque_file=f))
    f = _write(
        tmp_path, "b.csv", "soc,voc_v,r_discharge_ohm,r_charge_ohm\n0,7,0.02,0.02\n1,8,-0.1,0.02\n"
    )
    with pytest.raises(ComponentFileError, match="line 3: r_discharge_ohm is -0.1"):
        load_battery(BatteryParams(module_file=f))
    with pytest.raises(ComponentFileError, match="file not found"):
        load_battery(BatteryParams(module_file=tmp_path / "none.csv"))


_MOTOR, _BATT = load_motor(MotorParams()), load_battery(BatteryParams())
_ADVISOR = load_motor(MotorParams(power_model="advisor_loss_grid"))
