"""Fixed-gear candidates and rules (controller/gears.py) and their calibration section."""

from __future__ import annotations

import dataclasses

import pytest
from controller_inputs import make_inputs

from controller.calibration import Calibration, CalibrationError, FixedGearCal
from controller.gears import gear_point
from controller.interface import Memory
from controller.powerflow import battery_state
from controller.strategy import decide


@pytest.fixture(scope="module")
def gcal(cal: Calibration) -> Calibration:
    return dataclasses.replace(cal, fixed_gears=FixedGearCal(enabled=True))


def test_section_absent_when_off_so_the_hash_is_unchanged(cal: Calibration,
                                                          gcal: Calibration) -> None:
    assert "fixed_gears" not in cal.content_dict()
    assert "fixed_gears" in gcal.content_dict() and gcal.hash != cal.hash
    again = Calibration.loads(gcal.to_toml())
    assert again == gcal and again.hash == gcal.hash
    assert Calibration.loads(cal.to_toml()).fixed_gears == FixedGearCal()


def test_section_is_checked() -> None:
    with pytest.raises(CalibrationError, match="free machine of FG4 is braked"):
        FixedGearCal(free_machine=(2, 2, 2, 2))
    with pytest.raises(CalibrationError, match="4 entries"):
        FixedGearCal(engine_ratio=(3.0, 1.8, 1.0))


def _inputs(cal: Calibration, *, v: float, t_out: float, mode: int, eng_rpm: float,
            soc: float = 0.5):
    return make_inputs(t_out=t_out, v_mps=v, soc=soc, engine_on=True, mode=mode,
                       eng_rpm=eng_rpm, cal=cal)


def test_braked_machine_carries_nothing_and_a_share_beyond_the_free_one_is_infeasible(
        gcal: Calibration) -> None:
    batt = battery_state(gcal, 0.5)
    inv = 1.0 / float(gcal.tables.mg_max_torque.values().max())
    # FG4 (index 3): MG2 braked, MG1 (ratio 1.5) alone; 170 N m x 1.5 = 255 N m at most
    ok = gear_point(gcal, batt, _inputs(gcal, v=25.0, t_out=200.0, mode=2, eng_rpm=0.0), 3,
                    (1.0, 1.0), inv)
    assert ok.feasible
    # with every engine torque of the grid (<= 270 N m x 0.6 = 162 N m at the output) the
    # machines would need more than MG1 can give: infeasible
    none = gear_point(gcal, batt, _inputs(gcal, v=25.0, t_out=900.0, mode=2, eng_rpm=0.0), 3,
                      (1.0, 1.0), inv)
    assert not none.feasible


@pytest.fixture(scope="module")
def plant_cals() -> tuple[Calibration, Calibration]:
    """The calibrations of the default plant with the gears off and on."""
    from hil_runner.calibrate import build_calibration
    from plant.config import PlantConfig

    cfg = PlantConfig.default()
    on = dataclasses.replace(cfg, transmission=dataclasses.replace(cfg.transmission,
                                                                   fixed_gears=True))
    return build_calibration(cfg), build_calibration(on)


def test_ecms_steers_to_a_gear_then_enters_it_and_off_it_never_does(
        plant_cals: tuple[Calibration, Calibration]) -> None:
    """72 km/h in mode 2 at SOC 0.575 (ECMS's target), 120 N m demand, on the default plant's
    maps, the engine at 1700 rpm: the first step steers the engine to FG3's tied speed, the
    next (engine there) commands FG3; the same calibration with the gears off never does."""
    cal, gcal = plant_cals
    pt = gcal.powertrain
    v = 20.0
    w_out = v * pt.final_drive / pt.tire_radius_m
    mem = Memory(engine_on=True, mode=2, engine_speed_rpm=2000.0, engine_torque_nm=80.0,
                 engine_steps=100, mode_steps=100)
    inp = _inputs(gcal, v=v, t_out=120.0, mode=2, eng_rpm=1700.0, soc=0.575)
    d, m = decide(inp, mem, gcal, "ecms")
    d_off, _ = decide(inp, mem, cal, "ecms")
    assert d_off.mode in (1, 2) and "gear" not in d_off.reason
    assert d.mode == 2 and d.reason.endswith("+gear_steer")
    inp = _inputs(gcal, v=v, t_out=120.0, mode=2, eng_rpm=d.engine_speed_rpm, soc=0.575)
    d, m = decide(inp, m, gcal, "ecms")
    assert d.mode == 5 and d.reason.endswith("+gear")
    k = d.mode - 3
    assert d.engine_speed_rpm == pytest.approx(gcal.fixed_gears.engine_ratio[k] * w_out * 30
                                               / 3.141592653589793)
    # engaged: the next step keeps it (same demand), and the memory holds the gear
    d2, _ = decide(_inputs(gcal, v=v, t_out=120.0, mode=d.mode, eng_rpm=d.engine_speed_rpm,
                           soc=0.575), m, gcal, "ecms")
    assert m.mode == d.mode and d2.mode == d.mode


def test_engine_off_in_a_gear_opens_into_its_base_mode(gcal: Calibration) -> None:
    mem = Memory(engine_on=True, mode=5, engine_speed_rpm=2000.0, engine_torque_nm=50.0,
                 engine_steps=100, mode_steps=100)
    # braking: zero demand switches the engine off; the EV mode is the gear's base mode 2
    d, _ = decide(_inputs(gcal, v=25.0, t_out=-50.0, mode=5, eng_rpm=2000.0), mem, gcal, "ecms")
    assert not d.engine_on and d.mode == 2


def test_entry_slip_counts_the_machines_not_only_the_engine(gcal: Calibration) -> None:
    """FG4 from mode 2: an engine 50 rpm off its tied speed puts MG2 50 / D = 125 rpm off its
    (zero) speed, more than the plant's 100 rpm: the slip is the machines'."""
    from controller.gears import slip_rpm
    from controller.mode import out_speed_start_radps

    inp = _inputs(gcal, v=25.0, t_out=60.0, mode=2, eng_rpm=0.0)
    w_s = out_speed_start_radps(gcal, inp)
    tied = gcal.fixed_gears.engine_ratio[3] * w_s * 30.0 / 3.141592653589793
    inp = dataclasses.replace(inp, eng_speed_rpm=tied + 50.0)
    d = 1.0 - gcal.powertrain.i1 * (1.0 + gcal.powertrain.i2)
    assert slip_rpm(gcal, inp, 3) == pytest.approx(50.0 / d, rel=1e-9)
