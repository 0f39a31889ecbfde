"""Controller inputs for a step, shared by the strategy tests.

A module of its own, not the conftest: ``from conftest import`` takes whichever conftest
another test folder imported first when several folders run in one session.
"""

from __future__ import annotations

from controller.calibration import Calibration, Powertrain
from controller.strategy import Inputs


def make_inputs(*, t_out: float = 100.0, v_mps: float = 10.0, soc: float = 0.5,
                engine_on: bool = False, mode: int = 1, eng_rpm: float = 0.0,
                accel_mps2: float = 0.0, cal: Calibration | None = None,
                step: int = 0) -> Inputs:
    """Inputs for a step at vehicle speed ``v_mps`` (start of step) with a given demand."""
    pt = cal.powertrain if cal is not None else Powertrain()
    per_v = pt.final_drive / pt.tire_radius_m
    v_mean = v_mps + 0.5 * accel_mps2 * 0.1
    return Inputs(step=step, out_torque_req_nm=t_out, out_speed_radps=v_mean * per_v,
                  veh_speed_mps=v_mps, soc=soc, batt_voltage_v=310.0, batt_current_a=0.0,
                  engine_on=engine_on, mode=mode, eng_speed_rpm=eng_rpm)
