"""The controller's calibration: its only knowledge of the powertrain.

A :class:`Calibration` holds the fixed-point tables (engine fuel rate and torque limit, MG
electrical power and torque limit, battery pack Voc / R_dis / R_chg) and the constants
(gear ratios, limits, engine-switch thresholds, mode-shift hysteresis, the paper's Table 2,
the ECMS factors and candidate grid). It is stored as TOML:

``[calibration]``  format name, ``version``, ``control_period_s``, ``content_hash``
``[powertrain]`` ``[limits]`` ``[switch]`` ``[mode]`` ``[rb]`` ``[ecms]``  constants
``[tables.<name>]``  one fixed-point table each (see :mod:`controller.tables`)
``[metadata]``  provenance and measured quantization error; informational, not hashed

Reading is strict: an unknown or missing key, a wrong type, a wrong format version or a
``content_hash`` that does not match the content raises :class:`CalibrationError` with one
line naming the file and the problem.  ``content_hash`` may be omitted from a hand-edited
file (it is then computed); if present it must match.

Hashes (both over the canonical JSON of everything except ``metadata``, so they do not
depend on formatting, comments or provenance): ``content_hash`` = ``"sha256:<hex>"``;
``hash`` = CRC-32 as an int (its low 16 bits go into ``CTRL_HELLO``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
import typing
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import tomli_w

from .errors import CalibrationError, TableError
from .tables import Axis, Table1D, Table2D

__all__ = [
    "FORMAT",
    "VERSION",
    "BAND_READINGS",
    "AecmsCal",
    "Calibration",
    "CalibrationError",
    "EcmsCal",
    "FixedGearCal",
    "Limits",
    "ModeCal",
    "Powertrain",
    "RuleTable",
    "SwitchCal",
    "Tables",
]

FORMAT = "ahs2-ecu-calibration"
VERSION = 2  # 2: [aecms] section, mode.shift_margin_gps gone (ECMS takes RB's mode rule)
DEFAULT_RESOURCE = "data/calibration.toml"


# --------------------------------------------------------------------------- sections
@dataclass(frozen=True)
class Powertrain:
    """Transmission constants (SPEC section 3 defaults; the paper gives no numbers)."""

    i1: float = 0.40             # R_S1 / R_R1, eq (13)
    i2: float = 0.50             # R_S2 / R_R2, eq (14)
    final_drive: float = 3.0     # K_f
    tire_radius_m: float = 0.352  # Table 1

    def __post_init__(self) -> None:
        for k in ("i1", "i2", "final_drive", "tire_radius_m"):
            _positive(self, k)
        if 1.0 - self.i1 - self.i1 * self.i2 <= 0.0:
            raise CalibrationError(f"powertrain: 1 - i1 - i1*i2 must be > 0 for mode 2 (eqs 9-12), "
                                   f"got i1={self.i1}, i2={self.i2}")

    @property
    def sync_ratio(self) -> float:
        """w_e / w_out at the synchronous point (w_MG1 = 0): (1-i1)(1+i2)/i2."""
        return (1.0 - self.i1) * (1.0 + self.i2) / self.i2


@dataclass(frozen=True)
class Limits:
    """Operating limits, eqs (27)-(30) and SPEC section 3."""

    soc_min: float = 0.40
    soc_max: float = 0.60
    batt_power_min_w: float = -60_000.0   # charging limit (negative)
    batt_power_max_w: float = 60_000.0    # discharging limit; also Voc^2/(4 R_dis) at run time
    eng_speed_min_rpm: float = 1000.0     # no load below 1000 rpm (SPEC 3)
    eng_speed_max_rpm: float = 6000.0
    eng_power_max_w: float = 157_000.0    # eq (29)
    eng_speed_rate_max_rpm_per_s: float = 3000.0  # how fast the engine follows its set-point
    mg_speed_max_rpm: float = 10_000.0    # PM58 speed axis x2.5
    mg_power_max_w: float = 60_000.0      # eq (30), per machine, mechanical

    def __post_init__(self) -> None:
        if not 0.0 <= self.soc_min < self.soc_max <= 1.0:
            raise CalibrationError(f"limits: need 0 <= soc_min < soc_max <= 1, "
                                   f"got {self.soc_min}, {self.soc_max}")
        if not self.batt_power_min_w < 0.0 < self.batt_power_max_w:
            raise CalibrationError("limits: need batt_power_min_w < 0 < batt_power_max_w")
        if not 0.0 < self.eng_speed_min_rpm < self.eng_speed_max_rpm:
            raise CalibrationError("limits: need 0 < eng_speed_min_rpm < eng_speed_max_rpm")
        for k in ("eng_power_max_w", "eng_speed_rate_max_rpm_per_s", "mg_speed_max_rpm",
                  "mg_power_max_w"):
            _positive(self, k)


@dataclass(frozen=True)
class SwitchCal:
    """Engine on/off rules (paper section 3.4 / Figure 10) plus the documented defaults."""

    v_low_kph: float = 20.0            # mode 1: below this the engine is inefficient
    v_high_kph: float = 40.0
    soc_off_low_speed: float = 0.45    # mode 1, v < 20 km/h: off when SOC >= 0.45
    soc_off_mid_speed: float = 0.55    # mode 1, 20 <= v < 40 km/h: off when SOC >= 0.55
    soc_off_high_speed: float = 0.60   # mode 1, v >= 40 km/h: off when SOC >= 0.6
    soc_on_max_mode2: float = 0.60     # mode 2: on while SOC <= 0.6
    soc_latch_set: float = 0.60        # SOC > 0.6: engine off and latched ...
    soc_latch_release: float = 0.55    # ... until SOC < 0.55 (back to the start block)
    zero_demand_torque_nm: float = 0.0  # out_torque_req <= this: engine off (braking, standstill)
    min_on_time_s: float = 2.0         # anti-chatter (paper silent)
    min_off_time_s: float = 2.0
    ev_power_margin: float = 0.9       # EV counts as feasible up to this share of the battery
                                       # discharge limit (the engine needs ~0.4 s to crank)

    def __post_init__(self) -> None:
        if not 0.0 <= self.v_low_kph <= self.v_high_kph:
            raise CalibrationError("switch: need 0 <= v_low_kph <= v_high_kph")
        if not self.soc_latch_release <= self.soc_latch_set:
            raise CalibrationError("switch: need soc_latch_release <= soc_latch_set")
        if self.min_on_time_s < 0 or self.min_off_time_s < 0:
            raise CalibrationError("switch: minimum on/off times must be >= 0")
        if not 0.0 < self.ev_power_margin <= 1.0:
            raise CalibrationError("switch: ev_power_margin must be in (0, 1]")


@dataclass(frozen=True)
class ModeCal:
    """Mode 1 / mode 2 selection around the synchronous ratio (see controller/mode.py)."""

    sync_hysteresis: float = 0.05      # rb: want 2 below R_sync*(1-h)*n_out, 1 above R_sync*(1+h)
    sync_tolerance_rpm: float = 80.0   # shift only while |w_MG1| <= this (plant books >100 rpm)
    ev_shift_gain_w: float = 3000.0    # EV: off-sync shift when the other mode draws this much less
    min_dwell_s: float = 1.0           # minimum time between two shifts
    min_out_speed_radps: float = 1.0   # below this the ratio is undefined: mode 1

    def __post_init__(self) -> None:
        if not 0.0 <= self.sync_hysteresis < 0.5:
            raise CalibrationError("mode: sync_hysteresis must be in [0, 0.5)")
        for k in ("sync_tolerance_rpm", "ev_shift_gain_w", "min_dwell_s",
                  "min_out_speed_radps"):
            if not getattr(self, k) >= 0.0:
                raise CalibrationError(f"mode: {k} must be >= 0")


TABLE2_TORQUE_EDGES_NM = (30.0, 50.0, 75.0, 100.0, 125.0, 150.0, 175.0, 200.0, 250.0, 300.0)
TABLE2_SOC_EDGES = (0.4, 0.5)
TABLE2_ENGINE_TORQUE_NM = (
    (25.0, 25.0, 25.0),
    (45.0, 45.0, 25.0),
    (140.0, 140.0, 100.0),
    (150.0, 140.0, 130.0),
    (155.0, 145.0, 130.0),
    (170.0, 160.0, 160.0),
    (185.0, 180.0, 170.0),
    (180.0, 160.0, 140.0),
    (180.0, 160.0, 140.0),
    (180.0, 150.0, 130.0),
    (235.0, 235.0, 235.0),
)
TABLE2_ENGINE_SPEED_RPM = tuple((s, s, s) for s in (
    1400.0, 1500.0, 1700.0, 1700.0, 1800.0, 1800.0, 1900.0, 2000.0, 2100.0, 2200.0, 2000.0))


#: what Table 2's torque bands are read on ("Engine Output Required Torque" is ambiguous):
#: the transmission output shaft torque demand (before the final drive) or the wheel torque
#: (after it, K_f times larger)
BAND_READINGS = ("output_shaft", "wheel")


@dataclass(frozen=True)
class RuleTable:
    """The paper's Table 2: torque band x SOC band -> engine torque and speed set-points.

    Row ``r`` holds ``torque_edges_nm[r-1] <= T < torque_edges_nm[r]`` (row 0 everything below
    the first edge, the last row everything at or above the last edge); column ``c`` likewise
    on ``soc_edges``. Every band includes its lower edge and excludes its upper edge.
    ``band_reading`` names the torque ``T`` is (:data:`BAND_READINGS`). At its default it is
    left out of the file and of the hashes, so calibrations from before it read unchanged.
    """

    torque_edges_nm: tuple[float, ...] = TABLE2_TORQUE_EDGES_NM
    soc_edges: tuple[float, ...] = TABLE2_SOC_EDGES
    engine_torque_nm: tuple[tuple[float, ...], ...] = TABLE2_ENGINE_TORQUE_NM
    engine_speed_rpm: tuple[tuple[float, ...], ...] = TABLE2_ENGINE_SPEED_RPM
    band_reading: str = BAND_READINGS[0]

    def __post_init__(self) -> None:
        if self.band_reading not in BAND_READINGS:
            raise CalibrationError(f"rb: band_reading must be one of {', '.join(BAND_READINGS)}, "
                                   f"got {self.band_reading!r}")
        for name in ("torque_edges_nm", "soc_edges"):
            e = getattr(self, name)
            if any(b <= a for a, b in zip(e, e[1:], strict=False)):
                raise CalibrationError(f"rb: {name} must be strictly increasing")
        rows, cols = len(self.torque_edges_nm) + 1, len(self.soc_edges) + 1
        for name in ("engine_torque_nm", "engine_speed_rpm"):
            t = getattr(self, name)
            if len(t) != rows or any(len(r) != cols for r in t):
                raise CalibrationError(f"rb: {name} must be {rows} rows x {cols} columns")


@dataclass(frozen=True)
class EcmsCal:
    """ECMS, eqs (31)-(33): equivalence factors, SOC feedback and the candidate grid.

    ``s_dis`` and ``s_chg`` multiply the battery's chemical power ``Voc * I``, which
    already carries this step's path losses (machines, inverter, battery), so they are
    equal: a second, direction-dependent factor would count the round-trip loss twice
    (docs/controller.md, "Equivalence factor"). The value is the charge-sustaining one
    found by ``hil-run tune`` (provenance in the calibration file's ``metadata.tuning``).
    """

    # charge-sustaining value from `hil-run tune` (FTP-75 0.935, HWFET 0.869 from SOC 0.575),
    # weighted 0.55 / 0.45 like the composite: 0.905 (metadata.tuning in the shipped file)
    s_dis: float = 0.905               # equivalence factor, discharging (gamma = 1)
    s_chg: float = 0.905               # equivalence factor, charging (gamma = 0): = s_dis
    bsfc_ref_g_per_kwh: float = 250.0  # BSFC in eq (32): fuel value of one kWh of battery energy
    soc_ref: float = 0.575             # SOC target: centre of the switch rules' 0.55-0.6 band
    soc_gain: float = 0.5              # p = 1 + gain * (soc_ref - soc) / ((soc_max - soc_min) / 2)
    factor_min: float = 0.2            # p clamped to [factor_min, factor_max]
    factor_max: float = 3.0
    speed_start_rpm: float = 1000.0    # candidate engine speeds: start + k * step, k < count
    speed_step_rpm: float = 200.0
    speed_count: int = 21
    torque_start_nm: float = 10.0      # candidate engine torques: start + k * step, k < count
    torque_step_nm: float = 10.0
    torque_count: int = 27

    def __post_init__(self) -> None:
        for k in ("s_dis", "s_chg", "bsfc_ref_g_per_kwh", "speed_step_rpm", "torque_step_nm",
                  "factor_max"):
            _positive(self, k)
        if not 0.0 <= self.factor_min <= self.factor_max:
            raise CalibrationError("ecms: need 0 <= factor_min <= factor_max")
        if self.speed_count < 1 or self.torque_count < 1:
            raise CalibrationError("ecms: speed_count and torque_count must be >= 1")
        if self.torque_start_nm < 0:
            raise CalibrationError("ecms: torque_start_nm must be >= 0 (engine torque >= 0)")

    @property
    def candidate_count(self) -> int:
        """Worst-case number of (speed, torque) points evaluated per decision.

        One mode (chosen first by the RB mode rule) x (the speed grid + 4 step-dependent
        speeds: measured -rate*dt, measured, measured + rate*dt, next synchronous speed) x
        the torque grid.
        """
        return (self.speed_count + 4) * self.torque_count


@dataclass(frozen=True)
class AecmsCal:
    """Adaptive ECMS (Onori, Serrao, Rizzoni): the equivalence factor from a PI on SOC.

    ``s = clamp(s0 + kp e + ki I, s_min, s_max)``, ``e = ecms.soc_ref - SOC``,
    ``I = clamp(I + e dt, -integral_max, integral_max)`` (SOC s, kept in ``Memory``). One
    factor for both directions (see :class:`EcmsCal`); the rest is the ECMS of
    :mod:`controller.ecms` with the same tables, candidates and ``bsfc_ref_g_per_kwh``.
    """

    s0: float = 0.905                  # feed-forward factor: the tuned ECMS value
    kp: float = 4.0                    # per unit SOC error: 0.05 below soc_ref -> s + 0.2
    ki: float = 0.02                   # per SOC s: kp / ki = 200 s, slower than a city trip
    integral_max: float = 15.0         # SOC s: ki * I within +-0.3 (anti-windup)
    s_min: float = 0.5
    s_max: float = 2.0

    def __post_init__(self) -> None:
        for k in ("s0", "s_max"):
            _positive(self, k)
        for k in ("kp", "ki", "integral_max", "s_min"):
            if not getattr(self, k) >= 0.0:
                raise CalibrationError(f"aecms: {k} must be >= 0")
        if not self.s_min <= self.s0 <= self.s_max:
            raise CalibrationError("aecms: need s_min <= s0 <= s_max")


@dataclass(frozen=True)
class EcmsFreeCal:
    """ecms-free (:mod:`controller.ecms_free`): engine on/off, mode and point in one minimisation.

    The factor is A-ECMS's PI form with these gains; a start is worth it when the engine-on
    advantage over EV, held ``horizon_s``, repays the crank energy ``engine_inertia_kgm2
    w_min^2 / 2`` (at the factor) plus ``start_hysteresis_g``; a stop likewise. The gains are
    chosen once for every cycle (docs/controller.md). The section may be absent: these defaults.
    """

    s0: float = 1.0
    kp: float = 4.0
    ki: float = 0.02
    integral_max: float = 15.0
    s_min: float = 0.5
    s_max: float = 2.0
    engine_inertia_kgm2: float = 0.2   # the cranked inertia (engine side)
    horizon_s: float = 5.0             # how long a start's advantage is counted on
    start_hysteresis_g: float = 0.2    # fuel-equivalent margin on a start or a stop
    mode_hysteresis_gps: float = 0.02  # a mode change must save this much
    start_power_share: float = 0.9     # EV above this share of the discharge limit: start
    start_torque_share: float = 0.9    # EV above this share of a machine's torque limit: start

    def __post_init__(self) -> None:
        for k in ("s0", "s_max", "horizon_s"):
            _positive(self, k)
        for k in ("kp", "ki", "integral_max", "s_min", "engine_inertia_kgm2",
                  "start_hysteresis_g", "mode_hysteresis_gps"):
            if not getattr(self, k) >= 0.0:
                raise CalibrationError(f"ecms_free: {k} must be >= 0")
        for k in ("start_power_share", "start_torque_share"):
            v = getattr(self, k)
            if not 0.0 < v <= 1.0:
                raise CalibrationError(f"ecms_free: {k} must be in (0, 1], got {v!r}")
        if not self.s_min <= self.s0 <= self.s_max:
            raise CalibrationError("ecms_free: need s_min <= s0 <= s_max")


@dataclass(frozen=True)
class FixedGearCal:
    """The fixed gears FG1-FG4 (commanded as modes 3-6), index 0..3 = FG1..FG4.

    Ratios to the output shaft speed (the plant's lever model, written by the calibration
    generator): ``engine_ratio`` w_e/w_out, ``mg1_ratio`` / ``mg2_ratio`` w_mgj/w_out (0 =
    braked). ``free_machine`` takes the machines' torque share first, the other the rest;
    ``base_mode`` is the eCVT mode the gear is entered from and opens into (a gear with MG1
    braked, FG2, is entered from either). ``enabled`` False (the default, and then the section
    is left out of the file and the hash) means no strategy ever commands a gear.
    RB takes the gear whose tied speed is nearest Table 2's speed when it is within
    ``rb_speed_band`` of it (kept within ``rb_speed_band + rb_band_hysteresis``), at Table 2's
    engine power. A gear is taken (ECMS, A-ECMS) when its cheapest feasible point undercuts the
    eCVT choice by ``hysteresis_gps`` and left when the eCVT choice undercuts it by as much; it
    is commanded once the engine speed is within ``slip_tolerance_rpm`` of the tied speed (the
    step before, the engine is steered there), and only while the tied speed keeps
    ``speed_margin_rpm`` inside the engine's speed window. See docs/controller.md.
    """

    enabled: bool = False
    engine_ratio: tuple[float, ...] = (3.0, 1.8, 1.0, 0.6)
    mg1_ratio: tuple[float, ...] = (3.0, 0.0, 1.0, 1.5)
    mg2_ratio: tuple[float, ...] = (3.0, 3.0, 1.0, 0.0)
    free_machine: tuple[int, ...] = (2, 2, 2, 1)
    base_mode: tuple[int, ...] = (1, 2, 2, 2)
    hysteresis_gps: float = 0.002
    slip_tolerance_rpm: float = 50.0
    speed_margin_rpm: float = 100.0
    rb_speed_band: float = 0.10        # rb: a gear whose tied speed is within +-10 % of Table 2's
    rb_band_hysteresis: float = 0.05   # rb: ... and kept while within +-(10 + 5) %

    def __post_init__(self) -> None:
        for k in ("engine_ratio", "mg1_ratio", "mg2_ratio", "free_machine", "base_mode"):
            if len(getattr(self, k)) != 4:
                raise CalibrationError(f"fixed_gears: {k} must have 4 entries (FG1-FG4)")
        for i in range(4):
            if not self.engine_ratio[i] > 0.0:
                raise CalibrationError(f"fixed_gears: engine_ratio[{i}] must be > 0")
            if self.free_machine[i] not in (1, 2) or self.base_mode[i] not in (1, 2):
                raise CalibrationError(f"fixed_gears: free_machine[{i}] and base_mode[{i}] "
                                       "must be 1 or 2")
            if not (self.mg1_ratio[i] >= 0.0 and self.mg2_ratio[i] >= 0.0):
                raise CalibrationError(f"fixed_gears: machine ratios [{i}] must be >= 0")
            free = self.mg1_ratio[i] if self.free_machine[i] == 1 else self.mg2_ratio[i]
            if not free > 0.0:
                raise CalibrationError(f"fixed_gears: the free machine of FG{i + 1} is braked")
        for k in ("hysteresis_gps", "slip_tolerance_rpm", "speed_margin_rpm", "rb_speed_band",
                  "rb_band_hysteresis"):
            if not getattr(self, k) >= 0.0:
                raise CalibrationError(f"fixed_gears: {k} must be >= 0")

    def enterable_from(self, index: int, mode: int) -> bool:
        """May gear ``index`` be entered from eCVT ``mode`` (its base mode; FG2 from both)?"""
        return self.base_mode[index] == mode or self.mg1_ratio[index] == 0.0


TABLE_NAMES = ("engine_fuel_rate", "engine_max_torque", "mg_elec_power", "mg_max_torque",
               "batt_voc", "batt_r_dis", "batt_r_chg")
TABLE_KINDS = {"engine_fuel_rate": "2d", "engine_max_torque": "1d", "mg_elec_power": "2d",
               "mg_max_torque": "1d", "batt_voc": "1d", "batt_r_dis": "1d", "batt_r_chg": "1d"}


@dataclass(frozen=True)
class Tables:
    """The fixed-point maps.

    ``engine_fuel_rate``  g/s over (engine speed rpm, engine torque Nm)
    ``engine_max_torque`` Nm over engine speed rpm
    ``mg_elec_power``     W drawn from the battery bus (inverter included; negative when
                          generating) over (MG speed rpm, MG torque Nm), both signed
    ``mg_max_torque``     Nm (magnitude, both quadrants) over |MG speed| rpm
    ``batt_voc`` / ``batt_r_dis`` / ``batt_r_chg``  pack V / ohm over SOC
    """

    engine_fuel_rate: Table2D
    engine_max_torque: Table1D
    mg_elec_power: Table2D
    mg_max_torque: Table1D
    batt_voc: Table1D
    batt_r_dis: Table1D
    batt_r_chg: Table1D

    def __post_init__(self) -> None:
        for name in TABLE_NAMES:
            t = getattr(self, name)
            want = Table2D if TABLE_KINDS[name] == "2d" else Table1D
            if not isinstance(t, want):
                raise CalibrationError(f"tables.{name}: expected a {want.__name__}")

    def items(self) -> list[tuple[str, Table1D | Table2D]]:
        return [(n, getattr(self, n)) for n in TABLE_NAMES]


def _positive(obj: object, key: str) -> None:
    v = getattr(obj, key)
    if not (math.isfinite(v) and v > 0):
        sec = type(obj).__name__
        raise CalibrationError(f"{sec}.{key} must be > 0, got {v!r}")


# --------------------------------------------------------------------------- calibration
@dataclass(frozen=True)
class Calibration:
    tables: Tables
    powertrain: Powertrain = Powertrain()
    limits: Limits = Limits()
    switch: SwitchCal = SwitchCal()
    mode: ModeCal = ModeCal()
    rb: RuleTable = RuleTable()
    ecms: EcmsCal = EcmsCal()
    aecms: AecmsCal = AecmsCal()
    fixed_gears: FixedGearCal = FixedGearCal()
    ecms_free: EcmsFreeCal = EcmsFreeCal()
    control_period_s: float = 0.1
    version: int = VERSION
    metadata: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        if self.version != VERSION:
            raise CalibrationError(f"calibration format version {self.version} not supported "
                                   f"(this controller reads version {VERSION})")
        if not (math.isfinite(self.control_period_s) and self.control_period_s > 0):
            raise CalibrationError(f"control_period_s must be > 0, got {self.control_period_s!r}")

    # ---- identity
    def content_dict(self) -> dict[str, Any]:
        """Everything that changes the controller's behaviour (all but ``metadata``)."""
        out: dict[str, Any] = {
            "calibration": {"format": FORMAT, "version": self.version,
                            "control_period_s": self.control_period_s},
        }
        for sec in _SECTIONS:
            out[sec] = _section_to_dict(getattr(self, sec))
        if self.fixed_gears != FixedGearCal():  # absent at the default: old hashes hold
            out["fixed_gears"] = _section_to_dict(self.fixed_gears)
        if self.ecms_free != EcmsFreeCal():  # likewise
            out["ecms_free"] = _section_to_dict(self.ecms_free)
        out["tables"] = {name: t.to_dict() for name, t in self.tables.items()}
        return out

    def _canonical(self) -> bytes:
        cached = self.__dict__.get("_canonical_bytes")
        if cached is None:
            cached = json.dumps(self.content_dict(), sort_keys=True, separators=(",", ":"),
                                allow_nan=False).encode("utf-8")
            object.__setattr__(self, "_canonical_bytes", cached)
        return typing.cast(bytes, cached)

    @property
    def rb_band_scale(self) -> float:
        """Table 2's band torque per unit of output-shaft torque demand: 1, or K_f for the
        wheel reading (the Python and C cores both multiply by it, so they agree bit for bit)."""
        return self.powertrain.final_drive if self.rb.band_reading == "wheel" else 1.0

    @property
    def content_hash(self) -> str:
        return "sha256:" + hashlib.sha256(self._canonical()).hexdigest()

    @property
    def hash(self) -> int:
        """CRC-32 of the canonical content (the low 16 bits go into CTRL_HELLO)."""
        return zlib.crc32(self._canonical()) & 0xFFFFFFFF

    def with_metadata(self, **entries: Any) -> Calibration:
        md = dict(self.metadata)
        md.update(entries)
        return dataclasses.replace(self, metadata=md)

    # ---- TOML
    def to_dict(self) -> dict[str, Any]:
        d = self.content_dict()
        d["calibration"]["content_hash"] = self.content_hash
        ordered: dict[str, Any] = {"calibration": d.pop("calibration")}
        ordered.update(d)
        if self.metadata:
            ordered["metadata"] = _plain(self.metadata)
        return ordered

    def to_toml(self) -> str:
        head = ("# AHS-II ECU calibration (controller/calibration.py), built by\n"
                "# hil_runner/calibrate.py from the plant's component maps.\n"
                "# physical = raw * scale + offset; axis breakpoints are x0 + i * 2**shift\n"
                "# counts, one count = scale axis units.\n")
        return head + tomli_w.dumps(self.to_dict())

    def save(self, path: str | Path) -> None:
        p = Path(path)
        tmp = p.with_name(p.name + ".tmp")
        tmp.write_text(self.to_toml(), encoding="utf-8")
        tmp.replace(p)

    @classmethod
    def loads(cls, text: str, where: str = "<string>") -> Calibration:
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise CalibrationError(f"calibration file {where}: not valid TOML ({exc})") from None
        return cls.from_dict(data, where)

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise CalibrationError(f"calibration file {p}: cannot read ({exc})") from None
        return cls.loads(text, str(p))

    @classmethod
    def load_default(cls) -> Calibration:
        """The calibration shipped as package data (``controller/data/calibration.toml``)."""
        res = resources.files("controller").joinpath(DEFAULT_RESOURCE)
        try:
            text = res.read_text(encoding="utf-8")
        except OSError as exc:
            raise CalibrationError(f"calibration file controller/{DEFAULT_RESOURCE}: cannot read "
                                   f"({exc}); build one with 'hil-run calibrate'") from None
        return cls.loads(text, f"controller/{DEFAULT_RESOURCE}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "<dict>") -> Calibration:
        """Strict reader; every problem raises one ``CalibrationError`` naming ``where``."""
        try:
            return _from_dict(data)
        except _KeyProblem as exc:
            raise CalibrationError(f"calibration file {where}: {exc}") from None
        except (CalibrationError, TableError) as exc:
            raise CalibrationError(f"calibration file {where}: {exc}") from None


_METADATA_KEYS = ("generator", "plant_config", "sources", "quantization", "notes", "tuning")
_SECTIONS = ("powertrain", "limits", "switch", "mode", "rb", "ecms", "aecms")
_SECTION_TYPES: dict[str, type] = {"powertrain": Powertrain, "limits": Limits, "switch": SwitchCal,
                                   "mode": ModeCal, "rb": RuleTable, "ecms": EcmsCal,
                                   "aecms": AecmsCal}


#: keys a file may omit (then the field's default); written only when not at the default
_OPTIONAL_KEYS: dict[type, tuple[str, ...]] = {RuleTable: ("band_reading",)}


def _section_to_dict(obj: Any) -> dict[str, Any]:
    optional = _OPTIONAL_KEYS.get(type(obj), ())
    return _plain({f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)
                   if not (f.name in optional and getattr(obj, f.name) == f.default)})


def _plain(v: Any) -> Any:
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    if hasattr(v, "item") and not isinstance(v, str | bytes):   # numpy scalars
        return v.item()
    return v


# --------------------------------------------------------------------------- strict reader
class _KeyProblem(Exception):
    pass


def _keys(d: Any, where: str, required: tuple[str, ...], optional: tuple[str, ...] = ()) -> None:
    if not isinstance(d, Mapping):
        raise _KeyProblem(f"'{where}' must be a table, got {type(d).__name__}")
    for k in d:
        if k not in required and k not in optional:
            raise _KeyProblem(f"unknown key '{where + '.' if where else ''}{k}'")
    for k in required:
        if k not in d:
            raise _KeyProblem(f"missing key '{where + '.' if where else ''}{k}'")


def _typed(v: Any, tp: Any, where: str) -> Any:
    if tp is float:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise _KeyProblem(f"'{where}' must be a number, got {v!r}")
        if not math.isfinite(v):
            raise _KeyProblem(f"'{where}' must be finite, got {v!r}")
        return float(v)
    if tp is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise _KeyProblem(f"'{where}' must be an integer, got {v!r}")
        return v
    if tp is bool:
        if not isinstance(v, bool):
            raise _KeyProblem(f"'{where}' must be true or false, got {v!r}")
        return v
    if tp is str:
        if not isinstance(v, str):
            raise _KeyProblem(f"'{where}' must be a string, got {v!r}")
        return v
    origin = typing.get_origin(tp)
    if origin is tuple:
        (inner, _ell) = typing.get_args(tp)
        if not isinstance(v, list):
            raise _KeyProblem(f"'{where}' must be an array, got {v!r}")
        return tuple(_typed(x, inner, f"{where}[{i}]") for i, x in enumerate(v))
    raise _KeyProblem(f"'{where}': unsupported field type {tp!r}")  # pragma: no cover


def _read_section(cls: type, d: Any, where: str) -> Any:
    hints = typing.get_type_hints(cls)
    optional = _OPTIONAL_KEYS.get(cls, ())
    names = tuple(f.name for f in dataclasses.fields(cls) if f.name not in optional)
    _keys(d, where, names, optional)
    kwargs = {n: _typed(d[n], hints[n], f"{where}.{n}") for n in names + optional if n in d}
    try:
        return cls(**kwargs)
    except CalibrationError as exc:
        raise _KeyProblem(str(exc)) from None


def _read_axis(d: Any, where: str) -> Axis:
    _keys(d, where, ("quantity", "unit", "scale", "x0", "shift", "n"))
    try:
        return Axis(quantity=_typed(d["quantity"], str, f"{where}.quantity"),
                    unit=_typed(d["unit"], str, f"{where}.unit"),
                    scale=_typed(d["scale"], float, f"{where}.scale"),
                    x0=_typed(d["x0"], int, f"{where}.x0"),
                    shift=_typed(d["shift"], int, f"{where}.shift"),
                    n=_typed(d["n"], int, f"{where}.n"))
    except TableError as exc:
        raise _KeyProblem(f"{where}: {exc}") from None


def _read_table(name: str, d: Any) -> Table1D | Table2D:
    where = f"tables.{name}"
    kind = TABLE_KINDS[name]
    common = ("kind", "unit", "dtype", "scale", "offset", "raw")
    _keys(d, where, common + (("x", "y") if kind == "2d" else ("x",)))
    if d["kind"] != kind:
        raise _KeyProblem(f"'{where}.kind' must be '{kind}', got {d['kind']!r}")
    unit = _typed(d["unit"], str, f"{where}.unit")
    dtype = _typed(d["dtype"], str, f"{where}.dtype")
    scale = _typed(d["scale"], float, f"{where}.scale")
    offset = _typed(d["offset"], float, f"{where}.offset")
    x = _read_axis(d["x"], f"{where}.x")
    try:
        if kind == "1d":
            raw1 = _typed(d["raw"], tuple[int, ...], f"{where}.raw")
            return Table1D(name, unit, dtype, scale, offset, x, raw1)
        y = _read_axis(d["y"], f"{where}.y")
        raw2 = _typed(d["raw"], tuple[tuple[int, ...], ...], f"{where}.raw")
        return Table2D(name, unit, dtype, scale, offset, x, y, raw2)
    except TableError as exc:
        raise _KeyProblem(str(exc)) from None


def _from_dict(data: Mapping[str, Any]) -> Calibration:
    _keys(data, "", ("calibration", "tables") + _SECTIONS, ("metadata", "fixed_gears", "ecms_free"))
    head = data["calibration"]
    _keys(head, "calibration", ("format", "version", "control_period_s"), ("content_hash",))
    if head["format"] != FORMAT:
        raise _KeyProblem(f"'calibration.format' is {head['format']!r}, expected {FORMAT!r}")
    version = _typed(head["version"], int, "calibration.version")
    if version != VERSION:
        raise _KeyProblem(f"format version {version} not supported "
                          f"(this controller reads version {VERSION})")
    sections = {s: _read_section(_SECTION_TYPES[s], data[s], s) for s in _SECTIONS}
    if "fixed_gears" in data:
        sections["fixed_gears"] = _read_section(FixedGearCal, data["fixed_gears"], "fixed_gears")
    if "ecms_free" in data:
        sections["ecms_free"] = _read_section(EcmsFreeCal, data["ecms_free"], "ecms_free")
    tdata = data["tables"]
    _keys(tdata, "tables", TABLE_NAMES)
    read = {n: _read_table(n, tdata[n]) for n in TABLE_NAMES}

    def t1(name: str) -> Table1D:
        t = read[name]
        if not isinstance(t, Table1D):
            raise _KeyProblem(f"'tables.{name}' must be a 1-D table")
        return t

    def t2(name: str) -> Table2D:
        t = read[name]
        if not isinstance(t, Table2D):
            raise _KeyProblem(f"'tables.{name}' must be a 2-D table")
        return t

    tables = Tables(engine_fuel_rate=t2("engine_fuel_rate"),
                    engine_max_torque=t1("engine_max_torque"),
                    mg_elec_power=t2("mg_elec_power"), mg_max_torque=t1("mg_max_torque"),
                    batt_voc=t1("batt_voc"), batt_r_dis=t1("batt_r_dis"),
                    batt_r_chg=t1("batt_r_chg"))
    metadata = data.get("metadata", {})
    if not isinstance(metadata, Mapping):
        raise _KeyProblem("'metadata' must be a table")
    _keys(metadata, "metadata", (), _METADATA_KEYS)
    cal = Calibration(tables=tables, control_period_s=_typed(head["control_period_s"], float,
                                                             "calibration.control_period_s"),
                      version=version, metadata=dict(metadata), **sections)
    stated = head.get("content_hash")
    if stated is not None and stated != cal.content_hash:
        raise _KeyProblem(f"content_hash {stated} does not match the content ({cal.content_hash}); "
                          "the file was edited: fix it or delete the content_hash line")
    return cal
