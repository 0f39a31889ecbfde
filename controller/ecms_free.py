"""ecms-free: one minimisation decides engine on/off, the mode and the engine point.

The paper's ECMS (:mod:`controller.ecms`) minimises eq (31) only over the engine point, inside
the rule-based on/off switch (:mod:`controller.switch`) and mode rule
(:func:`controller.strategy.mode_plan`). Here every step compares, at one equivalence
factor ``s``, the equivalent fuel rate of

* **EV** (engine off) in the mode :func:`controller.mode.ev_mode` keeps or takes:
  ``J_ev = m_eqv(P_chem)`` (no fuel);
* **engine on** in each eCVT mode the step can use: the engaged one, and the other when a
  shift is allowed (dwell over) and synchronous now. Each is :func:`ecms_point`'s cheapest
  feasible commandable candidate, ``J_on(m) = m_fc + m_eqv``; the fixed gears
  (:func:`controller.gears.gear_decision`) are then offered against the eCVT choice as ECMS does.

**Starting costs what it costs.** An engine at rest is cranked to ``eng_speed_min_rpm`` at
the rate limit (``n_crank`` steps without fuel or torque, the battery paying its kinetic
energy ``E = J_e w_min^2 / 2``; the plant gives it back through MG1 at the stop). The start
is worth it only if the engine-on advantage over EV, held for ``horizon_s``, repays that:
start when ``(J_ev - J_on) * horizon_s > C_start`` with ``C_start = s k E + h`` (``k`` the
factor's g/J, ``h`` the hysteresis ``start_hysteresis_g``). Stopping is judged the same way
(a stop is followed by a start), so the state is kept unless the other one is cheaper by the
amortised start cost: dwell is cost, not a timer.

**Hard cases.** EV infeasible (demand beyond the machines or the battery) starts the engine at
once. A start already commanded is not cancelled while the engine cranks (it cannot deliver
anything yet, and stopping mid-crank wastes the energy spent).

**Mode.** With the engine on, the mode whose best candidate is cheaper by
``mode_hysteresis_gps`` is wanted; a shift is made only when synchronous, otherwise the engine
is steered to the synchronous speed (as :func:`controller.strategy.mode_plan` does).

**Equivalence factor.** A-ECMS's PI on SOC (:func:`controller.ecms.aecms_factor`) with its own
gains (``[ecms_free]`` in the calibration), chosen once for all cycles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .calibration import Calibration
from .ecms import EcmsResult, ecms_point
from .gears import gear_decision
from .interface import Decision, Inputs, Memory
from .mode import ev_mode, is_synchronous
from .powerflow import BatteryState, PowerFlow


@dataclass(frozen=True)
class FreeChoice:
    decision: Decision
    j_ev_gps: float
    j_on_gps: float
    factor: float


def factor(cal: Calibration, soc: float, integral: float) -> float:
    f = cal.ecms_free
    s = f.s0 + f.kp * (cal.ecms.soc_ref - soc) + f.ki * integral
    return min(max(s, f.s_min), f.s_max)


def free_integral_next(cal: Calibration, soc: float, integral: float) -> float:
    """The factor's integrator after this step: ``I + (soc_ref - SOC) dt``, clamped."""
    lim = cal.ecms_free.integral_max
    i = integral + (cal.ecms.soc_ref - soc) * cal.control_period_s
    return min(max(i, -lim), lim)


def start_cost_g(cal: Calibration, s: float) -> float:
    """Equivalent fuel (g) of one start: the crank's kinetic energy at ``s``, plus hysteresis."""
    w = cal.limits.eng_speed_min_rpm * math.pi / 30.0
    e_j = 0.5 * cal.ecms_free.engine_inertia_kgm2 * w * w
    return s * cal.ecms.bsfc_ref_g_per_kwh / 3.6e6 * e_j + cal.ecms_free.start_hysteresis_g


def _ev_cost(cal: Calibration, ev: PowerFlow, idx: int, s: float) -> float:
    if not ev.violation[idx] <= 0.0:
        return math.inf
    p = float(ev.p_chem_w[idx])
    return s * cal.ecms.bsfc_ref_g_per_kwh / 3.6e6 * p


def _engine_on(cal: Calibration, batt: BatteryState, inputs: Inputs, memory: Memory,
               may_shift: bool, s: float) -> tuple[int, EcmsResult]:
    cur = memory.mode
    best = ecms_point(cal, batt, inputs, cur, False, (s, s))
    # an engine at rest starts in the engaged mode (EV shifts are ev_mode's): the other
    # mode is weighed only while the engine turns
    if not (may_shift and memory.engine_on):
        return cur, best
    other = 3 - cur
    alt = ecms_point(cal, batt, inputs, other, False, (s, s))
    if alt.fallback or not alt.cost_gps < best.cost_gps - cal.ecms_free.mode_hysteresis_gps:
        return cur, best
    if best.fallback or is_synchronous(cal, inputs, cur):
        return other, alt
    return cur, ecms_point(cal, batt, inputs, cur, True, (s, s))


def free_decision(cal: Calibration, batt: BatteryState, inputs: Inputs, memory: Memory,
                  ev: PowerFlow, ev_feasible: bool, may_shift: bool,
                  integral: float) -> FreeChoice:
    s = factor(cal, inputs.soc, integral)
    cur = memory.mode - 1
    sync = may_shift and is_synchronous(cal, inputs, memory.mode)
    ev_m = ev_mode((float(ev.p_batt_w[0]), float(ev.p_batt_w[1])),
                   (float(ev.violation[0]), float(ev.violation[1])), memory.mode, sync,
                   may_shift, cal.mode.ev_shift_gain_w)
    j_ev = _ev_cost(cal, ev, ev_m - 1, s) if ev_feasible else math.inf
    del cur
    mode, on = _engine_on(cal, batt, inputs, memory, may_shift, s)
    j_on = on.cost_gps if not on.fallback else math.inf
    cranking = memory.engine_on and inputs.eng_speed_rpm < cal.limits.eng_speed_min_rpm
    band = start_cost_g(cal, s) / cal.ecms_free.horizon_s
    if not ev_feasible:
        want, reason = True, "ev_infeasible"
    elif memory.engine_on and cranking:
        want, reason = True, "cranking"
    elif memory.engine_on:
        want = not (j_ev < j_on - band)
        reason = "cost_on" if want else "cost_stop"
    else:
        want = j_on < j_ev - band
        reason = "cost_start" if want else "cost_ev"
    if not want:
        d = Decision(False, ev_m, 0.0, 0.0, reason=reason)
    else:
        d = Decision(True, mode, on.engine_speed_rpm, on.engine_torque_nm, fallback=on.fallback,
                     reason=reason + ("+steer" if on.steering else ""))
        d = gear_decision(cal, batt, inputs, mode, may_shift, (s, s), on, d)
    return FreeChoice(d, j_ev, j_on, s)
