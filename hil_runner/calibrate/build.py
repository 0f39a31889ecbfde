"""Build the controller's calibration from the plant's float component models.

This is the only place that sees both sides: it evaluates the plant's engine, motor and
battery models (the same objects the plant simulates with) at the breakpoints of the
controller's fixed-point grids, quantizes them into :mod:`controller.tables` tables,
copies the constants the controller needs (gear ratios, limits) and measures the
quantization error against the float models.

``build_calibration(plant_config)`` -> :class:`controller.calibration.Calibration`
``quantization_report(cal, plant_config)`` -> per-table worst / mean error vs the float maps

The generic core (:class:`FloatModels`, :func:`build_from_models`, :func:`report_from_models`)
takes plain callables, so tests and users can calibrate against any model.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from controller.calibration import (
    BAND_READINGS,
    Calibration,
    EcmsCal,
    FixedGearCal,
    Limits,
    ModeCal,
    Powertrain,
    RuleTable,
    SwitchCal,
    Tables,
)
from controller.tables import Axis, Table1D, Table2D

if TYPE_CHECKING:
    from plant.config import PlantConfig

FloatArray = npt.NDArray[np.float64]
Fn1 = Callable[[FloatArray], FloatArray]
Fn2 = Callable[[FloatArray, FloatArray], FloatArray]


@dataclass(frozen=True)
class FloatModels:
    """Float reference models, vectorised (numpy arrays in, arrays out).

    Engine: fuel rate g/s over (speed rpm, torque Nm) and max torque Nm over speed rpm.
    MG (both machines): electrical power W drawn from the DC bus over (signed speed rpm,
    signed torque Nm), and max torque magnitude Nm over |speed| rpm.
    Battery pack: Voc V, R_dis ohm, R_chg ohm over SOC.
    """

    engine_fuel_rate_gps: Fn2
    engine_max_torque_nm: Fn1
    engine_speed_min_rpm: float
    engine_speed_max_rpm: float
    engine_torque_peak_nm: float
    mg_elec_power_w: Fn2
    mg_max_torque_nm: Fn1
    mg_speed_max_rpm: float
    mg_torque_peak_nm: float
    batt_voc_v: Fn1
    batt_r_dis_ohm: Fn1
    batt_r_chg_ohm: Fn1
    sources: dict[str, str] = dataclasses.field(default_factory=dict)
    #: breakpoints of the source maps (after scaling); an evenly spaced one is used to align
    #: the table's breakpoints with the source's, so the tables reproduce the maps there
    engine_speed_breaks_rpm: tuple[float, ...] = ()
    engine_torque_breaks_nm: tuple[float, ...] = ()
    mg_speed_breaks_rpm: tuple[float, ...] = ()
    mg_torque_breaks_nm: tuple[float, ...] = ()
    soc_breaks: tuple[float, ...] = ()


# ------------------------------------------------------------------ the controller's grids
def even_step(breaks: tuple[float, ...]) -> float | None:
    """The spacing of an evenly spaced breakpoint list, None if it is not evenly spaced."""
    if len(breaks) < 2:
        return None
    d = np.diff(np.asarray(breaks, dtype=np.float64))
    step = float(d.mean())
    if step <= 0 or np.max(np.abs(d - step)) > 1e-9 * max(1.0, abs(step)):
        return None
    return step


def design_axis(quantity: str, unit: str, lo: float, hi: float, *, breaks: tuple[float, ...],
                refine: int, shift: int, fallback_step: float, symmetric: bool = False) -> Axis:
    """An axis covering ``lo .. hi`` with ``2**shift``-count spacing.

    If the source map's breakpoints are evenly spaced (step ``s``), the table spacing is
    ``s / 2**refine`` and one count is ``s / 2**(refine + shift)`` of ``unit``, with the
    first breakpoint on a source breakpoint, so every source breakpoint is a table
    breakpoint. Otherwise the spacing is ``fallback_step`` (a power of two in ``unit``).
    ``symmetric`` puts a breakpoint at 0 and covers ``-hi .. hi``.
    """
    src = even_step(breaks)
    step = src / 2**refine if src is not None else fallback_step
    scale = step / 2**shift
    if symmetric:
        k = int(math.ceil(hi / step - 1e-9))
        return Axis(quantity, unit, scale, -k * (1 << shift), shift, 2 * k + 1)
    origin = breaks[0] if src is not None else 0.0
    start_index = int(math.floor((lo - origin) / step + 1e-9))
    start = origin + start_index * step
    n = int(math.ceil((hi - start) / step - 1e-9)) + 1
    x0 = int(round(start / scale))
    return Axis(quantity, unit, scale, x0, shift, max(n, 2))


def engine_speed_axis(m: FloatModels) -> Axis:
    """Engine speed from the lowest running speed to the maximum (source spacing)."""
    return design_axis("engine speed", "rpm", m.engine_speed_min_rpm, m.engine_speed_max_rpm,
                       breaks=m.engine_speed_breaks_rpm, refine=0, shift=8, fallback_step=256.0)


def engine_torque_axis(m: FloatModels) -> Axis:
    """Engine torque 0 .. peak (source spacing)."""
    return design_axis("engine torque", "Nm", 0.0, m.engine_torque_peak_nm,
                       breaks=m.engine_torque_breaks_nm, refine=0, shift=8, fallback_step=16.0)


def mg_speed_axis(m: FloatModels) -> Axis:
    """Signed MG speed -max .. +max, half the source spacing (P_elec is not bilinear)."""
    return design_axis("MG speed", "rpm", 0.0, m.mg_speed_max_rpm, breaks=m.mg_speed_breaks_rpm,
                       refine=1, shift=8, fallback_step=256.0, symmetric=True)


def mg_abs_speed_axis(m: FloatModels) -> Axis:
    return design_axis("MG speed magnitude", "rpm", 0.0, m.mg_speed_max_rpm,
                       breaks=m.mg_speed_breaks_rpm, refine=0, shift=8, fallback_step=256.0)


def mg_torque_axis(m: FloatModels) -> Axis:
    """Signed MG torque -peak .. +peak, half the source spacing."""
    return design_axis("MG torque", "Nm", 0.0, m.mg_torque_peak_nm, breaks=m.mg_torque_breaks_nm,
                       refine=1, shift=8, fallback_step=8.0, symmetric=True)


def soc_axis(m: FloatModels) -> Axis:
    """SOC 0 .. 1 (source spacing)."""
    return design_axis("state of charge", "1", 0.0, 1.0, breaks=m.soc_breaks, refine=0, shift=8,
                       fallback_step=1.0 / 32.0)


def _grid2(fn: Fn2, x: Axis, y: Axis) -> FloatArray:
    xx, yy = np.meshgrid(x.breakpoints(), y.breakpoints(), indexing="ij")
    return np.asarray(fn(xx, yy), dtype=np.float64)


def build_tables(m: FloatModels) -> Tables:
    es, et = engine_speed_axis(m), engine_torque_axis(m)
    ms, ma, mt = mg_speed_axis(m), mg_abs_speed_axis(m), mg_torque_axis(m)
    sa = soc_axis(m)
    soc = sa.breakpoints()
    return Tables(
        engine_fuel_rate=Table2D.from_float("engine_fuel_rate", "g/s", es, et,
                                            np.maximum(_grid2(m.engine_fuel_rate_gps, es, et), 0.0),
                                            "uint16"),
        engine_max_torque=Table1D.from_float("engine_max_torque", "Nm", es,
                                             m.engine_max_torque_nm(es.breakpoints()), "uint16"),
        mg_elec_power=Table2D.from_float("mg_elec_power", "W", ms, mt,
                                         _grid2(m.mg_elec_power_w, ms, mt), "int16"),
        mg_max_torque=Table1D.from_float("mg_max_torque", "Nm", ma,
                                         m.mg_max_torque_nm(ma.breakpoints()), "uint16"),
        batt_voc=Table1D.from_float("batt_voc", "V", sa, m.batt_voc_v(soc), "uint16"),
        batt_r_dis=Table1D.from_float("batt_r_dis", "ohm", sa, m.batt_r_dis_ohm(soc), "uint16"),
        batt_r_chg=Table1D.from_float("batt_r_chg", "ohm", sa, m.batt_r_chg_ohm(soc), "uint16"),
    )


# ------------------------------------------------------------------ quantization error
def _dense(axis: Axis, factor: int = 4) -> FloatArray:
    return np.linspace(axis.x_min, axis.x_max, (axis.n - 1) * factor + 1)


def _stats(err: FloatArray, unit: str, span: float) -> dict[str, Any]:
    a = np.abs(err)
    return {"unit": unit, "worst_abs": float(a.max()), "mean_abs": float(a.mean()),
            "worst_pct_of_range": float(100.0 * a.max() / span) if span > 0 else 0.0,
            "points": int(a.size)}


def report_from_models(cal: Calibration, m: FloatModels) -> dict[str, dict[str, Any]]:
    """Worst and mean |quantized lookup - float model| per table.

    Evaluated on a grid 4x finer than the table's in each axis (so it includes the
    interpolation error between breakpoints, not only the 16-bit rounding), restricted to
    the region the controller uses: engine within its speed window and torque curve,
    MG within +-torque curve and speed limit, SOC within 0..1.
    """
    t = cal.tables
    out: dict[str, dict[str, Any]] = {}

    es = _dense(t.engine_fuel_rate.x)
    es = es[(es >= m.engine_speed_min_rpm) & (es <= m.engine_speed_max_rpm)]
    et = _dense(t.engine_fuel_rate.y)
    ns, ts = np.meshgrid(es, et, indexing="ij")
    keep = ts <= m.engine_max_torque_nm(ns)
    ref = np.maximum(np.asarray(m.engine_fuel_rate_gps(ns, ts)), 0.0)
    q = t.engine_fuel_rate.lookup_array(ns, ts)
    out["engine_fuel_rate"] = _stats((q - ref)[keep], "g/s",
                                     float(ref[keep].max() - ref[keep].min()))

    ref1 = m.engine_max_torque_nm(es)
    out["engine_max_torque"] = _stats(t.engine_max_torque.lookup_array(es) - ref1, "Nm",
                                      float(ref1.max() - ref1.min()))

    ms = _dense(t.mg_elec_power.x)
    ms = ms[np.abs(ms) <= m.mg_speed_max_rpm]
    mt = _dense(t.mg_elec_power.y)
    ns, ts = np.meshgrid(ms, mt, indexing="ij")
    keep = np.abs(ts) <= m.mg_max_torque_nm(np.abs(ns))
    ref = np.asarray(m.mg_elec_power_w(ns, ts))
    q = t.mg_elec_power.lookup_array(ns, ts)
    out["mg_elec_power"] = _stats((q - ref)[keep], "W", float(ref[keep].max() - ref[keep].min()))

    ma = _dense(t.mg_max_torque.x)
    ma = ma[ma <= m.mg_speed_max_rpm]
    ref1 = m.mg_max_torque_nm(ma)
    out["mg_max_torque"] = _stats(t.mg_max_torque.lookup_array(ma) - ref1, "Nm",
                                  float(ref1.max() - ref1.min()))

    soc = _dense(t.batt_voc.x)
    for name, fn, unit in (("batt_voc", m.batt_voc_v, "V"), ("batt_r_dis", m.batt_r_dis_ohm, "ohm"),
                           ("batt_r_chg", m.batt_r_chg_ohm, "ohm")):
        ref1 = fn(soc)
        tab: Table1D = getattr(t, name)
        out[name] = _stats(tab.lookup_array(soc) - ref1, unit, float(ref1.max() - ref1.min()))
    return out


# ------------------------------------------------------------------ calibration
def build_from_models(m: FloatModels, *, powertrain: Powertrain, limits: Limits,
                      control_period_s: float = 0.1, switch: SwitchCal | None = None,
                      mode: ModeCal | None = None, rb: RuleTable | None = None,
                      ecms: EcmsCal | None = None, generator: str = "hil_runner.calibrate",
                      notes: str = "") -> Calibration:
    cal = Calibration(tables=build_tables(m), powertrain=powertrain, limits=limits,
                      switch=switch or SwitchCal(), mode=mode or ModeCal(), rb=rb or RuleTable(),
                      ecms=ecms or EcmsCal(), control_period_s=control_period_s)
    md: dict[str, Any] = {"generator": generator, "sources": dict(m.sources),
                          "quantization": report_from_models(cal, m)}
    if notes:
        md["notes"] = notes
    return cal.with_metadata(**md)


def models_from_plant(plant_config: PlantConfig) -> FloatModels:
    """The plant's own float component models (``plant.components``) as :class:`FloatModels`."""
    from plant.components import load_components

    comp = load_components(plant_config)
    eng, mot, bat = comp.engine, comp.motor, comp.battery
    mg_speed_max = float(mot.max_speed_rpm)

    def mg_max_torque(n_abs_rpm: FloatArray) -> FloatArray:
        # the torque curve within the speed limit, held flat beyond it (the speed limit is a
        # separate constant), so the last table segment does not blend towards 0 Nm
        return np.asarray(mot.max_torque_nm(np.minimum(np.abs(n_abs_rpm), mg_speed_max)))

    return FloatModels(
        engine_fuel_rate_gps=eng.fuel_rate_gps,
        engine_max_torque_nm=eng.max_torque_nm,
        engine_speed_min_rpm=float(eng.min_running_speed_rpm),
        engine_speed_max_rpm=float(eng.max_speed_rpm),
        engine_torque_peak_nm=float(np.max(eng.max_torque_curve_nm)),
        mg_elec_power_w=mot.elec_power_w,
        mg_max_torque_nm=mg_max_torque,
        mg_speed_max_rpm=mg_speed_max,
        mg_torque_peak_nm=float(mot.peak_torque_nm),
        batt_voc_v=bat.open_circuit_voltage_v,
        batt_r_dis_ohm=bat.r_dis_lookup,
        batt_r_chg_ohm=bat.r_chg_lookup,
        sources=comp.files(),
        engine_speed_breaks_rpm=tuple(float(v) for v in eng.speed_axis_rpm),
        engine_torque_breaks_nm=tuple(float(v) for v in eng.torque_axis_nm),
        mg_speed_breaks_rpm=tuple(float(v) for v in mot.speed_axis_rpm),
        mg_torque_breaks_nm=tuple(float(v) for v in mot.torque_axis_nm),
        soc_breaks=tuple(float(v) for v in bat.soc_axis),
    )


def constants_from_plant(plant_config: PlantConfig) -> tuple[Powertrain, Limits]:
    tr = plant_config.transmission
    bat = plant_config.battery
    eng = plant_config.engine
    mot = plant_config.motor
    pt = Powertrain(i1=tr.i1, i2=tr.i2, final_drive=tr.final_drive,
                    tire_radius_m=plant_config.vehicle.tire_radius_m)
    lim = Limits(soc_min=bat.soc_min, soc_max=bat.soc_max,
                 batt_power_min_w=-bat.max_charge_power_w,
                 batt_power_max_w=bat.max_discharge_power_w,
                 eng_speed_min_rpm=eng.min_running_speed_rpm, eng_speed_max_rpm=eng.max_speed_rpm,
                 eng_speed_rate_max_rpm_per_s=eng.speed_rate_limit_rpm_per_s,
                 mg_speed_max_rpm=mot.max_speed_rpm, mg_power_max_w=mot.peak_power_w)
    return pt, lim


def mode_from_plant(plant_config: PlantConfig) -> ModeCal:
    """Shift tolerance: 80 % of the plant's synchronous-shift tolerance (a margin for CAN
    quantization of the measured speeds)."""
    return ModeCal(sync_tolerance_rpm=0.8 * plant_config.transmission.sync_tolerance_rpm)


#: where the shipped ECMS equivalence factor comes from (controller.calibration.EcmsCal)
ECMS_TUNING = {
    "s_dis": "= s_chg: applied to Voc*I, which already holds the path losses (docs/controller.md)",
    "s_chg": "0.905 = 0.55 x 0.935 (FTP-75) + 0.45 x 0.869 (HWFET), composite weights",
    "source": "hil-run tune ftp75|hwfet --soc-init 0.575 (default plant, eq 18), NEC -> 0 "
              "by brentq, 2026-12-15; curves in docs/results.md",
    "soc_ref": "0.575: centre of the switch rules' 0.55-0.6 engine-off band",
    "aecms": "s0 = the tuned ECMS factor; kp, ki, integral_max, s_min, s_max: defaults "
             "chosen, not tuned (docs/controller.md)",
}


def fixed_gears_from_plant(plant_config: PlantConfig) -> FixedGearCal:
    """The gears' ratios from the plant's lever model; enabled with the plant option. Off, the
    defaults (then the section is not part of the calibration: its hash is unchanged)."""
    tr = plant_config.transmission
    if not tr.fixed_gears:
        return FixedGearCal()
    from plant.transmission import FIXED_GEAR_MODES, fixed_gear

    gears = [fixed_gear(m, tr.i1, tr.i2) for m in FIXED_GEAR_MODES]
    return FixedGearCal(
        enabled=True,
        engine_ratio=tuple(g.engine_ratio for g in gears),
        mg1_ratio=tuple(g.mg1_ratio for g in gears),
        mg2_ratio=tuple(g.mg2_ratio for g in gears),
        free_machine=tuple(g.free for g in gears),
        base_mode=tuple(g.base_mode for g in gears),
        # half the plant's clutch-slip tolerance: margin for the CAN quantization of speeds
        slip_tolerance_rpm=0.5 * tr.sync_tolerance_rpm,
    )


def build_calibration(plant_config: PlantConfig,
                      band_reading: str = BAND_READINGS[0]) -> Calibration:
    """The controller calibration for this plant configuration (tables + constants).

    ``band_reading``: the torque Table 2's bands are read on (``output_shaft``, the default,
    or ``wheel``; see :class:`controller.calibration.RuleTable`)."""
    m = models_from_plant(plant_config)
    pt, lim = constants_from_plant(plant_config)
    cal = build_from_models(m, powertrain=pt, limits=lim, mode=mode_from_plant(plant_config),
                            rb=RuleTable(band_reading=band_reading),
                            control_period_s=plant_config.control_period_s)
    cal = dataclasses.replace(cal, fixed_gears=fixed_gears_from_plant(plant_config))
    return cal.with_metadata(tuning=dict(ECMS_TUNING))


def quantization_report(cal: Calibration, plant_config: PlantConfig) -> dict[str, dict[str, Any]]:
    """Per-table worst / mean error of ``cal``'s quantized tables vs the plant's float maps."""
    return report_from_models(cal, models_from_plant(plant_config))
