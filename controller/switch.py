"""Engine on/off decision shared by both strategies (paper section 3.4, Figure 10).

Evaluated once per step, in this order (the first rule that applies decides ``want``):

1. **High-SOC latch** (paper): when SOC > ``soc_latch_set`` (0.6) the engine is switched off
   and stays off until SOC < ``soc_latch_release`` (0.55); then the flow restarts at the
   top. The latch state lives in :class:`~controller.interface.Memory`.
2. **Mode 2** (paper: "mode 2 is applied to the higher speed, if the SOC does not exceed 0.6
   the engine will continue to operate"): on while SOC <= ``soc_on_max_mode2``.
3. **Mode 1** (paper), on vehicle speed v:
   v < 20 km/h: off when SOC >= 0.45; 20 <= v < 40 km/h: off when SOC >= 0.55;
   v >= 40 km/h: off when SOC >= 0.6; on otherwise.
   The mode is the one engaged at the start of the step (``Memory.mode``, the last command).

Then the documented defaults where the paper is silent:

4. **Zero demand** (braking, coasting, standstill): ``out_torque_req_nm <=
   zero_demand_torque_nm`` (0 Nm) switches the engine off at once (fuel cut; the machines
   regenerate). It is not held by the minimum on time.
5. **Minimum on/off time** (anti-chatter): a change the rules above ask for is held back
   until the engine has been in its present state for ``min_on_time_s`` / ``min_off_time_s``.
6. **EV infeasible** (hard): when the engine is off (or would be) and electric driving
   cannot deliver a positive demand within the MG, battery and SOC limits (``ev_feasible``
   False), the engine starts at once, overriding 1-5, so a trace miss is never chosen.
"""

from __future__ import annotations

from dataclasses import dataclass

from .calibration import Calibration
from .frozen import fast_init
from .interface import Inputs, Memory


@fast_init
@dataclass(frozen=True)
class SwitchResult:
    engine_on: bool
    soc_latch: bool
    reason: str


def update_latch(cal: Calibration, soc: float, latch: bool) -> bool:
    sw = cal.switch
    if latch and soc < sw.soc_latch_release:
        latch = False
    if soc > sw.soc_latch_set:
        latch = True
    return latch


def paper_rule(cal: Calibration, soc: float, veh_speed_mps: float, mode: int,
               latch: bool) -> tuple[bool, str]:
    """Rules 1-3: the paper's Figure 10 (``latch`` already updated for this step)."""
    sw = cal.switch
    if latch:
        return False, "soc_latch"
    if mode == 2:
        return soc <= sw.soc_on_max_mode2, "mode2"
    v_kph = veh_speed_mps * 3.6
    if v_kph < sw.v_low_kph:
        return soc < sw.soc_off_low_speed, "mode1_low_speed"
    if v_kph < sw.v_high_kph:
        return soc < sw.soc_off_mid_speed, "mode1_mid_speed"
    return soc < sw.soc_off_high_speed, "mode1_high_speed"


def engine_switch(cal: Calibration, inputs: Inputs, memory: Memory,
                  ev_feasible: bool) -> SwitchResult:
    sw = cal.switch
    latch = update_latch(cal, inputs.soc, memory.soc_latch)
    want, reason = paper_rule(cal, inputs.soc, inputs.veh_speed_mps, memory.mode, latch)
    zero_demand = inputs.out_torque_req_nm <= sw.zero_demand_torque_nm
    if zero_demand:
        want, reason = False, "zero_demand"
    if want != memory.engine_on and not (zero_demand and not want):
        held_s = sw.min_on_time_s if memory.engine_on else sw.min_off_time_s
        if memory.engine_steps * cal.control_period_s < held_s - 1e-9:
            want, reason = memory.engine_on, reason + "+held"
    if not want and not ev_feasible:
        want, reason = True, "ev_infeasible"
    return SwitchResult(want, latch, reason)
