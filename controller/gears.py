"""Fixed-gear candidates FG1-FG4 (modes 3-6) for ECMS and A-ECMS, beside the eCVT choice.

In gear ``k`` every shaft turns with the output: ``n_e = engine_ratio[k] n_out``,
``n_mgj = mgj_ratio[k] n_out`` (:class:`controller.calibration.FixedGearCal`). The engine
torque is the only free variable; the machines carry ``X = T_out - engine_ratio T_e`` at the
output (``mg1_ratio T_mg1 + mg2_ratio T_mg2 = X``), the free machine first up to its torque
limit, the other the rest (a braked machine carries nothing: what it would have to carry
is a violation). Each candidate is the ECMS torque grid at the tied mean speed, costed
with eqs (31)-(33) exactly like an eCVT candidate (quantized fuel and MG tables, the
battery's chemical power). Scalar code in the order of the C core (ahs2_core.c,
``gear_point``) so both agree bit for bit.

The rule (:func:`gear_decision`), after the eCVT choice of the step is made:

* only when that choice is neither a fallback nor steering to a mode shift;
* candidates: the gear engaged now (``Inputs.mode``), and, when the shift dwell is over,
  each gear enterable from the step's eCVT mode whose tied speed stays
  ``speed_margin_rpm`` inside the engine's window at the start and end of the step;
* the cheapest gear is taken when it undercuts the eCVT cost by ``hysteresis_gps`` (kept
  while the eCVT cost does not undercut it by as much);
* a gear not engaged is commanded only when every clutch it closes slips at most
  ``slip_tolerance_rpm`` (:func:`slip_rpm`; the plant refuses others); until then the
  engine is steered to the tied end-of-step speed in the eCVT mode (cheapest feasible
  torque there), when it reaches it within the step and the gear also undercuts that
  eCVT point by ``hysteresis_gps`` (else steering would buy nothing).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from .calibration import Calibration
from .ecms import EcmsResult
from .interface import Decision, Inputs
from .kinematics import RADPS_PER_RPM, RPM_PER_RADPS
from .mode import out_speed_end_radps, out_speed_start_radps
from .powerflow import BatteryState, chemical_power

FIRST_GEAR_MODE = 3  # FG1; FG1..FG4 are modes 3..6
FloatArray = npt.NDArray[np.float64]


def is_gear(mode: int) -> bool:
    return FIRST_GEAR_MODE <= mode < FIRST_GEAR_MODE + 4


def base_mode(cal: Calibration, mode: int) -> int:
    """The eCVT mode a gear opens into (the mode itself for 1 and 2)."""
    return cal.fixed_gears.base_mode[mode - FIRST_GEAR_MODE] if is_gear(mode) else mode


@dataclass(frozen=True)
class GearPoint:
    cost_gps: float
    engine_torque_nm: float
    feasible: bool


def _excess(x: Any, d: float) -> Any:
    return np.maximum(x, 0.0) / d


def _mg(cal: Calibration, w: float, t: FloatArray, inv_t_ref: float
        ) -> tuple[FloatArray, FloatArray]:
    """(electrical power, violation) of one turning machine at speed ``w`` for the torques
    ``t``, elementwise as ahs2_core.c ``mg_terms``."""
    lim, tab = cal.limits, cal.tables
    n = w * RPM_PER_RADPS
    an = abs(n)
    p = tab.mg_elec_power.lookup_array(np.full(t.shape, n), t)
    v_speed = max(an - lim.mg_speed_max_rpm, 0.0) * (1.0 / lim.mg_speed_max_rpm)
    v = v_speed + np.maximum(np.abs(t) - tab.mg_max_torque.lookup(an), 0.0) * inv_t_ref
    v = v + np.maximum(np.abs(t * w) - lim.mg_power_max_w, 0.0) * (1.0 / lim.mg_power_max_w)
    return p, v


def _split(x: FloatArray, r_free: float, r_other: float,
           t_max_free: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(free machine torque, other machine torque, torque nobody can carry)."""
    t_free = np.minimum(np.maximum(x / r_free, -t_max_free), t_max_free)
    rest = x - r_free * t_free
    if r_other > 0.0:
        return t_free, rest / r_other, np.zeros_like(x)
    return t_free, np.zeros_like(x), np.abs(rest)


def _battery_violation(cal: Calibration, batt: BatteryState, p: FloatArray,
                       viol: FloatArray) -> FloatArray:
    lim = cal.limits
    viol = viol + _excess(p - batt.p_max_w, max(batt.p_max_w, 1.0))
    viol = viol + _excess(batt.p_min_w - p, max(-batt.p_min_w, 1.0))
    if batt.soc <= lim.soc_min:
        viol = viol + np.where(p > 0.0, 1e-6 + p / max(batt.p_max_w, 1.0), 0.0)
    if batt.soc >= lim.soc_max:
        viol = viol + np.where(p < 0.0, 1e-6 - p / max(-batt.p_min_w, 1.0), 0.0)
    return viol


def _torques(cal: Calibration) -> FloatArray:
    e = cal.ecms
    return e.torque_start_nm + e.torque_step_nm * np.arange(e.torque_count, dtype=np.float64)


def _engine_violation(cal: Calibration, n: float, t: FloatArray, t_max: float) -> FloatArray:
    lim = cal.limits
    return ((max(lim.eng_speed_min_rpm - n, 0.0) / lim.eng_speed_min_rpm
             + max(n - lim.eng_speed_max_rpm, 0.0) / lim.eng_speed_max_rpm)
            + _excess(t - t_max, max(t_max, 1.0))
            + _excess(t * n * RADPS_PER_RPM - lim.eng_power_max_w, lim.eng_power_max_w))


def _cheapest(cal: Calibration, batt: BatteryState, n: float, t: FloatArray, p: FloatArray,
              viol: FloatArray, factors: tuple[float, float]) -> tuple[float, float] | None:
    """(cost, torque) of the cheapest feasible point, first on ties (None: none feasible)."""
    ok = viol <= 0.0
    if not ok.any():
        return None
    fuel = cal.tables.engine_fuel_rate.lookup_array(np.full(t.shape, n), t)
    p_chem = chemical_power(batt, p)
    kk = cal.ecms.bsfc_ref_g_per_kwh / 3.6e6
    cost = fuel + np.where(p_chem > 0.0, factors[0], factors[1]) * kk * p_chem
    j = int(np.argmin(np.where(ok, cost, np.inf)))
    return float(cost[j]), float(t[j])


def gear_point(cal: Calibration, batt: BatteryState, inputs: Inputs, k: int,
               factors: tuple[float, float], inv_t_ref: float) -> GearPoint:
    """Cheapest feasible engine torque of gear index ``k`` (first index on ties)."""
    fg, tab = cal.fixed_gears, cal.tables
    w_out = inputs.out_speed_radps
    g = fg.engine_ratio[k]
    r1, r2 = fg.mg1_ratio[k], fg.mg2_ratio[k]
    n = g * w_out * RPM_PER_RADPS
    w1, w2 = r1 * w_out, r2 * w_out
    free1 = fg.free_machine[k] == 1
    t_max_free = tab.mg_max_torque.lookup(abs((w1 if free1 else w2) * RPM_PER_RADPS))
    t = _torques(cal)
    eviol = _engine_violation(cal, n, t, tab.engine_max_torque.lookup(n))
    x = inputs.out_torque_req_nm - g * t
    if free1:
        t1, t2, stuck = _split(x, r1, r2, t_max_free)
    else:
        t2, t1, stuck = _split(x, r2, r1, t_max_free)
    # a braked machine draws nothing; the torque it cannot take is its violation
    zero = np.zeros_like(t)
    p1, v1 = _mg(cal, w1, t1, inv_t_ref) if r1 > 0.0 else (zero, stuck * inv_t_ref)
    p2, v2 = _mg(cal, w2, t2, inv_t_ref) if r2 > 0.0 else (zero, stuck * inv_t_ref)
    p = p1 + p2
    viol = v1 + v2
    viol = viol + eviol
    best = _cheapest(cal, batt, n, t, p, _battery_violation(cal, batt, p, viol), factors)
    return GearPoint(0.0, 0.0, False) if best is None else GearPoint(best[0], best[1], True)


def slip_rpm(cal: Calibration, inputs: Inputs, k: int) -> float:
    """Largest slip (rpm) of the clutches gear ``k`` closes, from the eCVT mode engaged now:
    engine, MG1 and MG2 against their tied speeds at the start of the step (the plant's
    entry test; MG speeds magnify an engine-speed error, by 1/D = 2.5 for MG2 in mode 2)."""
    from .kinematics import mg_speeds

    fg, pt = cal.fixed_gears, cal.powertrain
    w_s = out_speed_start_radps(cal, inputs)
    n0 = inputs.eng_speed_rpm
    w1, w2 = (float(v) for v in mg_speeds(inputs.mode, n0 * RADPS_PER_RPM, w_s, pt.i1, pt.i2))
    return max(abs(n0 - fg.engine_ratio[k] * w_s * RPM_PER_RADPS),
               abs(w1 - fg.mg1_ratio[k] * w_s) * RPM_PER_RADPS,
               abs(w2 - fg.mg2_ratio[k] * w_s) * RPM_PER_RADPS)


def _in_window(cal: Calibration, n_rpm: float) -> bool:
    lim, m = cal.limits, cal.fixed_gears.speed_margin_rpm
    return lim.eng_speed_min_rpm + m <= n_rpm <= lim.eng_speed_max_rpm - m


def _reachable(cal: Calibration, inputs: Inputs, mode: int,
               may_shift: bool) -> Iterator[tuple[int, float]]:
    """(gear index, engine-to-output ratio) of each gear engaged or enterable now whose tied
    engine speed stays inside the running window over the whole step."""
    fg = cal.fixed_gears
    w_s = out_speed_start_radps(cal, inputs)
    w_end = out_speed_end_radps(cal, inputs)
    for k in range(4):
        engaged = inputs.mode == FIRST_GEAR_MODE + k
        if not engaged and not (may_shift and fg.enterable_from(k, mode)):
            continue
        g = fg.engine_ratio[k]
        if (_in_window(cal, g * w_s * RPM_PER_RADPS)
                and _in_window(cal, g * w_end * RPM_PER_RADPS)):
            yield k, g


def _steer(cal: Calibration, batt: BatteryState, inputs: Inputs, mode: int, n: float,
           inv_t_ref: float, factors: tuple[float, float]) -> tuple[float, float] | None:
    """(cost, torque) of the cheapest feasible torque at engine speed ``n`` in eCVT ``mode``
    (None: none)."""
    from .kinematics import mg_speeds, mg_torques

    pt, tab = cal.powertrain, cal.tables
    w1, w2 = (float(v) for v in mg_speeds(mode, n * RADPS_PER_RPM, inputs.out_speed_radps,
                                           pt.i1, pt.i2))
    t = _torques(cal)
    t1, t2 = (np.asarray(v, dtype=np.float64) * np.ones_like(t)
              for v in mg_torques(mode, t, inputs.out_torque_req_nm, pt.i1, pt.i2))
    eviol = _engine_violation(cal, n, t, tab.engine_max_torque.lookup(n))
    p1, v1 = _mg(cal, w1, t1, inv_t_ref)
    p2, v2 = _mg(cal, w2, t2, inv_t_ref)
    p = p1 + p2
    viol = v1 + v2
    viol = viol + eviol
    return _cheapest(cal, batt, n, t, p, _battery_violation(cal, batt, p, viol), factors)


def gear_decision(cal: Calibration, batt: BatteryState, inputs: Inputs, mode: int,
                  may_shift: bool, factors: tuple[float, float], ecvt: EcmsResult,
                  d: Decision) -> Decision:
    """The step's decision with the fixed gears considered (``d``: the eCVT decision)."""
    fg, lim = cal.fixed_gears, cal.limits
    if not fg.enabled or ecvt.fallback or ecvt.steering:
        return d
    inv_t_ref = 1.0 / max(float(cal.tables.mg_max_torque.values().max()), 1e-9)
    best_k, best = -1, GearPoint(0.0, 0.0, False)
    for k, _g in _reachable(cal, inputs, mode, may_shift):
        pt = gear_point(cal, batt, inputs, k, factors, inv_t_ref)
        if pt.feasible and (best_k < 0 or pt.cost_gps < best.cost_gps):
            best_k, best = k, pt
    if best_k < 0:
        return d
    gear = FIRST_GEAR_MODE + best_k
    engaged = inputs.mode == gear
    margin = fg.hysteresis_gps
    if not (best.cost_gps <= ecvt.cost_gps + margin if engaged
            else best.cost_gps < ecvt.cost_gps - margin):
        return d
    n_end = fg.engine_ratio[best_k] * out_speed_end_radps(cal, inputs) * RPM_PER_RADPS
    n0 = inputs.eng_speed_rpm
    running = inputs.engine_on and n0 >= lim.eng_speed_min_rpm
    if engaged or (running and slip_rpm(cal, inputs, best_k) <= fg.slip_tolerance_rpm):
        return Decision(True, gear, n_end, best.engine_torque_nm, reason=d.reason + "+gear")
    step = lim.eng_speed_rate_max_rpm_per_s * cal.control_period_s
    if not running or not math.fabs(n_end - n0) <= step:
        return d
    steer = _steer(cal, batt, inputs, mode, n_end, inv_t_ref, factors)
    # steering pays only if the gear also beats the eCVT mode at its own tied speed
    if steer is None or not best.cost_gps < steer[0] - margin:
        return d
    return Decision(True, mode, n_end, steer[1], reason=d.reason + "+gear_steer")


def rb_gear_decision(cal: Calibration, inputs: Inputs, mode: int, may_shift: bool,
                     d: Decision) -> Decision:
    """RB's fixed-gear rule, after its eCVT decision ``d`` (Table 2 speed and torque).

    Table 2 names the engine speed RB finds efficient for the demand; a gear runs the
    engine at its tied speed, so RB takes the candidate gear (engaged, or enterable from the
    planned mode after the dwell, tied speed inside the window) whose tied mean speed is
    nearest Table 2's, if it is within ``rb_speed_band`` (kept within the band plus
    ``rb_band_hysteresis``), at Table 2's engine power ``P = T n`` (torque ``P / n_tied``,
    within the torque curve). Entry and steering as for ECMS (:func:`gear_decision`).
    """
    fg, lim = cal.fixed_gears, cal.limits
    if not fg.enabled or "+steer" in d.reason:
        return d
    n_rule, p_rule = d.engine_speed_rpm, d.engine_torque_nm * d.engine_speed_rpm
    best_k, best_dev = -1, 0.0
    for k, g in _reachable(cal, inputs, mode, may_shift):
        n = g * inputs.out_speed_radps * RPM_PER_RADPS
        if p_rule / n > cal.tables.engine_max_torque.lookup(n):
            continue
        dev = abs(n - n_rule) / n_rule
        engaged = inputs.mode == FIRST_GEAR_MODE + k
        band = fg.rb_speed_band + (fg.rb_band_hysteresis if engaged else 0.0)
        if dev <= band and (best_k < 0 or dev < best_dev):
            best_k, best_dev = k, dev
    if best_k < 0:
        return d
    gear = FIRST_GEAR_MODE + best_k
    g = fg.engine_ratio[best_k]
    n_end = g * out_speed_end_radps(cal, inputs) * RPM_PER_RADPS
    n_mean = g * inputs.out_speed_radps * RPM_PER_RADPS
    n0 = inputs.eng_speed_rpm
    running = inputs.engine_on and n0 >= lim.eng_speed_min_rpm
    if inputs.mode == gear or (running and slip_rpm(cal, inputs, best_k) <= fg.slip_tolerance_rpm):
        return Decision(True, gear, n_end, p_rule / n_mean, reason=d.reason + "+gear")
    step = lim.eng_speed_rate_max_rpm_per_s * cal.control_period_s
    if not running or not math.fabs(n_end - n0) <= step:
        return d
    return Decision(True, mode, n_end, p_rule / n_end, reason=d.reason + "+gear_steer")
