"""Plant parameters: frozen dataclasses, defaults from the paper / SPEC, loadable from TOML.

Every parameter, its unit and its source is tabulated in ``docs/model.md``. A TOML
file may set any subset; unknown keys are rejected with an error naming the key
and the file::

    soc_init = 0.5
    control_period_s = 0.1

    [vehicle]
    mass_kg = 1650.0

    [engine]
    fuel_map_file = "my_engine_bsfc.csv"     # relative to the TOML file's folder

Component file fields (``*_file``) left unset (``None``) use the packaged ADVISOR
data; a path points the plant at a user file of the same CSV shape.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from .csvio import package_data_label, read_text
from .errors import ConfigError

RPM_TO_RADPS = math.pi / 30.0


def _check(cond: bool, name: str, value: Any, limit: str) -> None:
    if not cond:
        raise ConfigError(f"{name} = {value!r}: must be {limit}")


def _paths(obj: Any) -> None:
    """Accept ``str`` for ``*_file`` fields (frozen: set through object.__setattr__)."""
    for f in fields(obj):
        if f.name.endswith("_file"):
            v = getattr(obj, f.name)
            if isinstance(v, str):
                object.__setattr__(obj, f.name, Path(v))
            elif v is not None and not isinstance(v, Path):
                raise ConfigError(f"{f.name} = {v!r}: must be a path or None (packaged data)")


def _finite(prefix: str, obj: Any, skip: tuple[str, ...] = ()) -> None:
    """Every numeric field of ``obj`` (except ``skip`` and ``*_file``) must be a finite number."""
    for f in fields(obj):
        if f.name in skip or f.name.endswith("_file"):
            continue
        value = getattr(obj, f.name)
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not math.isfinite(value)
        ):
            raise ConfigError(f"{prefix}{f.name} = {value!r}: must be a finite number")


@dataclass(frozen=True)
class VehicleParams:
    """Table 1 of the paper, plus the wheels' rotational inertia (eq 17)."""

    mass_kg: float = 1600.0
    tire_radius_m: float = 0.352
    frontal_area_m2: float = 2.642
    rolling_coeff: float = 0.01
    gravity_mps2: float = 9.81
    drag_coeff: float = 0.386
    air_density_kgpm3: float = 1.29
    #: total of all four wheels+tyres: FASTSim vehicle database, 0.815 kg m^2 per wheel x 4
    wheel_inertia_kgm2: float = 4 * 0.815

    def __post_init__(self) -> None:
        _finite("vehicle.", self)
        _check(self.mass_kg > 0, "vehicle.mass_kg", self.mass_kg, "> 0")
        _check(self.tire_radius_m > 0, "vehicle.tire_radius_m", self.tire_radius_m, "> 0")
        _check(self.gravity_mps2 > 0, "vehicle.gravity_mps2", self.gravity_mps2, "> 0")
        for name in (
            "frontal_area_m2",
            "rolling_coeff",
            "drag_coeff",
            "air_density_kgpm3",
            "wheel_inertia_kgm2",
        ):
            v = getattr(self, name)
            _check(v >= 0, f"vehicle.{name}", v, ">= 0")


@dataclass(frozen=True)
class TransmissionParams:
    """AHS-II two-mode eCVT: planetary ratios (eqs 13-14), final drive, inertias (eqs 15-16).

    Engine on ring 1; MG1 on sun 1; MG2 on carrier 1 and sun 2; output on carrier 2;
    ring 2 grounded in mode 1 and tied to MG1 in mode 2. Gear inertias are lumped on
    the shaft each member turns with (see docs/model.md).
    """

    i1: float = 0.40
    i2: float = 0.50
    final_drive: float = 3.0
    engine_inertia_kgm2: float = 0.2
    mg1_inertia_kgm2: float = 0.05
    mg2_inertia_kgm2: float = 0.05
    sun1_inertia_kgm2: float = 0.005
    ring1_inertia_kgm2: float = 0.005
    carrier1_inertia_kgm2: float = 0.005
    sun2_inertia_kgm2: float = 0.005
    ring2_inertia_kgm2: float = 0.005
    carrier2_inertia_kgm2: float = 0.005
    #: a mode shift with |MG1 speed| at or below this counts as synchronous; a fixed gear is
    #: entered only when every clutch it closes slips at most this much
    sync_tolerance_rpm: float = 100.0
    #: FG1-FG4 (modes 3-6) may be commanded; off, a fixed-gear command is a CommandError
    fixed_gears: bool = False

    def __post_init__(self) -> None:
        _finite("transmission.", self, ("fixed_gears",))
        _check(
            isinstance(self.fixed_gears, bool),
            "transmission.fixed_gears",
            self.fixed_gears,
            "true or false",
        )
        _check(0.0 < self.i1 < 1.0, "transmission.i1", self.i1, "> 0 and < 1")
        _check(self.i2 > 0.0, "transmission.i2", self.i2, "> 0")
        d = 1.0 - self.i1 - self.i1 * self.i2
        _check(
            d > 1e-6,
            "transmission.i1, i2",
            (self.i1, self.i2),
            "such that 1 - i1 - i1*i2 > 0 (mode 2 kinematics, eqs 9-10)",
        )
        _check(self.final_drive > 0, "transmission.final_drive", self.final_drive, "> 0")
        _check(
            self.sync_tolerance_rpm > 0,
            "transmission.sync_tolerance_rpm",
            self.sync_tolerance_rpm,
            "> 0",
        )
        for f in fields(self):
            if f.name.endswith("_inertia_kgm2"):
                v = getattr(self, f.name)
                _check(v >= 0, f"transmission.{f.name}", v, ">= 0")


@dataclass(frozen=True)
class EngineParams:
    """SI engine: ADVISOR FC_SI95 maps, torque axis scaled to 157 kW peak (SPEC 3)."""

    fuel_map_file: Path | None = None
    max_torque_file: Path | None = None
    torque_scale: float = 157.0 / 95.0
    speed_scale: float = 1.0
    min_running_speed_rpm: float = 1000.0
    max_speed_rpm: float = 6000.0
    #: how fast the engine speed may follow its set-point (start, stop, speed changes)
    speed_rate_limit_rpm_per_s: float = 3000.0
    fuel_lhv_j_per_kg: float = 42.6e6
    fuel_density_kg_per_l: float = 0.749

    def __post_init__(self) -> None:
        _paths(self)
        _finite("engine.", self)
        _check(self.torque_scale > 0, "engine.torque_scale", self.torque_scale, "> 0")
        _check(self.speed_scale > 0, "engine.speed_scale", self.speed_scale, "> 0")
        _check(
            self.min_running_speed_rpm >= 0,
            "engine.min_running_speed_rpm",
            self.min_running_speed_rpm,
            ">= 0",
        )
        _check(
            self.max_speed_rpm > self.min_running_speed_rpm,
            "engine.max_speed_rpm",
            self.max_speed_rpm,
            f"> min_running_speed_rpm ({self.min_running_speed_rpm:g})",
        )
        _check(
            self.speed_rate_limit_rpm_per_s > 0,
            "engine.speed_rate_limit_rpm_per_s",
            self.speed_rate_limit_rpm_per_s,
            "> 0",
        )
        _check(
            self.fuel_lhv_j_per_kg > 0, "engine.fuel_lhv_j_per_kg", self.fuel_lhv_j_per_kg, "> 0"
        )
        _check(
            self.fuel_density_kg_per_l > 0,
            "engine.fuel_density_kg_per_l",
            self.fuel_density_kg_per_l,
            "> 0",
        )


#: motor electrical-power conventions the plant implements (MotorParams.power_model)
MOTOR_POWER_MODELS = ("eq18", "advisor_loss_grid")


@dataclass(frozen=True)
class MotorParams:
    """MG1 and MG2 (same machine, section 2.7): ADVISOR MC_PM58 maps scaled to 60 kW / 10000 rpm."""

    efficiency_file: Path | None = None
    max_torque_file: Path | None = None
    speed_scale: float = 2.5
    #: the torque axis is scaled so the max-torque curve's peak power equals this
    peak_power_w: float = 60e3
    max_speed_rpm: float = 10000.0
    #: eta_con of eq (20), applied on top of the map. 1.0: the PM58 map is motor + controller
    #: already, so the SPEC's 0.95 would count the inverter twice (docs/model.md)
    inverter_efficiency: float = 1.0
    #: "eq18": P = T w / eta motoring, T w eta generating, 0 at zero torque (paper eq 18 with
    #: the printed exponent sign corrected). "advisor_loss_grid": ADVISOR's loss-power grid,
    #: generating at the motoring loss, no-load loss while spinning (docs/model.md section 6)
    power_model: str = "eq18"

    def __post_init__(self) -> None:
        _paths(self)
        _finite("motor.", self, skip=("power_model",))
        _check(
            self.power_model in MOTOR_POWER_MODELS,
            "motor.power_model",
            self.power_model,
            "one of " + ", ".join(repr(m) for m in MOTOR_POWER_MODELS),
        )
        _check(self.speed_scale > 0, "motor.speed_scale", self.speed_scale, "> 0")
        _check(self.peak_power_w > 0, "motor.peak_power_w", self.peak_power_w, "> 0")
        _check(self.max_speed_rpm > 0, "motor.max_speed_rpm", self.max_speed_rpm, "> 0")
        _check(
            0.0 < self.inverter_efficiency <= 1.0,
            "motor.inverter_efficiency",
            self.inverter_efficiency,
            "> 0 and <= 1",
        )


@dataclass(frozen=True)
class BatteryParams:
    """NiMH pack (Rint, eqs 19-24): ADVISOR ESS_NIMH6 modules, 40 in series x 3 strings.

    Three strings so that ``Voc^2 / (4 R)`` clears the paper's 60 kW (section 3.3) over
    the whole 0.4-0.6 window; the earlier 40 x 2 pack (about 44 kW) is the preset
    ``nimh6_40s2p`` (docs/model.md).
    """

    module_file: Path | None = None
    modules_in_series: int = 40
    strings_in_parallel: int = 3
    module_capacity_ah: float = 6.0
    #: share of charge current stored (ADVISOR applies it to charging); 1.0 = eq (21) as written
    coulombic_efficiency: float = 1.0
    soc_min: float = 0.4
    soc_max: float = 0.6
    max_discharge_power_w: float = 60e3
    max_charge_power_w: float = 60e3

    def __post_init__(self) -> None:
        _paths(self)
        for name in ("modules_in_series", "strings_in_parallel"):
            v = getattr(self, name)
            _check(
                isinstance(v, int) and not isinstance(v, bool) and v >= 1,
                f"battery.{name}",
                v,
                "an integer >= 1",
            )
        _finite("battery.", self, ("modules_in_series", "strings_in_parallel"))
        _check(
            self.module_capacity_ah > 0,
            "battery.module_capacity_ah",
            self.module_capacity_ah,
            "> 0",
        )
        _check(
            0.0 < self.coulombic_efficiency <= 1.0,
            "battery.coulombic_efficiency",
            self.coulombic_efficiency,
            "> 0 and <= 1",
        )
        _check(
            0.0 <= self.soc_min < self.soc_max <= 1.0,
            "battery.soc_min, soc_max",
            (self.soc_min, self.soc_max),
            "0 <= soc_min < soc_max <= 1",
        )
        _check(
            self.max_discharge_power_w > 0,
            "battery.max_discharge_power_w",
            self.max_discharge_power_w,
            "> 0",
        )
        _check(
            self.max_charge_power_w > 0,
            "battery.max_charge_power_w",
            self.max_charge_power_w,
            "> 0",
        )


_SECTIONS: dict[str, type] = {
    "vehicle": VehicleParams,
    "transmission": TransmissionParams,
    "engine": EngineParams,
    "motor": MotorParams,
    "battery": BatteryParams,
}
_FILE_FIELDS = {
    ("engine", "fuel_map_file"): ("engine_fuel_map", "components/engine_si95_bsfc.csv"),
    ("engine", "max_torque_file"): ("engine_max_torque", "components/engine_si95_max_torque.csv"),
    ("motor", "efficiency_file"): ("motor_efficiency", "components/motor_pm58_efficiency.csv"),
    ("motor", "max_torque_file"): ("motor_max_torque", "components/motor_pm58_max_torque.csv"),
    ("battery", "module_file"): ("battery_module", "components/battery_nimh6_module.csv"),
}


#: named plant configurations shipped beside plant_default.toml; ``--plant-config preset:NAME``
PRESETS: dict[str, str] = {
    "nimh6_40s2p": "plant_nimh6_40s2p.toml",  # the pack before issue 19: ~44 kW, 12 Ah
}
PRESET_PREFIX = "preset:"


@dataclass(frozen=True)
class PlantConfig:
    """Everything the plant needs besides the cycle."""

    vehicle: VehicleParams = field(default_factory=VehicleParams)
    transmission: TransmissionParams = field(default_factory=TransmissionParams)
    engine: EngineParams = field(default_factory=EngineParams)
    motor: MotorParams = field(default_factory=MotorParams)
    battery: BatteryParams = field(default_factory=BatteryParams)
    control_period_s: float = 0.1
    soc_init: float = 0.5
    #: a car that fell behind the trace aims back at it with at most this much extra
    #: acceleration (driver model; keeps the demand within the DBC's torque range)
    catch_up_accel_mps2: float = 2.0

    def __post_init__(self) -> None:
        _finite("", self, ("vehicle", "transmission", "engine", "motor", "battery"))
        _check(
            0.0 < self.control_period_s <= 10.0,
            "control_period_s",
            self.control_period_s,
            "> 0 and <= 10 s",
        )
        _check(0.0 <= self.soc_init <= 1.0, "soc_init", self.soc_init, ">= 0 and <= 1")
        _check(
            self.catch_up_accel_mps2 > 0.0, "catch_up_accel_mps2", self.catch_up_accel_mps2, "> 0"
        )

    @classmethod
    def default(cls) -> PlantConfig:
        """The SPEC / paper defaults with the packaged component data."""
        return cls()

    def with_soc_init(self, soc_init: float) -> PlantConfig:
        return replace(self, soc_init=float(soc_init))

    @classmethod
    def from_toml(cls, path: str | Path) -> PlantConfig:
        """Load a TOML file; unset keys keep their defaults, unknown keys are an error.

        Relative component file paths are resolved against the TOML file's folder.
        ``preset:NAME`` loads one of the packaged :data:`PRESETS`.
        """
        if str(path).startswith(PRESET_PREFIX):
            return cls.preset(str(path)[len(PRESET_PREFIX) :])
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError(f"{p}: plant config file not found") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{p}: plant config file unreadable ({exc})") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{p}: invalid TOML ({exc})") from None
        try:
            return cls.from_dict(data, base_dir=p.resolve().parent)
        except ConfigError as exc:
            raise ConfigError(f"{p}: {exc}") from None

    @classmethod
    def preset(cls, name: str) -> PlantConfig:
        """A packaged named configuration (:data:`PRESETS`)."""
        if name not in PRESETS:
            raise ConfigError(
                f"unknown plant preset {name!r} (known: {', '.join(sorted(PRESETS))})"
            )
        text, label = read_text(None, PRESETS[name], ConfigError)
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{label}: invalid TOML ({exc})") from None
        return cls.from_dict(data)

    @classmethod
    def from_dict(cls, data: dict[str, Any], base_dir: Path | None = None) -> PlantConfig:
        """Build from a nested mapping shaped like the TOML file (unknown keys rejected)."""
        top_scalars = {"control_period_s", "soc_init", "catch_up_accel_mps2"}
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            if key in _SECTIONS:
                if not isinstance(value, dict):
                    raise ConfigError(f"[{key}] must be a table, got {type(value).__name__}")
                kwargs[key] = _section(key, _SECTIONS[key], value, base_dir)
            elif key in top_scalars:
                kwargs[key] = _number(key, value)
            else:
                allowed = sorted(top_scalars | set(_SECTIONS))
                raise ConfigError(
                    f"unknown key {key!r} (allowed at top level: {', '.join(allowed)})"
                )
        return cls(**kwargs)

    def as_dict(self) -> dict[str, Any]:
        """Plain nested mapping (paths as strings, None for packaged data)."""
        out = asdict(self)
        for section, name in _FILE_FIELDS:
            v = out[section][name]
            out[section][name] = None if v is None else str(v)
        return out

    def component_files(self) -> dict[str, str]:
        """Which component files this configuration uses (user path or ``plant:data/...``)."""
        out: dict[str, str] = {}
        for (section, name), (label, packaged) in _FILE_FIELDS.items():
            v = getattr(getattr(self, section), name)
            out[label] = str(v) if v is not None else package_data_label(packaged)
        return out


def packaged_component(section: str, name: str) -> str:
    """Package-relative path of the packaged default for ``section.name``."""
    return _FILE_FIELDS[(section, name)][1]


def _number(key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{key} = {value!r}: must be a number")
    return float(value)


def _section(section: str, cls: type, data: dict[str, Any], base_dir: Path | None) -> Any:
    known = {f.name: f for f in fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        if key not in known:
            raise ConfigError(
                f"unknown key {section}.{key!r} (allowed in [{section}]: "
                f"{', '.join(sorted(known))})"
            )
        qual = f"{section}.{key}"
        if (section, key) in _FILE_FIELDS:
            if not isinstance(value, str) or not value:
                raise ConfigError(f"{qual} = {value!r}: must be a file path string")
            p = Path(value).expanduser()
            if not p.is_absolute() and base_dir is not None:
                p = base_dir / p
            kwargs[key] = p
        elif (section, key) == ("motor", "power_model"):
            if not isinstance(value, str):
                raise ConfigError(f"{qual} = {value!r}: must be a string")
            kwargs[key] = value
        elif (section, key) == ("transmission", "fixed_gears"):
            if not isinstance(value, bool):
                raise ConfigError(f"{qual} = {value!r}: must be true or false")
            kwargs[key] = value
        elif key in ("modules_in_series", "strings_in_parallel"):
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigError(f"{qual} = {value!r}: must be an integer")
            kwargs[key] = value
        else:
            kwargs[key] = _number(qual, value)
    return cls(**kwargs)
