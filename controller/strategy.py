"""The energy-management decision: pure, no CAN, no clock, no I/O.

``decide(inputs, memory, cal, strategy) -> (Decision, Memory)`` with ``strategy`` ``"rb"``
(the paper's Table 2), ``"ecms"`` (eqs 31-33) or ``"aecms"`` (eqs 31-33 with the
equivalence factor from a PI on SOC, Onori/Serrao/Rizzoni). One step:

1. battery state from the quantized Voc / R tables at the measured SOC;
2. electric-only driving evaluated in both modes (can EV carry this demand?);
3. engine on/off (:mod:`controller.switch`, shared by both strategies);
4. engine off: EV mode (:func:`controller.mode.ev_mode`), set-points 0;
   engine on, ``rb``: Table 2 set-point (:mod:`controller.rules`); mode: the natural mode
   of that speed, shifting only when synchronous, steering the engine speed to the
   synchronous speed until then (:mod:`controller.mode`);
   engine on, ``ecms`` / ``aecms``: the mode first, by RB's rule (:func:`mode_plan` on
   the Table 2 speed, paper 3.4), then the cheapest feasible commandable engine point in
   that mode (:mod:`controller.ecms`);
5. the new memory (engine/mode timers, SOC latch, last set-points, A-ECMS integrator).

Inputs with a non-finite value give a safe decision (engine off, mode kept, ``fallback``).
"""

from __future__ import annotations

from dataclasses import replace

from .calibration import Calibration
from .ecms import aecms_factor, aecms_integral_next, ecms_factors, ecms_point
from .ecms_free import free_decision, free_integral_next
from .errors import StrategyError
from .gears import base_mode, gear_decision, is_gear, rb_gear_decision
from .interface import STEPS_SATURATED, STRATEGIES, Decision, Inputs, Memory
from .mode import dwell_ok, ev_mode, is_synchronous, natural_mode, sync_speed_next_rpm
from .powerflow import battery_state, ev_flow, ev_points
from .rules import rb_setpoint
from .switch import engine_switch

__all__ = ["STRATEGIES", "Decision", "Inputs", "Memory", "decide"]



def _next_memory(memory: Memory, d: Decision, latch: bool, integral: float) -> Memory:
    sat = STEPS_SATURATED
    eng_steps = 1 if d.engine_on != memory.engine_on else min(memory.engine_steps + 1, sat)
    mode_steps = 1 if d.mode != memory.mode else min(memory.mode_steps + 1, sat)
    return Memory(engine_on=d.engine_on, mode=d.mode, engine_speed_rpm=d.engine_speed_rpm,
                  engine_torque_nm=d.engine_torque_nm, engine_steps=eng_steps,
                  mode_steps=mode_steps, soc_latch=latch, soc_error_integral=integral)


def mode_plan(cal: Calibration, inputs: Inputs, memory: Memory, may_shift: bool,
              rule_speed_rpm: float) -> tuple[int, bool]:
    """(mode for this step, steer?) by the RB mode rule, used by every strategy.

    The wanted mode is the natural mode of Table 2's engine speed (hysteresis); a shift is
    made only when synchronous, otherwise ``steer`` asks for the synchronous engine speed.
    """
    mode = memory.mode
    want = natural_mode(cal, rule_speed_rpm, inputs.out_speed_radps, mode)
    if want == mode or not may_shift:
        return mode, False
    if is_synchronous(cal, inputs, mode):
        return want, False
    return mode, True


def _rb_decision(cal: Calibration, inputs: Inputs, memory: Memory, may_shift: bool,
                 reason: str) -> Decision:
    n, t = rb_setpoint(cal, inputs.out_torque_req_nm, inputs.soc)
    mode, steer = mode_plan(cal, inputs, memory, may_shift, n)
    if steer:
        n_sync = sync_speed_next_rpm(cal, inputs)
        lim = cal.limits
        if lim.eng_speed_min_rpm <= n_sync <= lim.eng_speed_max_rpm:
            n = n_sync
            reason += "+steer"
    return Decision(True, mode, n, t, reason=reason)


def decide(inputs: Inputs, memory: Memory, cal: Calibration,
           strategy: str) -> tuple[Decision, Memory]:
    if strategy not in STRATEGIES:
        raise StrategyError(f"unknown strategy {strategy!r}; expected one of {STRATEGIES}")
    if not inputs.finite():
        d = Decision(False, memory.mode, 0.0, 0.0, fallback=True, reason="bad_inputs")
        return d, _next_memory(memory, d, memory.soc_latch, memory.soc_error_integral)
    integral = memory.soc_error_integral
    if strategy == "aecms":
        integral = aecms_integral_next(cal, inputs.soc, integral)
    elif strategy == "ecms-free":
        integral = free_integral_next(cal, inputs.soc, integral)
    full_memory = memory
    if is_gear(memory.mode):  # the eCVT rules see the gear's base mode
        memory = replace(memory, mode=base_mode(cal, memory.mode))

    batt = battery_state(cal, inputs.soc)
    w_out = inputs.out_speed_radps
    t_out = inputs.out_torque_req_nm
    may_shift = dwell_ok(cal, memory.mode_steps)

    ev = ev_points(cal, batt, w_out, t_out)
    p_ev, v_ev = (ev[11], ev[12]), (ev[13], ev[14])  # battery power, violation; modes 1, 2
    traction = t_out > cal.switch.zero_demand_torque_nm
    p_ok = cal.switch.ev_power_margin * batt.p_max_w
    ev_feasible = (not traction) or ((v_ev[0] <= 0.0 and p_ev[0] <= p_ok)
                                     or (v_ev[1] <= 0.0 and p_ev[1] <= p_ok))
    if strategy == "ecms-free":
        fc = free_decision(cal, batt, inputs, memory, ev_flow(batt, ev),
                           ev_feasible, may_shift, integral)
        return fc.decision, _next_memory(full_memory, fc.decision, False, integral)
    sw = engine_switch(cal, inputs, memory, ev_feasible)

    if not sw.engine_on:
        sync = may_shift and is_synchronous(cal, inputs, memory.mode)
        mode = ev_mode(p_ev, v_ev, memory.mode, sync, may_shift, cal.mode.ev_shift_gain_w)
        d = Decision(False, mode, 0.0, 0.0, reason=sw.reason)
    elif strategy == "rb":
        d = _rb_decision(cal, inputs, memory, may_shift, sw.reason)
        d = rb_gear_decision(cal, inputs, d.mode, may_shift, d)
    else:
        n_rule, _ = rb_setpoint(cal, t_out, inputs.soc)
        mode, steer = mode_plan(cal, inputs, memory, may_shift, n_rule)
        if strategy == "aecms":
            s = aecms_factor(cal, inputs.soc, integral)
            factors = (s, s)
        else:
            factors = ecms_factors(cal, inputs.soc)
        r = ecms_point(cal, batt, inputs, mode, steer, factors)
        d = Decision(True, mode, r.engine_speed_rpm, r.engine_torque_nm, fallback=r.fallback,
                     reason=sw.reason + ("+steer" if r.steering else ""))
        d = gear_decision(cal, batt, inputs, mode, may_shift, factors, r, d)
    return d, _next_memory(full_memory, d, sw.soc_latch, integral)
