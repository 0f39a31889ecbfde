"""Configuration: defaults (paper Table 1, SPEC), TOML loading, unknown keys, file overrides."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from plant.components import load_components, load_engine
from plant.config import (
    BatteryParams,
    EngineParams,
    MotorParams,
    PlantConfig,
    TransmissionParams,
    VehicleParams,
)
from plant.cycles import load_cycle
from plant.errors import ConfigError
from plant.model import Command, Plant


def test_defaults_are_table1_and_spec() -> None:
    c = PlantConfig.default()
    v = c.vehicle
    assert (
        v.mass_kg,
        v.tire_radius_m,
        v.frontal_area_m2,
        v.rolling_coeff,
        v.gravity_mps2,
        v.drag_coeff,
        v.air_density_kgpm3,
    ) == (1600, 0.352, 2.642, 0.01, 9.81, 0.386, 1.29)
    assert v.wheel_inertia_kgm2 == pytest.approx(4 * 0.815)
    t = c.transmission
    assert (t.i1, t.i2, t.final_drive) == (0.40, 0.50, 3.0)
    assert (t.engine_inertia_kgm2, t.mg1_inertia_kgm2, t.mg2_inertia_kgm2) == (0.2, 0.05, 0.05)
    assert (
        c.engine.torque_scale == pytest.approx(157 / 95) and c.engine.min_running_speed_rpm == 1000
    )
    assert (
        c.motor.speed_scale,
        c.motor.peak_power_w,
        c.motor.max_speed_rpm,
        c.motor.inverter_efficiency,
    ) == (2.5, 60e3, 10000, 1.0)  # eta_con 1.0: PM58 map is motor + controller (docs/model.md)
    b = c.battery
    # 40 x 3: the third string is what clears section 3.3's 60 kW (docs/model.md)
    assert (b.modules_in_series, b.strings_in_parallel, b.module_capacity_ah) == (40, 3, 6.0)
    assert (b.soc_min, b.soc_max, b.max_discharge_power_w, b.max_charge_power_w) == (
        0.4,
        0.6,
        60e3,
        60e3,
    )
    assert (c.control_period_s, c.soc_init) == (0.1, 0.5)


def test_config_is_frozen() -> None:
    c = PlantConfig.default()
    with pytest.raises(AttributeError):
        c.soc_init = 0.6  # type: ignore[misc]


def test_from_toml_partial_override(tmp_path: Path) -> None:
    f = tmp_path / "plant.toml"
    f.write_text("soc_init = 0.55\n[vehicle]\nmass_kg = 1700\n[battery]\nmodules_in_series = 42\n")
    c = PlantConfig.from_toml(f)
    assert c.soc_init == 0.55 and c.vehicle.mass_kg == 1700.0 and c.battery.modules_in_series == 42
    assert c.vehicle.drag_coeff == 0.386  # untouched defaults stay


def test_as_dict_round_trips_through_from_dict() -> None:
    c = PlantConfig.default().with_soc_init(0.45)
    d = c.as_dict()
    for section in ("vehicle", "transmission", "engine", "motor", "battery"):
        d[section] = {k: v for k, v in d[section].items() if v is not None}
    assert PlantConfig.from_dict(d) == c


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("socinit = 0.5\n", "'socinit'"),
        ("[vehicle]\nmass = 1600\n", "vehicle.'mass'"),
        ("[engine]\nfuel_map = 'x.csv'\n", "engine.'fuel_map'"),
        ("[gearbox]\ni1 = 0.4\n", "'gearbox'"),
    ],
)
def test_unknown_toml_key_rejected_naming_key_and_file(tmp_path: Path, text: str, key: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        PlantConfig.from_toml(f)
    msg = str(err.value)
    assert str(f) in msg and key in msg and "unknown key" in msg and "\n" not in msg


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("[vehicle]\nmass_kg = -5\n", "vehicle.mass_kg = -5.0: must be > 0"),
        ("[vehicle]\nmass_kg = 'heavy'\n", "must be a number"),
        ("[battery]\nmodules_in_series = 40.5\n", "must be an integer"),
        ("[transmission]\ni1 = 1.2\n", "transmission.i1"),
        ("[transmission]\ni1 = 0.9\ni2 = 0.5\n", "1 - i1 - i1*i2 > 0"),
        ("soc_init = 1.5\n", "soc_init"),
        ("[motor]\ninverter_efficiency = 1.1\n", "motor.inverter_efficiency"),
        ("[motor]\npower_model = 'eq 18'\n", "motor.power_model = 'eq 18': must be one of"),
        ("[motor]\npower_model = 18\n", "motor.power_model = 18: must be a string"),
        ("vehicle = 3\n", "must be a table"),
        ("[engine]\nfuel_map_file = 3\n", "must be a file path string"),
        ("soc_init = \n", "invalid TOML"),
    ],
)
def test_invalid_values_rejected(tmp_path: Path, text: str, problem: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        PlantConfig.from_toml(f)
    assert str(f) in str(err.value) and problem in str(err.value)


def test_missing_toml_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not found"):
        PlantConfig.from_toml(tmp_path / "none.toml")


def test_every_param_class_rejects_nan() -> None:
    classes: tuple[Any, ...] = (
        VehicleParams,
        TransmissionParams,
        EngineParams,
        MotorParams,
        BatteryParams,
    )
    for cls in classes:
        name = next(
            f.name
            for f in fields(cls)
            if not f.name.endswith("_file")
            and f.name not in ("modules_in_series", "strings_in_parallel")
        )
        with pytest.raises(ConfigError, match="finite"):
            cls(**{name: math.nan})


def test_packaged_default_toml_equals_default(data_path: Callable[[str], Path]) -> None:
    assert PlantConfig.from_toml(data_path("plant_default.toml")) == PlantConfig.default()


def test_preset_nimh6_40s2p_is_the_old_pack_and_nothing_else() -> None:
    old = PlantConfig.from_toml("preset:nimh6_40s2p")
    assert old == PlantConfig.preset("nimh6_40s2p")
    b = old.battery
    assert (b.modules_in_series, b.strings_in_parallel, b.module_capacity_ah) == (40, 2, 6.0)
    assert replace(old, battery=PlantConfig.default().battery) == PlantConfig.default()


def test_unknown_preset_names_the_known_ones() -> None:
    with pytest.raises(ConfigError, match=r"unknown plant preset 'nimh6_99'.*nimh6_40s2p"):
        PlantConfig.from_toml("preset:nimh6_99")


def test_component_files_report_packaged_data_by_default() -> None:
    files = PlantConfig.default().component_files()
    assert files["engine_fuel_map"] == "plant:data/components/engine_si95_bsfc.csv"
    assert files["battery_module"] == "plant:data/components/battery_nimh6_module.csv"
    assert load_components(PlantConfig.default()).files() == files


def test_user_component_file_override(tmp_path: Path, data_path: Callable[[str], Path]) -> None:
    # an engine whose BSFC is 10 % worse everywhere, pointed at by a relative TOML path
    src = data_path("components/engine_si95_bsfc.csv").read_text().splitlines()
    head, rows = src[0].split(","), [r.split(",") for r in src[1:]]
    j = head.index("bsfc_g_per_kwh")
    for r in rows:
        r[j] = str(float(r[j]) * 1.1)
    (tmp_path / "maps").mkdir()
    user = tmp_path / "maps" / "worse_engine.csv"
    user.write_text("\n".join([",".join(head)] + [",".join(r) for r in rows]) + "\n")
    f = tmp_path / "plant.toml"
    f.write_text('[engine]\nfuel_map_file = "maps/worse_engine.csv"\n')
    cfg = PlantConfig.from_toml(f)
    assert cfg.engine.fuel_map_file == user.resolve()
    assert cfg.component_files()["engine_fuel_map"] == str(user.resolve())
    base = load_engine(PlantConfig.default().engine)
    worse = load_engine(cfg.engine)
    assert worse.sources["fuel_map"] == str(user.resolve())
    np.testing.assert_allclose(worse.fuel_rate_gps_grid, base.fuel_rate_gps_grid * 1.1, rtol=1e-12)
    # and the plant burns 10 % more on the same operating points
    fuel = []
    for c in (PlantConfig.default(), cfg):
        p = Plant(c, load_cycle("udds").truncated(40.0))
        while not p.done:
            p.step(Command(True, 1, 1500.0, 60.0))
        fuel.append(p.audit().fuel_g)
    assert fuel[1] == pytest.approx(1.1 * fuel[0], rel=1e-9)


def test_paths_accept_strings() -> None:
    p = EngineParams(fuel_map_file="x.csv")  # type: ignore[arg-type]
    assert isinstance(p.fuel_map_file, Path)
