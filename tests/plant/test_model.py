"""The plant: the architecture contract, plant behaviours, full-cycle runs, the energy audit."""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from plant.config import BatteryParams, MotorParams, PlantConfig
from plant.cycles import Cycle, load_cycle
from plant.errors import CommandError, ConfigError, SimulationError
from plant.model import (
    SHIFT_SUPPLY_SHARE,
    TIME_SERIES_COLUMNS,
    Command,
    Demand,
    Measured,
    Plant,
    StepRecord,
)

RPM = math.pi / 30.0
ARCH = Path(__file__).resolve().parents[2] / "docs" / "architecture.md"
UDDS60 = load_cycle("udds", dt_s=0.1).truncated(60.0)


def _arch_columns() -> list[str]:
    text = ARCH.read_text(encoding="utf-8")
    block = text.split("Time-series columns", 1)[1].split("The runner adds", 1)[0]
    return re.findall(r"\b([a-z][a-z0-9_]*)\b", block.split(":", 1)[1].split("(events:", 1)[0])


def _plant(config: PlantConfig | None = None, cycle: Cycle = UDDS60) -> Plant:
    return Plant(config or PlantConfig.default(), cycle)


def _hold(plant: Plant, cmd: Command, steps: int | None = None) -> list[StepRecord]:
    out: list[StepRecord] = []
    while not plant.done and (steps is None or len(out) < steps):
        out.append(plant.step(cmd))
    return out


def _closes(plant: Plant, tol: float = 1e-5) -> None:
    a = plant.audit()
    assert abs(a.closure_error) < tol, a


# ------------------------------------------------------------------ the contract


def test_time_series_columns_are_exactly_the_architecture_list() -> None:
    assert list(TIME_SERIES_COLUMNS) == _arch_columns()
    assert [f.name for f in fields(StepRecord)] == list(TIME_SERIES_COLUMNS)


def test_dataclass_fields_match_the_contract() -> None:
    assert [f.name for f in fields(Command)] == [
        "engine_on",
        "mode",
        "engine_speed_rpm",
        "engine_torque_nm",
    ]
    assert [f.name for f in fields(Demand)] == [
        "step",
        "time_s",
        "out_torque_req_nm",
        "out_speed_radps",
        "veh_speed_mps",
        "accel_mps2",
    ]
    assert [f.name for f in fields(Measured)] == [
        "soc",
        "batt_voltage_v",
        "batt_current_a",
        "engine_on",
        "mode",
        "eng_speed_rpm",
        "eng_torque_nm",
        "veh_speed_mps",
        "mg1_speed_rpm",
        "mg2_speed_rpm",
        "friction_brake_torque_nm",
        "trace_miss",
    ]
    with pytest.raises(AttributeError):
        Command(True, 1, 0.0, 0.0).mode = 2  # type: ignore[misc]


def test_safe_command_and_lifecycle() -> None:
    assert Plant.safe_command() == Command(False, 1, 0.0, 0.0)
    p = _plant(cycle=UDDS60.truncated(1.0))
    assert p.n_steps == 10 and not p.done
    m0 = p.measured()
    assert m0.soc == 0.5 and m0.mode == 1 and not m0.engine_on and m0.batt_current_a == 0.0
    assert m0.batt_voltage_v == pytest.approx(p.components.battery.voc_lookup.at(0.5))
    assert p.results().columns.tolist() == list(TIME_SERIES_COLUMNS) and len(p.results()) == 0
    d = p.demand()
    assert d.step == 0 and d.time_s == 0.0
    _hold(p, Plant.safe_command())
    assert p.done and p.step_index == 10
    with pytest.raises(SimulationError):
        p.step(Plant.safe_command())
    with pytest.raises(SimulationError):
        p.demand()
    df = p.results()
    assert len(df) == 10 and df["step"].tolist() == list(range(10))
    assert df["engine_on"].dtype == bool and df["trace_miss"].dtype == bool


@pytest.mark.parametrize(
    "cmd",
    [
        Command(True, 3, 1000.0, 10.0),
        Command(True, 0, 1000.0, 10.0),
        Command(True, 1, math.nan, 10.0),
        Command(True, 1, 1000.0, math.inf),
    ],
)
def test_invalid_command_rejected(cmd: Command) -> None:
    with pytest.raises(CommandError):
        _plant().step(cmd)


def test_cycle_period_must_match_control_period() -> None:
    with pytest.raises(ConfigError, match="control_period_s"):
        Plant(PlantConfig.default(), load_cycle("udds", dt_s=0.2))


def test_last_row_is_the_last_record_in_column_order() -> None:
    """The row the runner streams: each step's record, field for field and type for type."""
    from operator import attrgetter

    p = _plant()
    row_of = attrgetter(*TIME_SERIES_COLUMNS)
    assert p.last_row == ()
    for k in range(500):  # standing, then driving with the engine on
        rec = p.step(Plant.safe_command() if k < 250 else Command(True, 1, 1200.0, 50.0))
        assert p.last_row == row_of(rec), k
        assert [type(v) for v in p.last_row] == [type(v) for v in row_of(rec)], k
    assert p.last_row[0] == p.step_index - 1


def test_measured_reports_the_previous_step() -> None:
    p = _plant()
    _hold(p, Plant.safe_command(), 200)  # into the first acceleration (UDDS starts at 20 s)
    rec = p.step(Command(True, 1, 1200.0, 50.0))
    m = p.measured()
    assert m.eng_torque_nm == rec.engine_torque_nm
    assert m.batt_current_a == rec.batt_current_a and m.batt_voltage_v == rec.batt_voltage_v
    assert m.soc == rec.soc and m.mode == 1 and m.trace_miss == rec.trace_miss
    assert m.veh_speed_mps == pytest.approx(UDDS60.speed_mps[201])


# ------------------------------------------------------------------ engine behaviour


def test_engine_off_burns_nothing_and_spins_down() -> None:
    p = _plant()
    _hold(p, Command(True, 1, 1500.0, 0.0), 100)
    assert p.measured().eng_speed_rpm == pytest.approx(1500.0)
    recs = _hold(p, Command(False, 1, 1500.0, 80.0), 10)
    assert all(r.fuel_g == 0.0 and r.engine_torque_nm == 0.0 and not r.engine_on for r in recs)
    assert p.measured().eng_speed_rpm == 0.0 and not p.measured().engine_on
    _closes(p)


def test_engine_start_cranks_below_1000_rpm_and_follows_rate_limit() -> None:
    p = _plant()
    recs = _hold(p, Command(True, 1, 1400.0, 60.0), 8)
    speeds = [r.engine_speed_rpm for r in recs]
    assert np.all(np.diff(speeds) <= 300.0 + 1e-9)  # 3000 rpm/s at 0.1 s
    for r in recs:
        if r.engine_speed_rpm < 1000.0:
            assert "eng_cranking" in r.events and r.fuel_g == 0.0 and r.engine_torque_nm == 0.0
            assert r.mg1_torque_nm > 0  # MG1 cranks the engine
        else:
            assert r.engine_on and r.fuel_g > 0.0
    assert recs[-1].engine_torque_nm == pytest.approx(60.0)
    _closes(p)


def test_engine_torque_clamped_to_the_max_curve() -> None:
    p = _plant()
    _hold(p, Command(True, 1, 2000.0, 0.0), 10)
    rec = p.step(Command(True, 1, 2000.0, 400.0))
    assert "eng_torque_clamped" in rec.events
    assert rec.engine_torque_nm <= float(p.components.engine.max_torque_nm(2000.0)) + 1e-9


def test_engine_torque_limited_when_battery_cannot_take_the_charge() -> None:
    cfg = replace(PlantConfig.default(), battery=BatteryParams(max_charge_power_w=5e3))
    p = _plant(cfg)
    _hold(p, Command(True, 1, 2000.0, 20.0), 30)  # standing still (UDDS 0-20 s)
    assert p.measured().eng_speed_rpm == pytest.approx(2000.0)
    recs = _hold(p, Command(True, 1, 2000.0, 200.0), 20)
    for r in recs:
        assert r.batt_power_w >= -5e3 - 1e-6
        assert "eng_torque_limited" in r.events and r.engine_torque_nm < 200.0
    _closes(p)


# ------------------------------------------------------------------ limits, braking, trace


def test_braking_beyond_regen_limits_goes_to_friction_not_a_miss() -> None:
    cfg = replace(PlantConfig.default(), battery=BatteryParams(max_charge_power_w=2e3))
    p = _plant(cfg, load_cycle("udds").truncated(120.0))
    recs = _hold(p, Plant.safe_command())
    braking = [r for r in recs if r.out_torque_req_nm < -1.0]
    assert braking and not any(r.trace_miss for r in recs)
    assert sum(r.friction_brake_w for r in braking) > 0
    assert all(r.batt_power_w >= -2e3 - 1e-6 for r in recs)
    assert all(r.friction_brake_w >= 0.0 for r in recs)
    _closes(p)


def test_undeliverable_traction_is_a_trace_miss_and_never_invented() -> None:
    weak = replace(PlantConfig.default(), motor=MotorParams(peak_power_w=6e3))
    p = _plant(weak)
    recs = _hold(p, Plant.safe_command())
    misses = [r for r in recs if r.trace_miss]
    assert misses and p.audit().trace_misses == len(misses)
    for r in misses:
        assert r.shortfall_nm > 0.0 and r.out_torque_nm < r.out_torque_req_nm
        assert "mg" not in r.events or "mg_limit_exceeded" not in r.events
    for r in recs:
        assert r.out_torque_nm <= max(r.out_torque_req_nm, 0.0) + 1e-6
    df = p.results()
    assert (df["speed_mps"] <= df["speed_ref_mps"] + 1e-9).all()  # the car falls behind
    assert p.audit().distance_m < UDDS60.distance_m
    m = p.measured()
    assert m.veh_speed_mps < UDDS60.speed_mps[-1] or m.trace_miss is False
    _closes(p)


def test_demand_aims_back_at_the_trace_after_a_miss() -> None:
    weak = replace(PlantConfig.default(), motor=MotorParams(peak_power_w=6e3))
    p = _plant(weak)
    _hold(p, Plant.safe_command(), 300)
    d, m = p.demand(), p.measured()
    assert m.veh_speed_mps < UDDS60.speed_mps[300]
    v_ref = UDDS60.speed_mps
    a_ref = (v_ref[301] - v_ref[300]) / 0.1
    target = min(v_ref[301], m.veh_speed_mps + 0.1 * (max(a_ref, 0.0) + 2.0))
    assert d.accel_mps2 == pytest.approx((target - m.veh_speed_mps) / 0.1)
    # the demand stays inside the DBC's OutTorqueReq range even far behind the trace
    df = p.results()
    assert df["out_torque_req_nm"].abs().max() < 3000.0


def test_mode_shift_sync_and_off_sync() -> None:
    p = _plant(cycle=load_cycle("udds").truncated(200.0))
    _hold(p, Command(True, 1, 1500.0, 30.0), 400)  # moving by now
    m = p.measured()
    assert abs(m.mg1_speed_rpm) > 500
    rec = p.step(Command(True, 2, 1500.0, 30.0))
    assert "mode_shift_off_sync" in rec.events
    a = p.audit()
    # the clutch closed a slip of |w_mg1|: it dissipated, and the machines paid for it
    assert rec.shift_loss_j > 0.0 and a.shift_loss_j == rec.shift_loss_j
    assert a.shift_supply_j >= a.shift_loss_j - 1e-9 or a.rotating_kinetic_change_j < 0.0
    assert rec.mg1_elec_w + rec.mg2_elec_w == pytest.approx(rec.batt_power_w)
    _closes(p)
    # steer MG1 to zero, then shift back: synchronous
    for _ in range(30):
        d = p.demand()
        v_end = d.veh_speed_mps + 0.5 * d.accel_mps2 * 0.1
        p.step(Command(True, 2, 1.8 * v_end * 3.0 / 0.352 / RPM, 30.0))
    assert abs(p.measured().mg1_speed_rpm) < 100.0
    rec = p.step(Command(True, 1, 1500.0, 30.0))
    assert "mode_shift" in rec.events.split(";")
    _closes(p)


def test_a_large_shift_is_paid_over_steps_and_holds_off_the_next() -> None:
    """MG1 at ~5000 rpm in mode 1: shifting to 2 costs the machines several steps' worth of
    SHIFT_SUPPLY_SHARE x the discharge limit; a shift back meanwhile is refused."""
    p = _plant(cycle=load_cycle("udds").truncated(200.0))
    _hold(p, Command(True, 1, 3000.0, 30.0), 400)
    cap_j = SHIFT_SUPPLY_SHARE * p.components.battery.power_limits_at(p.soc)[1] * 0.1
    rec = p.step(Command(True, 2, 3000.0, 30.0))
    assert "mode_shift_off_sync" in rec.events and rec.mode == 2
    first = p.audit().shift_supply_j
    assert first == pytest.approx(cap_j, rel=1e-6)  # this step paid the most it may
    assert p.audit().shift_supply_due_j > 0.0
    back = p.step(Command(True, 1, 3000.0, 30.0))
    assert "mode_shift_pending" in back.events.split(";") and back.mode == 2
    _closes(p)  # the debt is a source until paid: no energy appears or vanishes
    recs = _hold(p, Command(True, 2, 3000.0, 30.0), 10)
    a = p.audit()
    assert a.shift_supply_due_j == 0.0 and a.shift_supply_j > first
    assert all(r.shift_loss_j == 0.0 for r in recs)
    _closes(p)


@pytest.mark.parametrize(
    ("soc0", "cmd"),
    [
        (0.0004, Plant.safe_command()),  # electric driving from a nearly empty pack
        (0.9996, Command(True, 1, 2500.0, 150.0)),  # charging a nearly full one at standstill
    ],
)
def test_soc_never_leaves_0_1(soc0: float, cmd: Command) -> None:
    p = _plant(PlantConfig.default().with_soc_init(soc0), load_cycle("udds").truncated(40.0))
    recs = _hold(p, cmd)
    assert all(0.0 <= r.soc <= 1.0 for r in recs)
    _closes(p)


def test_coulombic_efficiency_is_booked_and_closes() -> None:
    base = PlantConfig.default()
    lossy = replace(base, battery=BatteryParams(coulombic_efficiency=0.905))
    cmd = Command(True, 1, 2000.0, 120.0)  # charging at standstill
    p1, p2 = _plant(base), _plant(lossy)
    _hold(p1, cmd, 150)
    _hold(p2, cmd, 150)
    a1, a2 = p1.audit(), p2.audit()
    assert a2.battery_coulombic_loss_j > 0.0 and a1.battery_coulombic_loss_j == 0.0
    assert p2.soc < p1.soc
    assert abs(a2.closure_error) < 1e-5


@pytest.mark.parametrize("model", ["eq18", "advisor_loss_grid"])
def test_both_motor_power_models_close_the_audit(
    model: str, make_controller: Callable[[PlantConfig], Any]
) -> None:
    cfg = replace(PlantConfig.default(), motor=MotorParams(power_model=model))
    p = _plant(cfg)
    ctl = make_controller(cfg)
    while not p.done:
        p.step(ctl(p.demand(), p.measured()))
    a = p.audit()
    assert a.mg1_loss_j > 0.0 and a.mg2_loss_j > 0.0
    _closes(p)
    if model == "eq18":  # eq 18: an unloaded machine draws nothing, so no loss at zero torque
        df = p.results()
        idle = df[(df["mg1_torque_nm"] == 0.0)]
        assert (idle["mg1_elec_w"] == 0.0).all()


def test_grade_climb_and_descent_close(tmp_path: Path) -> None:
    f = tmp_path / "hill.csv"
    f.write_text(
        "time_s,speed_mps,grade\n0,0,0.04\n20,15,0.04\n80,15,0.04\n81,15,-0.04\n140,15,-0.04\n160,0,-0.04\n"
    )
    p = Plant(PlantConfig.default(), load_cycle(f))
    ctl = _simple_engine_follower()
    while not p.done:
        p.step(ctl(p.demand(), p.measured()))
    a = p.audit()
    assert a.grade_j == pytest.approx(
        0.0, abs=0.02 * 1600 * 9.81 * 1000
    )  # up then down the same hill
    assert a.trace_misses == 0
    _closes(p)


def _simple_engine_follower() -> Callable[[Demand, Measured], Command]:
    def ctl(d: Demand, m: Measured) -> Command:
        p = d.out_torque_req_nm * d.out_speed_radps + (0.5 - m.soc) * 200e3
        if p < 2e3:
            return Command(True, 1, 1200.0, 0.0)
        w = min(max(p / 150.0, 1200 * RPM), 3000 * RPM)
        return Command(True, 1, w / RPM, min(p / w, 200.0))

    return ctl


# ------------------------------------------------------------------ robustness


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(
        st.tuples(st.booleans(), st.sampled_from([1, 2]), st.floats(0, 7000), st.floats(-50, 400)),
        min_size=1,
        max_size=40,
    )
)
def test_any_command_sequence_keeps_the_books(cmds: list[tuple[bool, int, float, float]]) -> None:
    p = _plant(cycle=load_cycle("udds").truncated(80.0))
    k = 0
    while not p.done:
        on, mode, s, t = cmds[(k // 20) % len(cmds)]
        rec = p.step(Command(on, mode, s, t))
        k += 1
        assert rec.out_torque_nm <= max(rec.out_torque_req_nm, 0.0) + 1e-6 or (
            "mg_limit_exceeded" in rec.events
        )
        assert rec.friction_brake_w >= 0.0 and rec.fuel_g >= 0.0
        assert rec.mg1_elec_w + rec.mg2_elec_w == pytest.approx(rec.batt_power_w)
        assert rec.shift_loss_j >= 0.0  # no shift creates energy, whatever is commanded
    a = p.audit()
    assert a.shift_loss_j >= 0.0 and a.shift_supply_j >= 0.0
    assert abs(a.closure_error) < 1e-5, a
    df = p.results()
    numeric = df.drop(
        columns=["events", "engine_bsfc_g_per_kwh", "mg1_efficiency", "mg2_efficiency"]
    )
    assert np.isfinite(numeric.to_numpy(dtype=float)).all()
    _closes(p, 1e-4)


# ------------------------------------------------------------------ full cycles


def _check_full_run(p: Plant, cycle_km: float) -> dict[str, Any]:
    a = p.audit()
    df = p.results()
    assert a.trace_misses == 0 and not df["trace_miss"].any()
    assert abs(a.closure_error) < 0.005  # the acceptance bar; it is ~1e-7 in practice
    assert abs(a.closure_error) < 1e-5
    assert df["soc"].min() >= 0.4 and df["soc"].max() <= 0.6  # sane, inside the paper's window
    assert a.distance_m / 1000 == pytest.approx(cycle_km, rel=0.002)
    # the audit and the time series tell the same story
    assert df["fuel_g"].sum() == pytest.approx(a.fuel_g)
    assert (df["friction_brake_w"].sum() * 0.1) == pytest.approx(a.friction_brake_j, abs=1e-6)
    assert (df["batt_power_w"].sum() * 0.1) == pytest.approx(a.battery_terminal_energy_j)
    assert a.battery_terminal_energy_j == pytest.approx(
        -a.battery_chemical_change_j - a.battery_resistive_loss_j - a.battery_coulombic_loss_j,
        abs=1e-5 * a.reference_j,
    )
    assert a.engine_loss_j == pytest.approx(a.fuel_energy_j - a.engine_brake_energy_j)
    assert not df["events"].str.contains("off_sync|mg_limit|overspeed|speed_held").any()
    assert (df["mg1_speed_rpm"].abs() <= 10000).all() and (df["mg2_speed_rpm"].abs() <= 10000).all()
    return a.as_dict()


@pytest.mark.slow
def test_ftp75_full_cycle_hand_controller(ftp75_run: Plant) -> None:
    a = _check_full_run(ftp75_run, 17.77)
    assert a["road_load_j"] / 1e6 == pytest.approx(5.78, abs=0.01)
    assert a["vehicle_kinetic_change_j"] == pytest.approx(0.0, abs=1e-6)


@pytest.mark.slow
def test_hwfet_full_cycle_hand_controller(hwfet_run: Plant) -> None:
    a = _check_full_run(hwfet_run, 16.51)
    assert a["road_load_j"] / 1e6 == pytest.approx(8.21, abs=0.01)
