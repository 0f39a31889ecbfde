"""eCVT mode selection: mode 1 at low speed, mode 2 at high speed, shifts only at sync.

At the synchronous point ``w_e / w_out = R_sync = (1-i1)(1+i2)/i2`` MG1 stands still in
both modes and a shift loses nothing; for ``w_e / w_out > R_sync`` (low vehicle speed)
mode 1 runs without power recirculation, below it (high speed) mode 2 does.

A shift is commanded only when the state at the start of the step is synchronous:
``|w_MG1| <= sync_tolerance_rpm`` in the engaged mode, computed from the measured engine
speed and the start-of-step output speed ``veh_speed_mps * K_f / r_tire`` (the plant books
the rotating-energy jump of any other shift as a loss and tags it ``mode_shift_off_sync``).
No two shifts within ``min_dwell_s``. When the strategy wants the other mode but the state
is not synchronous, it *steers*: it stays in its mode and commands the engine speed that is
synchronous at the end of the step, ``R_sync * w_out_end`` with ``w_out_end = 2 * w_out_mean
- w_out_start``; the shift follows at the first synchronous step.

Which mode is wanted: ``rb`` takes the natural mode of its Table 2 speed with hysteresis
``h`` (from mode 1 to 2 when ``n_e < R_sync (1-h) n_out``, back when ``n_e > R_sync (1+h)
n_out``); ``ecms`` compares its best candidate in each mode (:mod:`controller.ecms`).

Engine off (EV): ``w_e`` runs down to 0, so a shift is synchronous only near standstill.
The EV mode is kept while it is feasible; at a synchronous moment (standstill) the mode that
draws less battery power is taken (mode 1 in practice: MG2 alone through ``(1+i2)/i2``); an
off-sync shift is made only when the engaged mode cannot carry the demand and the other can.
"""

from __future__ import annotations

import math

from .calibration import Calibration
from .interface import Inputs
from .kinematics import RPM_PER_RADPS, mode_speeds


def dwell_ok(cal: Calibration, mode_steps: int) -> bool:
    return mode_steps * cal.control_period_s >= cal.mode.min_dwell_s - 1e-9


def out_speed_start_radps(cal: Calibration, inputs: Inputs) -> float:
    """Output shaft speed at the start of the step, from the measured vehicle speed."""
    pt = cal.powertrain
    return inputs.veh_speed_mps * pt.final_drive / pt.tire_radius_m


def out_speed_end_radps(cal: Calibration, inputs: Inputs) -> float:
    """Output shaft speed at the end of the step (the demand's speed is the step mean)."""
    return max(2.0 * inputs.out_speed_radps - out_speed_start_radps(cal, inputs), 0.0)


def mg1_speed_now_rpm(cal: Calibration, inputs: Inputs, mode: int) -> float:
    pt = cal.powertrain
    w1, _ = mode_speeds(mode, inputs.eng_speed_rpm * math.pi / 30.0,
                        out_speed_start_radps(cal, inputs), pt.i1, pt.i2)
    return float(w1) * RPM_PER_RADPS


def is_synchronous(cal: Calibration, inputs: Inputs, mode: int) -> bool:
    """Would a shift out of ``mode`` right now be synchronous (|w_MG1| within tolerance)?"""
    return abs(mg1_speed_now_rpm(cal, inputs, mode)) <= cal.mode.sync_tolerance_rpm


def sync_speed_next_rpm(cal: Calibration, inputs: Inputs) -> float:
    """Engine speed that is synchronous at the end of this step."""
    return cal.powertrain.sync_ratio * out_speed_end_radps(cal, inputs) * RPM_PER_RADPS


def natural_mode(cal: Calibration, engine_speed_rpm: float, w_out_radps: float,
                 current_mode: int) -> int:
    """Mode that suits ``engine_speed_rpm`` at output speed ``w_out_radps`` (hysteresis h)."""
    if w_out_radps < cal.mode.min_out_speed_radps:
        return 1
    n_out = w_out_radps * RPM_PER_RADPS
    r_sync, h = cal.powertrain.sync_ratio, cal.mode.sync_hysteresis
    if current_mode == 2:
        return 1 if engine_speed_rpm > r_sync * (1.0 + h) * n_out else 2
    return 2 if engine_speed_rpm < r_sync * (1.0 - h) * n_out else 1


def ev_mode(p_batt_w: tuple[float, float], violation: tuple[float, float], current_mode: int,
            synchronous: bool, may_shift: bool, gain_w: float) -> int:
    """EV mode from the per-mode battery power and limit violation (index 0 = mode 1).

    * synchronous now: the feasible mode drawing less battery power (by > 1 W);
    * dwell time over: an off-sync shift to the other mode when it is feasible and the
      engaged one is not, or when it draws ``gain_w`` less (a braking car regenerates far
      more in mode 1, MG2 alone, than in mode 2 where MG2 motors against MG1);
    * otherwise keep the engaged mode (ties keep it too).
    """
    cur = current_mode - 1
    other = 1 - cur
    feasible = (violation[0] <= 0.0, violation[1] <= 0.0)
    if not feasible[other]:
        return current_mode
    if synchronous:
        margin = 1.0
    elif may_shift:
        margin = gain_w
    else:
        return current_mode
    if not feasible[cur] or p_batt_w[other] < p_batt_w[cur] - margin:
        return other + 1
    return current_mode
