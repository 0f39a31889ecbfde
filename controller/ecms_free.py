"""ecms-free: one minimisation decides engine on/off, the mode and the engine point.

The paper's ECMS (:mod:`controller.ecms`) minimises eq (31) only over the engine point, inside
the rule-based on/off switch (:mod:`controller.switch`) and mode rule
(:func:`controller.strategy.mode_plan`). Here every step compares, at one equivalence
factor ``s``, the equivalent fuel rate of

* **EV** (engine off) in the mode :func:`controller.mode.ev_mode` keeps or takes:
  ``J_ev = m_eqv(P_chem)`` (no fuel);
* **engine on** in each eCVT mode the step can use: a running engine in the engaged mode, and
  in the other once the shift dwell is over (below, **Mode**); an engine at rest in a mode it
  can be cranked in (:func:`start_mode`, the other one too after the dwell). Each is
  :func:`ecms_point`'s cheapest feasible commandable candidate, ``J_on(m) = m_fc + m_eqv``;
  the fixed gears (:func:`controller.gears.gear_decision`) are then offered against the eCVT
  choice as ECMS does.

**Starting costs what it costs.** An engine at rest is cranked to ``eng_speed_min_rpm`` at
the rate limit (``n_crank`` steps without fuel or torque, the battery paying its kinetic
energy ``E = J_e w_min^2 / 2``; the plant gives it back through MG1 at the stop). The start
is worth it only if the engine-on advantage over EV, held for ``horizon_s``, repays that:
start when ``(J_ev - J_on) * horizon_s > C_start`` with ``C_start = s k E + h`` (``k`` the
factor's g/J, ``h`` the hysteresis ``start_hysteresis_g``). Stopping is judged the same way
(a stop is followed by a start), so the state is kept unless the other one is cheaper by the
amortised start cost: dwell is cost, not a timer.

**Hard cases.** EV infeasible (demand beyond the machines or the battery) starts the engine at
once. So does EV without headroom (:func:`headroom_ok`: the next crank step,
:func:`crank_flows`, above ``start_power_share`` of the discharge limit or
``start_torque_share`` of a machine's torque limit), and it keeps a running engine on: the
crank takes ``ceil(n_min / (rate dt) + 1/2) - 1`` = 3 steps without engine torque, and a
demand that rises meanwhile would fall short of the trace. These are the strategy's
departures from its cost rule made for drivability (reason ``ev_headroom``, counted in the
node's report). The engine starts in a mode that can crank it (:func:`start_mode`: mode 1
at speed cannot, MG1 turns near its speed limit). A start already commanded is not
cancelled while the engine cranks (it delivers nothing yet; stopping wastes the crank).

**Mode.** With the engine on, the mode whose best candidate is cheaper by
``mode_hysteresis_gps`` is wanted; a shift is made only when synchronous, otherwise the engine
is steered to the synchronous speed (as :func:`controller.strategy.mode_plan` does).

**Equivalence factor.** A-ECMS's PI on SOC (:func:`controller.ecms.pi_factor`) with its own
gains (``[ecms_free]`` in the calibration), chosen once for all cycles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .calibration import Calibration
from .ecms import EcmsResult, ecms_point, pi_factor, pi_integral_next
from .gears import gear_decision
from .interface import Decision, Inputs, Memory
from .kinematics import RADPS_PER_RPM, RPM_PER_RADPS
from .mode import ev_mode, is_synchronous
from .powerflow import BatteryState, PowerFlow, evaluate

_MODES = np.array([1, 2])


@dataclass(frozen=True)
class FreeChoice:
    decision: Decision
    j_ev_gps: float
    j_on_gps: float
    factor: float


def factor(cal: Calibration, soc: float, integral: float) -> float:
    """The step's factor: A-ECMS's PI form with the ``[ecms_free]`` gains."""
    return pi_factor(cal, cal.ecms_free, soc, integral)


def free_integral_next(cal: Calibration, soc: float, integral: float) -> float:
    """The factor's integrator after this step, clamped by the ``[ecms_free]`` limit."""
    return pi_integral_next(cal, cal.ecms_free, soc, integral)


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


def crank_flows(cal: Calibration, batt: BatteryState, inputs: Inputs) -> PowerFlow:
    """The machines and the battery over the next crank step in mode 1 and in mode 2 (index
    0, 1): the engine at that step's mean speed (up from its speed now at the rate limit),
    taking ``J_e alpha`` from the gear train, while the demand is met (mode 1 at speed cannot
    do it: MG1 near its speed limit has no torque left to spin the engine up)."""
    lim = cal.limits
    rate = lim.eng_speed_rate_max_rpm_per_s
    n = max(inputs.eng_speed_rpm, 0.0) + 0.5 * rate * cal.control_period_s
    t_crank = -cal.ecms_free.engine_inertia_kgm2 * rate * RADPS_PER_RPM
    return evaluate(cal, batt, _MODES, n * RADPS_PER_RPM, t_crank, inputs.out_speed_radps,
                    inputs.out_torque_req_nm)


def start_mode(cranks: PowerFlow, mode: int) -> int:
    """The mode to crank the engine in: the engaged one if it can, else the other if that
    can (an off-sync shift, paid by the plant), else the engaged one."""
    if cranks.violation[mode - 1] <= 0.0 or not cranks.violation[2 - mode] <= 0.0:
        return mode
    return 3 - mode


def headroom_ok(cal: Calibration, batt: BatteryState, cranks: PowerFlow, mode: int) -> bool:
    """Does the crank step in ``mode`` leave headroom? A start takes ``crank_steps`` steps in
    which the demand may rise while only the battery and the machines carry it: the crank
    must be feasible within ``start_power_share`` of the discharge limit and
    ``start_torque_share`` of each machine's torque limit."""
    f, tab, k = cal.ecms_free, cal.tables, mode - 1
    if (not cranks.violation[k] <= 0.0
            or float(cranks.p_batt_w[k]) > f.start_power_share * batt.p_max_w):
        return False
    for w, t in ((cranks.w_mg1_radps[k], cranks.t_mg1_nm[k]),
                 (cranks.w_mg2_radps[k], cranks.t_mg2_nm[k])):
        t_max = tab.mg_max_torque.lookup(abs(float(w)) * RPM_PER_RADPS)
        if abs(float(t)) > f.start_torque_share * t_max:
            return False
    return True


def _engine_on(cal: Calibration, batt: BatteryState, inputs: Inputs, memory: Memory,
               may_shift: bool, s: float, cranks: PowerFlow) -> tuple[int, EcmsResult]:
    """(mode, cheapest engine-on candidate) of this step."""
    hyst = cal.ecms_free.mode_hysteresis_gps
    if not inputs.engine_on:
        # an engine at rest or cranking runs in a mode it can be cranked in: its start mode,
        # or the other one when a shift is allowed, it can crank there, and runs cheaper
        first = start_mode(cranks, memory.mode)
        best = ecms_point(cal, batt, inputs, first, False, (s, s))
        if not (may_shift and cranks.violation[2 - first] <= 0.0):
            return first, best
        alt = ecms_point(cal, batt, inputs, 3 - first, False, (s, s))
        if not alt.fallback and (best.fallback or alt.cost_gps < best.cost_gps - hyst):
            return 3 - first, alt
        return first, best
    cur = memory.mode
    best = ecms_point(cal, batt, inputs, cur, False, (s, s))
    if not may_shift:
        return cur, best
    other = 3 - cur
    alt = ecms_point(cal, batt, inputs, other, False, (s, s))
    if alt.fallback or not alt.cost_gps < best.cost_gps - hyst:
        return cur, best
    if best.fallback or is_synchronous(cal, inputs, cur):
        return other, alt
    return cur, ecms_point(cal, batt, inputs, cur, True, (s, s))


def free_decision(cal: Calibration, batt: BatteryState, inputs: Inputs, memory: Memory,
                  ev: PowerFlow, ev_feasible: bool, may_shift: bool,
                  integral: float) -> FreeChoice:
    """The step's decision (``memory`` with a fixed gear read as its base mode, ``ev`` the EV
    flows of both modes, ``integral`` this step's factor integrator), with the costs weighed."""
    s = factor(cal, inputs.soc, integral)
    sync = may_shift and is_synchronous(cal, inputs, memory.mode)
    ev_m = ev_mode((float(ev.p_batt_w[0]), float(ev.p_batt_w[1])),
                   (float(ev.violation[0]), float(ev.violation[1])), memory.mode, sync,
                   may_shift, cal.mode.ev_shift_gain_w)
    j_ev = _ev_cost(cal, ev, ev_m - 1, s) if ev_feasible else math.inf
    cranks = crank_flows(cal, batt, inputs)
    mode, on = _engine_on(cal, batt, inputs, memory, may_shift, s, cranks)
    # the start this step would make (engine at rest), or the restart a stop would need
    crank_mode = mode if not inputs.engine_on else start_mode(cranks, memory.mode)
    j_on = on.cost_gps if not on.fallback else math.inf
    cranking = memory.engine_on and not inputs.engine_on
    band = start_cost_g(cal, s) / cal.ecms_free.horizon_s
    traction = inputs.out_torque_req_nm > cal.switch.zero_demand_torque_nm
    if not ev_feasible:
        want, reason = True, "ev_infeasible"
    elif traction and not headroom_ok(cal, batt, cranks, crank_mode):
        want, reason = True, "ev_headroom"
    elif cranking:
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
