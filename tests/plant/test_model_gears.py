"""The fixed gears FG1-FG4 (modes 3-6): kinematics, statics, shifts, the option, eCVT identity."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import pytest
from ecvt_reference import REFERENCE, digest

from plant.config import PlantConfig
from plant.cycles import Cycle, load_cycle
from plant.errors import CommandError, ConfigError
from plant.model import Command, Plant, StepRecord
from plant.transmission import (
    FIXED_GEAR_MODES,
    fixed_gear,
    fixed_gear_inertia,
    rotating_kinetic_energy_j,
    speed_coefficients,
)

RPM = math.pi / 30.0
HWFET = load_cycle("hwfet", dt_s=0.1).truncated(120.0)


def _gears_on(config: PlantConfig) -> PlantConfig:
    return replace(config, transmission=replace(config.transmission, fixed_gears=True))


@pytest.fixture(scope="module")
def reference() -> dict:
    return json.loads(REFERENCE.read_text(encoding="utf-8"))


@pytest.mark.parametrize("gears", [False, True])
def test_ecvt_runs_are_bit_identical_to_the_recorded_reference(
    reference: dict, gears: bool
) -> None:
    cfg = PlantConfig.from_dict(reference["config"])
    assert digest(_gears_on(cfg) if gears else cfg) == reference["digest"]


@pytest.mark.parametrize("i1, i2", [(0.4, 0.5), (0.3, 0.8), (0.45, 0.35)])
def test_gear_speeds_satisfy_the_lever_equations_of_their_clutch_states(
    i1: float, i2: float
) -> None:
    def speeds(mode: int, w_e: float) -> tuple[float, float]:
        (a1, b1), (a2, b2) = speed_coefficients(mode, i1, i2)
        return a1 * w_e + b1, a2 * w_e + b2  # w_out = 1

    for m in FIXED_GEAR_MODES:
        g = fixed_gear(m, i1, i2)
        w1, w2 = speeds(g.base_mode, g.engine_ratio)
        assert w1 == pytest.approx(g.mg1_ratio, abs=1e-12)
        assert w2 == pytest.approx(g.mg2_ratio, abs=1e-12)
    # FG2 holds both mode clutches: the mode-1 equations give the same speeds
    g2 = fixed_gear(4, i1, i2)
    assert speeds(1, g2.engine_ratio) == pytest.approx((0.0, g2.mg2_ratio), abs=1e-12)
    # PG1 locked in FG1/FG3: engine, MG1 and MG2 turn together; FG4 brakes MG2
    for m in (3, 5):
        g = fixed_gear(m, i1, i2)
        assert g.engine_ratio == g.mg1_ratio == g.mg2_ratio
    assert fixed_gear(6, i1, i2).mg2_ratio == 0.0
    ratios = [fixed_gear(m, i1, i2).engine_ratio for m in FIXED_GEAR_MODES]
    assert ratios == sorted(ratios, reverse=True)


def test_option_defaults_off_and_is_checked() -> None:
    assert PlantConfig.default().transmission.fixed_gears is False
    on = PlantConfig.from_dict({"transmission": {"fixed_gears": True}})
    assert on.transmission.fixed_gears is True
    with pytest.raises(ConfigError, match="transmission.fixed_gears"):
        PlantConfig.from_dict({"transmission": {"fixed_gears": 1}})
    with pytest.raises(ConfigError, match="unknown key transmission"):
        PlantConfig.from_dict({"transmission": {"fixed_gear": True}})


def test_fixed_gear_command_with_the_option_off_is_a_command_error() -> None:
    plant = Plant(PlantConfig.default(), HWFET)
    with pytest.raises(CommandError, match=r"mode 5.*fixed_gears = true"):
        plant.step(Command(True, 5, 1500.0, 50.0))


class _Driver:
    """Mode 2 with the engine steered to ``gear``'s tied speed, then the gear (from ``start_s``)."""

    def __init__(self, config: PlantConfig, gear_mode: int, te: float, start_s: float) -> None:
        tp = config.transmission
        self.gear = fixed_gear(gear_mode, tp.i1, tp.i2)
        self.opv = tp.final_drive / config.vehicle.tire_radius_m
        self.te, self.start_s = te, start_s

    def __call__(self, plant: Plant) -> StepRecord:
        d, m = plant.demand(), plant.measured()
        w_end = max(2.0 * d.out_speed_radps - m.veh_speed_mps * self.opv, 0.0)
        tied_rpm = self.gear.engine_ratio * w_end / RPM
        want = self.gear.mode if d.time_s >= self.start_s else 2
        return plant.step(Command(True, want, max(tied_rpm, 1100.0), self.te))


def _drive(gear_mode: int, te: float = 80.0, start_s: float = 60.0,
           cycle: Cycle = HWFET) -> tuple[Plant, list[StepRecord]]:  # fmt: skip
    cfg = _gears_on(PlantConfig.default())
    plant = Plant(cfg, cycle)
    drv = _Driver(cfg, gear_mode, te, start_s)
    recs = []
    while not plant.done:
        recs.append(drv(plant))
    return plant, recs


@pytest.mark.parametrize("gear_mode", [4, 5, 6])
def test_a_synchronous_gear_ties_the_engine_and_the_audit_closes(gear_mode: int) -> None:
    plant, recs = _drive(gear_mode)
    g = fixed_gear(gear_mode, 0.4, 0.5)
    in_gear = [r for r in recs if r.mode == gear_mode]
    assert len(in_gear) > 100
    entry = next(r for r in recs if r.mode == gear_mode)
    assert "mode_shift" in entry.events.split(";")
    for r in in_gear:
        w_out = r.out_speed_radps
        assert r.engine_speed_rpm * RPM == pytest.approx(g.engine_ratio * w_out, rel=1e-9)
        assert r.mg1_speed_rpm * RPM == pytest.approx(g.mg1_ratio * w_out, abs=1e-9)
        assert r.mg2_speed_rpm * RPM == pytest.approx(g.mg2_ratio * w_out, abs=1e-9)
        if g.mg1_ratio == 0.0:
            assert r.mg1_torque_nm == 0.0 and r.mg1_elec_w == 0.0
        if g.mg2_ratio == 0.0:
            assert r.mg2_torque_nm == 0.0 and r.mg2_elec_w == 0.0
    assert abs(plant.audit().closure_error) < 1e-5


def test_the_free_machine_takes_the_share_first_then_the_other() -> None:
    # FG3 with zero engine torque: the machines carry the whole demand, MG2 first
    plant, recs = _drive(5, te=0.0, start_s=55.0)
    in_gear = [r for r in recs if r.mode == 5 and not r.trace_miss]
    motor = plant.components.motor
    both = [r for r in in_gear if abs(r.mg1_torque_nm) > 1e-9]
    alone = [r for r in in_gear if abs(r.mg1_torque_nm) <= 1e-9 and abs(r.mg2_torque_nm) > 1.0]
    assert alone, "MG2 alone below its limit"
    for r in both:  # MG1 only helps once MG2 is at its limit
        assert abs(r.mg2_torque_nm) == pytest.approx(motor.max_torque_at(r.mg2_speed_rpm * RPM))


def test_an_off_sync_gear_command_is_refused_and_the_mode_held() -> None:
    cfg = _gears_on(PlantConfig.default())
    plant = Plant(cfg, HWFET)
    recs = [plant.step(Command(True, 2, 2500.0, 60.0)) for _ in range(200)]
    assert recs[-1].mode == 2
    opv = cfg.transmission.final_drive / cfg.vehicle.tire_radius_m
    tied = fixed_gear(5, 0.4, 0.5).engine_ratio * plant.measured().veh_speed_mps * opv / RPM
    assert abs(plant.measured().eng_speed_rpm - tied) > cfg.transmission.sync_tolerance_rpm
    r = plant.step(Command(True, 5, 2500.0, 60.0))
    assert r.mode == 2 and "shift_refused" in r.events.split(";")


def test_engine_off_releases_a_gear_into_its_base_mode() -> None:
    cfg = _gears_on(PlantConfig.default())
    plant = Plant(cfg, HWFET)
    drv = _Driver(cfg, 6, 80.0, 60.0)
    while plant.measured().mode != 6:
        drv(plant)
    r = plant.step(Command(False, 6, 0.0, 0.0))
    assert r.mode == 2 and "fixed_gear_released" in r.events.split(";")
    r = plant.step(Command(False, 6, 0.0, 0.0))  # not running: refused, mode held
    assert r.mode == 2 and "shift_refused" in r.events.split(";")


@pytest.mark.parametrize("offset_rpm", [-30.0, 30.0])
def test_a_gear_entry_off_the_tied_speed_pays_its_jump_and_creates_nothing(
    offset_rpm: float,
) -> None:
    """FG3 entered with the engine ``offset_rpm`` off its tied speed (inside the tolerance):
    the shafts jump to the gear's speeds. An engine too fast loses at least the kinetic
    energy it drops, one too slow is brought up by the machines (supply >= the rise), and
    either way the clutch loss is > 0."""
    cfg = _gears_on(PlantConfig.default())
    tp = cfg.transmission
    g = fixed_gear(5, tp.i1, tp.i2)
    opv = tp.final_drive / cfg.vehicle.tire_radius_m
    plant = Plant(cfg, HWFET)
    while plant.demand().time_s < 60.0:
        d, m = plant.demand(), plant.measured()
        tied = g.engine_ratio * max(2.0 * d.out_speed_radps - m.veh_speed_mps * opv, 0.0) / RPM
        plant.step(Command(True, 2, tied + offset_rpm, 80.0))
    m = plant.measured()
    w_out = m.veh_speed_mps * opv
    ke_old = rotating_kinetic_energy_j(2, m.eng_speed_rpm * RPM, w_out, tp)
    ke_new = 0.5 * fixed_gear_inertia(tp, g) * w_out * w_out
    supply0 = plant.audit().shift_supply_j
    rec = plant.step(Command(True, 5, g.engine_ratio * w_out / RPM, 80.0))
    assert rec.mode == 5 and "mode_shift" in rec.events.split(";")
    assert abs(m.eng_speed_rpm - g.engine_ratio * w_out / RPM) > 0.5 * abs(offset_rpm)
    assert rec.shift_loss_j > 0.0
    if offset_rpm > 0.0:
        assert ke_new < ke_old and rec.shift_loss_j >= ke_old - ke_new
    else:
        while not plant.done and plant.audit().shift_supply_due_j > 0.0:
            plant.step(Command(True, 5, 2000.0, 80.0))
        paid = plant.audit().shift_supply_j - supply0
        assert ke_new > ke_old and paid >= ke_new - ke_old + rec.shift_loss_j - 1e-6
    assert abs(plant.audit().closure_error) < 1e-5
