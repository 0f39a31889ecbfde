"""ECMS: pick the engine operating point that minimises the equivalent fuel rate.

Cost, eqs (31)-(33), for each candidate (mode, engine speed n_e, engine torque T_e)::

    J = m_fc(n_e, T_e) + m_eqv
    m_eqv = p(SOC) * [gamma * s_dis + (1 - gamma) * s_chg] * BSFC_ref * Voc * I_batt / 3.6e6
    gamma = (1 + sign(P_batt)) / 2

``m_fc`` comes from the quantized ``engine_fuel_rate`` table (g/s). ``Voc * I_batt`` is the
battery's internal power for this candidate's ``P_batt`` (MG1 + MG2 electrical power from
the quantized MG table, eq 20, through the Rint model, eq 22): dividing by ``eta_batt *
eta_em`` when discharging and multiplying when charging, as eq (32) writes it, is exactly
what the tables and the battery model do, so the eta terms are not applied a second time.
``BSFC_ref`` (g/kWh) is the calibration constant that turns battery energy into fuel (the
paper's ``BSFC(t)``; a constant here so that an inefficient candidate cannot make its own
charging look cheap). ``p(SOC) = clamp(1 + soc_gain * (soc_ref - SOC) / ((soc_max -
soc_min) / 2), factor_min, factor_max)`` is the charge-sustaining feedback.

Candidates (bounded, :attr:`EcmsCal.candidate_count`): both modes x speeds x torques, the
speeds being the calibrated grid plus four step-dependent ones (measured speed, measured
-/+ the rate limit x period, the next synchronous speed), all clamped to the engine's speed
window. Each is checked against eqs (26)-(30) by :func:`controller.powerflow.evaluate`
(power balance through the eqs 5-12 kinematics, MG speed/torque/power limits, battery power
limits incl. Voc^2/(4R), SOC window) plus the engine's speed window, torque curve and
157 kW. Infeasible candidates are never chosen.

Which candidates may be *commanded* this step: with the engine running, only speeds the
engine reaches within the step (``|n - n_measured| <= rate * period``), in the engaged
mode, or also in the other mode when the state is synchronous and the dwell time is over
(:mod:`controller.mode`). With the engine not yet running (cranking) every speed is a
target. If the other mode's best candidate (any speed) beats the engaged mode's best by
``shift_margin_gps`` and no synchronous shift is possible now, the step *steers*: the
cheapest feasible torque at the reachable speed closest to the next synchronous speed.

Fallback (nothing feasible, e.g. a demand beyond the powertrain): the commandable candidate
with the smallest normalised limit violation (cheapest among equals), flagged ``fallback``;
the plant then limits it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .calibration import Calibration
from .interface import Inputs
from .kinematics import RADPS_PER_RPM
from .mode import is_synchronous, sync_speed_next_rpm
from .powerflow import BatteryState, evaluate

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class EngineTerms:
    speed_rpm: FloatArray
    torque_nm: FloatArray
    fuel_gps: FloatArray          # quantized engine_fuel_rate
    violation: FloatArray         # speed window, torque curve, power limit (0 = ok)


def engine_terms(cal: Calibration, speed_rpm: FloatArray, torque_nm: FloatArray) -> EngineTerms:
    lim, tab = cal.limits, cal.tables
    n, t = speed_rpm, torque_nm
    t_max = tab.engine_max_torque.lookup_array(n)
    viol = (np.maximum(lim.eng_speed_min_rpm - n, 0.0) / lim.eng_speed_min_rpm
            + np.maximum(n - lim.eng_speed_max_rpm, 0.0) / lim.eng_speed_max_rpm
            + np.maximum(t - t_max, 0.0) / np.maximum(t_max, 1.0)
            + np.maximum(t * n * RADPS_PER_RPM - lim.eng_power_max_w, 0.0) / lim.eng_power_max_w)
    return EngineTerms(n, t, tab.engine_fuel_rate.lookup_array(n, t), viol)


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
    n, t = (a.ravel() for a in np.meshgrid(grid_speeds_rpm(cal), grid_torques_nm(cal),
                                           indexing="ij"))
    terms = engine_terms(cal, n, t)
    if len(_CACHE) >= 8:
        _CACHE.clear()
    _CACHE[id(cal)] = (cal, terms)
    return terms


def soc_factor(cal: Calibration, soc: float) -> float:
    e, lim = cal.ecms, cal.limits
    half = 0.5 * (lim.soc_max - lim.soc_min)
    p = 1.0 + e.soc_gain * (e.soc_ref - soc) / half
    return min(max(p, e.factor_min), e.factor_max)


def equivalent_fuel_gps(cal: Calibration, p_chem_w: npt.ArrayLike, soc: float) -> FloatArray:
    """Eqs (32)-(33) with the SOC feedback: g/s of fuel equivalent to ``Voc * I`` watts."""
    e = cal.ecms
    p = np.asarray(p_chem_w, dtype=np.float64)
    s = np.where(p > 0.0, e.s_dis, e.s_chg)
    return soc_factor(cal, soc) * s * e.bsfc_ref_g_per_kwh * p / 3.6e6


@dataclass(frozen=True)
class EcmsResult:
    engine_speed_rpm: float
    engine_torque_nm: float
    mode: int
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


def ecms_point(cal: Calibration, batt: BatteryState, inputs: Inputs, current_mode: int,
               may_shift: bool) -> EcmsResult:
    """Cheapest feasible commandable candidate (engine on) for this step's demand."""
    lim = cal.limits
    g = grid_terms(cal)
    n0 = inputs.eng_speed_rpm
    step = lim.eng_speed_rate_max_rpm_per_s * cal.control_period_s
    n_sync = sync_speed_next_rpm(cal, inputs)
    extra_n = np.clip(np.array([n0 - step, n0, n0 + step, n_sync]),
                      lim.eng_speed_min_rpm, lim.eng_speed_max_rpm)
    en, et = (a.ravel() for a in np.meshgrid(extra_n, grid_torques_nm(cal), indexing="ij"))
    x = engine_terms(cal, en, et)
    n = np.concatenate([g.speed_rpm, x.speed_rpm])
    t = np.concatenate([g.torque_nm, x.torque_nm])
    fuel = np.concatenate([g.fuel_gps, x.fuel_gps])
    eviol = np.concatenate([g.violation, x.violation])
    k = n.size
    other_mode = 3 - current_mode
    modes = np.concatenate([np.full(k, current_mode), np.full(k, other_mode)])
    n2, t2 = np.concatenate([n, n]), np.concatenate([t, t])
    fuel2, eviol2 = np.concatenate([fuel, fuel]), np.concatenate([eviol, eviol])

    pf = evaluate(cal, batt, modes, n2 * RADPS_PER_RPM, t2, inputs.out_speed_radps,
                  inputs.out_torque_req_nm, engine_violation=eviol2)
    cost = fuel2 + equivalent_fuel_gps(cal, pf.p_chem_w, batt.soc)
    feasible = pf.violation <= 0.0
    is_cur = modes == current_mode

    running = inputs.engine_on and n0 >= lim.eng_speed_min_rpm
    reach = np.abs(n2 - n0) <= step + 1e-6 if running else np.ones(2 * k, dtype=bool)
    shift_now = may_shift and is_synchronous(cal, inputs, current_mode)
    commandable = reach & (is_cur | shift_now)

    best = _argmin(cost, commandable & feasible)
    steering = False
    if best is not None and running and may_shift and not shift_now:
        b_cur = _argmin(cost, is_cur & feasible)
        b_oth = _argmin(cost, ~is_cur & feasible)
        if b_oth is not None and (b_cur is None
                                  or cost[b_oth] < cost[b_cur] - cal.mode.shift_margin_gps):
            steer_set = commandable & feasible & is_cur
            dist = np.where(steer_set, np.abs(n2 - n_sync), np.inf)
            near = steer_set & (dist <= dist.min() + 1e-6)
            pick = _argmin(cost, near)
            if pick is not None:
                best, steering = pick, True
    fallback = best is None
    if best is None:
        pool = commandable & is_cur
        if not pool.any():          # measured speed outside the window: any engaged-mode point
            pool = is_cur
        least = pf.violation[pool].min()
        best = int(np.argmin(np.where(pool & (pf.violation <= least), cost, np.inf)))
    return EcmsResult(float(n2[best]), float(t2[best]), int(modes[best]), float(cost[best]),
                      float(fuel2[best]), float(pf.p_batt_w[best]), int(2 * k),
                      int(np.count_nonzero(feasible & commandable)), fallback, steering)
