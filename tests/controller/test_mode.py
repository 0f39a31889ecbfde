"""Mode selection around the synchronous point, synchronous-only shifts, EV mode."""

from __future__ import annotations

import pytest
from controller_inputs import make_inputs

from controller.calibration import Calibration
from controller.interface import Memory
from controller.kinematics import RPM_PER_RADPS
from controller.mode import (
    ev_mode,
    is_synchronous,
    mg1_speed_now_rpm,
    natural_mode,
    out_speed_start_radps,
    sync_speed_next_rpm,
)
from controller.strategy import decide


def n_out_rpm(cal: Calibration, v_mps: float) -> float:
    return v_mps * cal.powertrain.final_drive / cal.powertrain.tire_radius_m * RPM_PER_RADPS


def test_natural_mode_with_hysteresis_around_sync(cal: Calibration) -> None:
    r, h = cal.powertrain.sync_ratio, cal.mode.sync_hysteresis
    assert r == pytest.approx(1.8)
    w_out = 150.0
    n_sync = r * w_out * RPM_PER_RADPS
    # from mode 1: stay until the ratio is h below sync
    assert natural_mode(cal, n_sync, w_out, 1) == 1
    assert natural_mode(cal, n_sync * (1 - h) * 1.0001, w_out, 1) == 1
    assert natural_mode(cal, n_sync * (1 - h) * 0.9999, w_out, 1) == 2
    # from mode 2: stay until the ratio is h above sync
    assert natural_mode(cal, n_sync, w_out, 2) == 2
    assert natural_mode(cal, n_sync * (1 + h) * 0.9999, w_out, 2) == 2
    assert natural_mode(cal, n_sync * (1 + h) * 1.0001, w_out, 2) == 1
    # standstill: ratio undefined -> mode 1
    assert natural_mode(cal, 1500.0, 0.0, 2) == 1


def test_synchronous_state_from_measured_speeds(cal: Calibration) -> None:
    v = 15.0
    n_sync = cal.powertrain.sync_ratio * n_out_rpm(cal, v)
    for mode in (1, 2):
        at = make_inputs(cal=cal, v_mps=v, engine_on=True, mode=mode, eng_rpm=n_sync)
        assert abs(mg1_speed_now_rpm(cal, at, mode)) < 1e-6
        assert is_synchronous(cal, at, mode)
    # mode 1: w_MG1 = (w_e - R w_out) / i1, so the tolerance is i1 * tol in engine speed
    tol = cal.mode.sync_tolerance_rpm * cal.powertrain.i1
    assert is_synchronous(cal, make_inputs(cal=cal, v_mps=v, eng_rpm=n_sync + 0.99 * tol), 1)
    assert not is_synchronous(cal, make_inputs(cal=cal, v_mps=v, eng_rpm=n_sync + 1.01 * tol), 1)


def test_sync_speed_next_uses_end_of_step_speed(cal: Calibration) -> None:
    inp = make_inputs(cal=cal, v_mps=10.0, accel_mps2=2.0)        # ends the step at 10.2 m/s
    w_end = 10.2 * cal.powertrain.final_drive / cal.powertrain.tire_radius_m
    assert sync_speed_next_rpm(cal, inp) == pytest.approx(
        cal.powertrain.sync_ratio * w_end * RPM_PER_RADPS)
    assert out_speed_start_radps(cal, inp) == pytest.approx(
        10.0 * cal.powertrain.final_drive / cal.powertrain.tire_radius_m)


def test_ev_mode_rules() -> None:
    ok, bad = 0.0, 0.3
    # keep the engaged mode when nothing is gained
    assert ev_mode((1000.0, 900.0), (ok, ok), 1, False, True, 3000.0) == 1
    # synchronous: the cheaper one
    assert ev_mode((1000.0, 900.0), (ok, ok), 1, True, True, 3000.0) == 2
    # off-sync only for a clear gain or when the engaged mode cannot do it
    assert ev_mode((-20e3, -5e3), (ok, ok), 2, False, True, 3000.0) == 1
    assert ev_mode((-20e3, -5e3), (ok, ok), 2, False, False, 3000.0) == 2    # dwell not over
    assert ev_mode((5e3, 5e3), (ok, bad), 2, False, True, 3000.0) == 1
    assert ev_mode((5e3, 5e3), (bad, bad), 2, True, True, 3000.0) == 2       # neither: keep


def _drive(cal: Calibration, mem: Memory, steps: int, v0: float, accel: float, t_out: float,
           soc: float = 0.45, strategy: str = "rb") -> list[tuple[int, float, bool]]:
    """Closed loop on ideal kinematics: the engine reaches each commanded speed (rate-limited)."""
    out = []
    v, n_e = v0, mem.engine_speed_rpm
    step = cal.limits.eng_speed_rate_max_rpm_per_s * cal.control_period_s
    for k in range(steps):
        inp = make_inputs(cal=cal, step=k, t_out=t_out, v_mps=v, soc=soc, engine_on=mem.engine_on,
                          mode=mem.mode, eng_rpm=n_e, accel_mps2=accel)
        sync_before = is_synchronous(cal, inp, mem.mode)
        d, mem_new = decide(inp, mem, cal, strategy)
        out.append((d.mode, d.engine_speed_rpm, sync_before))
        if d.mode != mem.mode:
            assert sync_before, f"step {k}: shift {mem.mode}->{d.mode} off sync"
        mem = mem_new
        n_e = n_e + max(-step, min(step, d.engine_speed_rpm - n_e)) if d.engine_on else 0.0
        v += accel * cal.control_period_s
    return out


def test_rb_steers_to_sync_then_shifts_to_mode2(cal: Calibration) -> None:
    """Accelerating at 60 km/h in mode 1 with Table 2 at 1700 rpm (below sync, ~2090 rpm):
    the engine is steered to the synchronous speed and the shift happens there."""
    v0 = 60 / 3.6
    mem = Memory(engine_on=True, mode=1, engine_speed_rpm=1700.0, engine_steps=100)
    trace = _drive(cal, mem, 30, v0, 0.5, t_out=60.0)
    modes = [m for m, _, _ in trace]
    assert modes[0] == 1 and modes[-1] == 2
    k = modes.index(2)
    assert trace[k][2]                             # synchronous at the shift
    assert trace[-1][1] == 1700.0                  # back on Table 2's speed in mode 2
    assert modes[k:] == [2] * (len(modes) - k)     # no chatter


def test_rb_shifts_back_to_mode1_when_slowing(cal: Calibration) -> None:
    """Table 2 row 0 asks 1400 rpm; mode 1 is wanted once 1400 > 1.05 * sync, i.e. below
    ~33 km/h: slowing from 35 km/h the engine is steered down to sync and shifts there."""
    v0 = 35 / 3.6
    mem = Memory(engine_on=True, mode=2, engine_speed_rpm=1400.0, engine_steps=100)
    trace = _drive(cal, mem, 60, v0, -0.3, t_out=20.0)
    modes = [m for m, _, _ in trace]
    assert modes[0] == 2 and modes[-1] == 1
    assert trace[-1][1] == 1400.0


def test_ecms_shifts_only_when_synchronous(cal: Calibration) -> None:
    mem = Memory(engine_on=True, mode=1, engine_speed_rpm=3000.0, engine_steps=100)
    trace = _drive(cal, mem, 60, 90 / 3.6, 0.0, t_out=60.0, soc=0.5, strategy="ecms")
    modes = [m for m, _, _ in trace]
    assert modes[-1] == 2     # at 90 km/h the compound-split mode wins
