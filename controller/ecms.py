"""ECMS: pick the engine operating point that minimises the equivalent fuel rate.

The mode comes first (paper section 3.4: "In ECMS, the mode of operation should be
determined first"), from the same rule as RB (:func:`controller.strategy.mode_plan`); this
module then chooses the engine speed and torque *within that mode*. Cost, eqs (31)-(33),
for each candidate (n_e, T_e)::

    J = m_fc(n_e, T_e) + m_eqv
    m_eqv = [gamma * S_dis + (1 - gamma) * S_chg] * BSFC_ref * Voc * I_batt / 3.6e6
    gamma = (1 + sign(P_batt)) / 2

``m_fc`` comes from the quantized ``engine_fuel_rate`` table (g/s). ``Voc * I_batt`` is the
battery's internal (chemical) power for this candidate's ``P_batt`` (MG1 + MG2 electrical
power from the quantized MG table, eq 20, through the Rint model, eq 22): it already holds
this step's machine, inverter and battery losses, which is what eq (32)'s ``eta_batt
eta_em`` stand for, so they are not applied again. ``S_dis``, ``S_chg`` are the factors of
this step: ECMS ``p(SOC) * s_dis`` / ``p(SOC) * s_chg`` with ``p(SOC) = clamp(1 + soc_gain
* (soc_ref - SOC) / ((soc_max - soc_min) / 2), factor_min, factor_max)``; A-ECMS one PI
factor for both (:func:`aecms_factor`). ``BSFC_ref`` (g/kWh) is a calibration constant (the
paper's ``BSFC(t)``; a constant so an inefficient candidate cannot make its own charging
look cheap).

Candidates (bounded, :attr:`EcmsCal.candidate_count`): speeds x torques in the one mode,
the speeds being the calibrated grid plus four step-dependent ones (measured speed,
measured -/+ the rate limit x period, the next synchronous speed), all clamped to the
engine's speed window. Each is checked against eqs (26)-(30) by
:func:`controller.powerflow.evaluate` plus the engine's speed window, torque curve and
157 kW (precomputed for the fixed grid). Infeasible candidates are never chosen.

Commandable this step: with the engine running, only speeds the engine reaches within
the step (``|n - n_measured| <= rate * period``), and only those are evaluated (at most 3
grid speeds + the 4 step-dependent ones); while cranking every speed is a target, which is
the worst case, :attr:`EcmsCal.candidate_count`.
When the mode rule wants a shift that is not synchronous yet, the step *steers*: the
cheapest feasible torque at the reachable speed closest to the next synchronous speed.

Fallback (nothing feasible, e.g. a demand beyond the powertrain): the commandable candidate
with the smallest normalised limit violation (cheapest among equals), flagged ``fallback``;
the plant then limits it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from .calibration import Calibration
from .interface import Inputs
from .kinematics import RADPS_PER_RPM
from .mode import sync_speed_next_rpm
from .powerflow import BatteryState, evaluate_grid

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class EngineTerms:
    """Engine side of the candidates ``speeds x torques``, shape ``(len(speeds), len(torques))``."""

    speed_rpm: FloatArray         # the speed axis, (S,)
    torque_nm: FloatArray         # the torque axis, (T,)
    fuel_gps: FloatArray          # quantized engine_fuel_rate, (S, T)
    violation: FloatArray         # speed window, torque curve, power limit (0 = ok), (S, T)


def engine_terms(cal: Calibration, speed_rpm: FloatArray, torque_nm: FloatArray) -> EngineTerms:
    """Fuel and engine-limit violation of every (speed, torque) pair of two 1-D axes."""
    lim, tab = cal.limits, cal.tables
    n = np.asarray(speed_rpm, dtype=np.float64).ravel()
    t = np.asarray(torque_nm, dtype=np.float64).ravel()
    t_max = tab.engine_max_torque.lookup_finite(n)[:, None]
    v_speed = (np.maximum(lim.eng_speed_min_rpm - n, 0.0) / lim.eng_speed_min_rpm
               + np.maximum(n - lim.eng_speed_max_rpm, 0.0) / lim.eng_speed_max_rpm)
    viol = (v_speed[:, None]
            + np.maximum(t[None, :] - t_max, 0.0) / np.maximum(t_max, 1.0)
            + np.maximum(np.outer(n, t) * RADPS_PER_RPM - lim.eng_power_max_w, 0.0)
            / lim.eng_power_max_w)
    return EngineTerms(n, t, tab.engine_fuel_rate.lookup_outer(n, t), viol)


def grid_speeds_rpm(cal: Calibration) -> FloatArray:
    e = cal.ecms
    return e.speed_start_rpm + e.speed_step_rpm * np.arange(e.speed_count, dtype=np.float64)


def grid_torques_nm(cal: Calibration) -> FloatArray:
    e = cal.ecms
    return e.torque_start_nm + e.torque_step_nm * np.arange(e.torque_count, dtype=np.float64)


_CACHE: dict[int, tuple[Calibration, EngineTerms]] = {}


def grid_terms(cal: Calibration) -> EngineTerms:
    """Engine terms of the fixed speed x torque grid (memoised per calibration object)."""
    hit = _CACHE.get(id(cal))
    if hit is not None and hit[0] is cal:
        return hit[1]
    terms = engine_terms(cal, grid_speeds_rpm(cal), grid_torques_nm(cal))
    if len(_CACHE) >= 8:
        _CACHE.clear()
    _CACHE[id(cal)] = (cal, terms)
    return terms


_LAST_EXTRA: list[tuple[Calibration, bytes, EngineTerms]] = []


def _extra_terms(cal: Calibration, speeds: FloatArray, torques: FloatArray) -> EngineTerms:
    """:func:`engine_terms` of a step's four extra speeds, kept for the step's next call
    (ecms-free prices two modes at the same speeds: the same numbers, computed once)."""
    key = speeds.tobytes()
    hit = _LAST_EXTRA[0] if _LAST_EXTRA else None  # one read: another thread may replace it
    if hit is not None and hit[0] is cal and hit[1] == key:
        return hit[2]
    terms = few_speed_terms(cal, speeds, torques)
    _LAST_EXTRA[:] = [(cal, key, terms)]
    return terms


_TORQUE_AXIS: dict[int, tuple[Calibration, FloatArray, FloatArray,
                              tuple[IntArray, IntArray]]] = {}


def _fuel_planes(cal: Calibration, torques: FloatArray) -> tuple[IntArray, IntArray]:
    """The fuel table's :meth:`~controller.tables.Table2D.column_planes` at ``torques``,
    memoised for the one torque grid a calibration has (another array is done afresh)."""
    hit = _TORQUE_AXIS.get(id(cal))
    if hit is not None and hit[0] is cal and (hit[1] is torques or
                                              np.array_equal(hit[2], torques)):
        return hit[3]
    planes = cal.tables.engine_fuel_rate.column_planes(torques)
    if len(_TORQUE_AXIS) >= 8:
        _TORQUE_AXIS.clear()
    # the array itself (the grid's, asked every step: an identity test) and a copy (the
    # values it was located at, should anyone change the array)
    _TORQUE_AXIS[id(cal)] = (cal, torques, np.array(torques, dtype=np.float64), planes)
    return planes


def few_speed_terms(cal: Calibration, speed_rpm: FloatArray, torque_nm: FloatArray) -> EngineTerms:
    """:func:`engine_terms` for a handful of (finite) speeds, the same bits: the per-speed
    terms as floats (a scalar lookup is :meth:`~controller.tables.Table1D.lookup_finite`'s
    value), the torque axis located once per calibration."""
    lim, tab = cal.limits, cal.tables
    n = np.asarray(speed_rpm, dtype=np.float64).ravel()
    t = np.asarray(torque_nm, dtype=np.float64).ravel()
    n_min, n_max, p_max = lim.eng_speed_min_rpm, lim.eng_speed_max_rpm, lim.eng_power_max_w
    t_lim = tab.engine_max_torque.lookup
    fuel = tab.engine_fuel_rate
    locate = fuel.x.locate
    to_raw = fuel.x.to_raw
    t_max, t_div, v_speed, seg, wgt = [], [], [], [], []
    for v in n.tolist():
        tm = t_lim(v)
        t_max.append(tm)
        t_div.append(max(tm, 1.0))
        v_speed.append(max(n_min - v, 0.0) / n_min + max(v - n_max, 0.0) / n_max)
        i, f = locate(to_raw(v))
        seg.append(i)
        wgt.append(f)
    col = np.array(t_max)[:, None]
    viol = (np.array(v_speed)[:, None]
            + np.maximum(t[None, :] - col, 0.0) / np.array(t_div)[:, None]
            + np.maximum(n[:, None] * t[None, :] * RADPS_PER_RPM - p_max, 0.0) / p_max)
    z = fuel.lookup_rows(_fuel_planes(cal, torque_nm), np.array(seg), np.array(wgt))
    return EngineTerms(n, t, z, viol)


def soc_factor(cal: Calibration, soc: float) -> float:
    e, lim = cal.ecms, cal.limits
    half = 0.5 * (lim.soc_max - lim.soc_min)
    p = 1.0 + e.soc_gain * (e.soc_ref - soc) / half
    return min(max(p, e.factor_min), e.factor_max)


def ecms_factors(cal: Calibration, soc: float) -> tuple[float, float]:
    """ECMS (S_dis, S_chg) of this step: the calibrated factors times the SOC feedback."""
    p = soc_factor(cal, soc)
    return p * cal.ecms.s_dis, p * cal.ecms.s_chg


class PiGains(Protocol):
    """A SOC-feedback PI factor's gains (:class:`AecmsCal`, :class:`EcmsFreeCal`)."""

    @property
    def s0(self) -> float: ...
    @property
    def kp(self) -> float: ...
    @property
    def ki(self) -> float: ...
    @property
    def integral_max(self) -> float: ...
    @property
    def s_min(self) -> float: ...
    @property
    def s_max(self) -> float: ...


def pi_integral_next(cal: Calibration, gains: PiGains, soc: float, integral: float) -> float:
    """A PI factor's integrator after this step: ``I + (soc_ref - SOC) dt``, clamped."""
    lim = gains.integral_max
    i = integral + (cal.ecms.soc_ref - soc) * cal.control_period_s
    return min(max(i, -lim), lim)


def pi_factor(cal: Calibration, gains: PiGains, soc: float, integral: float) -> float:
    """``clamp(s0 + kp e + ki I, s_min, s_max)``, ``e = soc_ref - SOC``."""
    s = gains.s0 + gains.kp * (cal.ecms.soc_ref - soc) + gains.ki * integral
    return min(max(s, gains.s_min), gains.s_max)


def aecms_integral_next(cal: Calibration, soc: float, integral: float) -> float:
    """The A-ECMS integrator after this step (:func:`pi_integral_next`, ``[aecms]``)."""
    return pi_integral_next(cal, cal.aecms, soc, integral)


def aecms_factor(cal: Calibration, soc: float, integral: float) -> float:
    """A-ECMS factor (:func:`pi_factor`, ``[aecms]``)."""
    return pi_factor(cal, cal.aecms, soc, integral)


def equivalent_fuel_gps(cal: Calibration, p_chem_w: npt.ArrayLike, s_dis: float,
                        s_chg: float) -> FloatArray:
    """Eqs (32)-(33): g/s of fuel equivalent to ``Voc * I`` watts at factors S_dis / S_chg."""
    p = np.asarray(p_chem_w, dtype=np.float64)
    k = cal.ecms.bsfc_ref_g_per_kwh / 3.6e6
    return np.where(p > 0.0, s_dis * k, s_chg * k) * p


@dataclass(frozen=True)
class EcmsResult:
    engine_speed_rpm: float
    engine_torque_nm: float
    cost_gps: float
    fuel_gps: float
    p_batt_w: float
    n_evaluated: int
    n_feasible: int
    fallback: bool
    steering: bool


def _argmin(cost: FloatArray, mask: BoolArray) -> int | None:
    if not mask.any():
        return None
    return int(np.argmin(np.where(mask, cost, np.inf)))


def ecms_point(cal: Calibration, batt: BatteryState, inputs: Inputs, mode: int, steer: bool,
               factors: tuple[float, float]) -> EcmsResult:
    """Cheapest feasible commandable candidate in ``mode`` (engine on) for this demand.

    ``steer``: the mode rule wants the other mode and the state is not synchronous yet, so
    the speed nearest the next synchronous speed is taken (cheapest torque there).
    ``factors``: (S_dis, S_chg) of eq (32) for this step.
    """
    lim = cal.limits
    g = grid_terms(cal)
    n0 = inputs.eng_speed_rpm
    step = lim.eng_speed_rate_max_rpm_per_s * cal.control_period_s
    n_sync = sync_speed_next_rpm(cal, inputs)
    lo, hi = lim.eng_speed_min_rpm, lim.eng_speed_max_rpm
    # np.clip's values (max, then min) on four floats
    extra_n = np.array([min(max(v, lo), hi) for v in (n0 - step, n0, n0 + step, n_sync)])
    x = _extra_terms(cal, extra_n, g.torque_nm)
    running = inputs.engine_on and n0 >= lim.eng_speed_min_rpm
    torques = g.torque_nm
    n_t = torques.size
    if running:
        # a running engine can only be commanded to speeds it reaches this step, and with
        # the mode fixed first nothing else takes part in the choice: skip the other grid
        # speeds (those kept are reachable by this very test)
        rows = np.abs(g.speed_rpm - n0) <= step + 1e-6
        speeds = np.concatenate([g.speed_rpm[rows], extra_n])
        fuel = np.concatenate([g.fuel_gps[rows], x.fuel_gps]).ravel()
        eviol = np.concatenate([g.violation[rows], x.violation])
        reach = np.abs(speeds - n0) <= step + 1e-6
    else:
        speeds = np.concatenate([g.speed_rpm, extra_n])
        fuel = np.concatenate([g.fuel_gps, x.fuel_gps]).ravel()
        eviol = np.concatenate([g.violation, x.violation])
        reach = None  # every candidate is commandable

    pf = evaluate_grid(cal, batt, mode, speeds * RADPS_PER_RPM, torques, inputs.out_speed_radps,
                       inputs.out_torque_req_nm, eviol)
    cost = fuel + equivalent_fuel_gps(cal, pf.p_chem_w, *factors)
    # candidate k is (speeds[k // T], torques[k % T])
    feasible = pf.violation <= 0.0
    ok = (feasible if reach is None
          else (feasible.reshape(speeds.size, n_t) & reach[:, None]).ravel())
    best = _argmin(cost, ok)
    steering = False
    if best is not None and running and steer:
        n = np.repeat(speeds, n_t)
        dist = np.where(ok, np.abs(n - n_sync), np.inf)
        pick = _argmin(cost, ok & (dist <= dist.min() + 1e-6))
        if pick is not None:
            best, steering = pick, True
    fallback = best is None
    if best is None:
        commandable = (np.ones(cost.size, dtype=bool) if reach is None
                       else np.repeat(reach, n_t))
        pool = commandable if commandable.any() else np.ones(cost.size, dtype=bool)
        least = pf.violation[pool].min()
        best = int(np.argmin(np.where(pool & (pf.violation <= least), cost, np.inf)))
    return EcmsResult(float(speeds[best // n_t]), float(torques[best % n_t]), float(cost[best]),
                      float(fuel[best]), float(pf.p_batt_w[best]), int(cost.size),
                      int(np.count_nonzero(ok)), fallback, steering)
