"""decide(): dispatch, purity, memory, safe handling of bad inputs, both strategies agree on
the engine state (shared switch)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from controller_inputs import make_inputs

from controller.calibration import Calibration
from controller.errors import StrategyError
from controller.interface import STEPS_SATURATED, Decision, Memory
from controller.rules import rb_setpoint
from controller.strategy import decide


def test_unknown_strategy(cal: Calibration) -> None:
    with pytest.raises(StrategyError, match="unknown strategy 'dp'"):
        decide(make_inputs(cal=cal), Memory.initial(), cal, "dp")


def test_non_finite_inputs_give_a_safe_decision(cal: Calibration) -> None:
    inp = dataclasses.replace(make_inputs(cal=cal), soc=math.nan)
    d, mem = decide(inp, Memory(mode=2), cal, "ecms")
    assert d == Decision(False, 2, 0.0, 0.0, fallback=True, reason="bad_inputs")
    assert mem.mode == 2


def test_decide_is_pure(cal: Calibration) -> None:
    inp = make_inputs(cal=cal, t_out=120.0, v_mps=12.0, soc=0.42)
    mem = Memory.initial()
    a = decide(inp, mem, cal, "ecms")
    b = decide(inp, mem, cal, "ecms")
    assert a == b and mem == Memory.initial()


def test_memory_counts_steps_since_changes(cal: Calibration) -> None:
    inp = make_inputs(cal=cal, t_out=120.0, v_mps=12.0, soc=0.42)     # engine wanted
    d, mem = decide(inp, Memory.initial(), cal, "rb")
    assert d.engine_on and mem.engine_steps == 1 and mem.mode_steps == STEPS_SATURATED
    _, mem2 = decide(inp, mem, cal, "rb")
    assert mem2.engine_steps == 2


def test_rb_commands_table2_when_no_shift_is_pending(cal: Calibration) -> None:
    # 15 km/h: ratio far above sync, mode 1 natural; SOC 0.42 -> engine on (v < 20, SOC < 0.45)
    inp = make_inputs(cal=cal, t_out=110.0, v_mps=15 / 3.6, soc=0.42)
    d, _ = decide(inp, Memory.initial(), cal, "rb")
    n, t = rb_setpoint(cal, 110.0, 0.42)
    assert (d.engine_on, d.mode, d.engine_speed_rpm, d.engine_torque_nm) == (True, 1, n, t)


def test_both_strategies_share_the_engine_switch(cal: Calibration) -> None:
    rng = np.random.default_rng(11)
    for _ in range(200):
        inp = make_inputs(cal=cal, t_out=float(rng.uniform(-100, 350)),
                          v_mps=float(rng.uniform(0, 30)), soc=float(rng.uniform(0.38, 0.62)))
        mem = Memory(engine_on=bool(rng.integers(0, 2)), engine_steps=int(rng.integers(1, 40)),
                     soc_latch=bool(rng.integers(0, 2)))
        a, _ = decide(inp, mem, cal, "rb")
        b, _ = decide(inp, mem, cal, "ecms")
        c, _ = decide(inp, mem, cal, "aecms")
        assert a.engine_on == b.engine_on == c.engine_on


def test_ecms_takes_its_mode_from_the_rb_rule_first(cal: Calibration) -> None:
    """Paper 3.4: the mode is determined first, by the rule RB uses; ECMS picks the point."""
    rng = np.random.default_rng(5)
    shifts = 0
    for _ in range(300):
        v = float(rng.uniform(0, 33))
        mode = int(rng.integers(1, 3))
        ratio = float(rng.uniform(0.9, 1.1)) * 1.8 if rng.random() < 0.3 else 0.0
        rpm = ratio * v * 3.0 / 0.352 * 30 / math.pi if ratio else float(rng.uniform(1000, 4000))
        inp = make_inputs(cal=cal, t_out=float(rng.uniform(10, 350)), v_mps=v,
                          soc=float(rng.uniform(0.38, 0.6)), engine_on=True, mode=mode,
                          eng_rpm=rpm)
        mem = Memory(engine_on=True, mode=mode, engine_steps=100,
                     mode_steps=int(rng.integers(1, 40)))
        a, _ = decide(inp, mem, cal, "rb")
        for strategy in ("ecms", "aecms"):
            b, _ = decide(inp, mem, cal, strategy)
            if a.engine_on and b.engine_on:
                assert a.mode == b.mode
                shifts += a.mode != mode
    assert shifts > 0   # the sample holds synchronous shifts, not only kept modes


def test_aecms_integrator_lives_in_memory(cal: Calibration) -> None:
    ref, dt = cal.ecms.soc_ref, cal.control_period_s
    inp = make_inputs(cal=cal, t_out=120.0, v_mps=12.0, soc=ref - 0.1)
    mem = Memory.initial()
    for k in range(1, 4):
        _, mem = decide(inp, mem, cal, "aecms")
        assert mem.soc_error_integral == pytest.approx(0.1 * dt * k)
    _, rb_mem = decide(inp, mem, cal, "rb")         # the other strategies leave it alone
    assert rb_mem.soc_error_integral == mem.soc_error_integral
    _, back = decide(dataclasses.replace(inp, soc=ref + 0.1), mem, cal, "aecms")
    assert back.soc_error_integral == pytest.approx(0.1 * dt * 2)


def test_aecms_charges_more_after_a_long_deficit(cal: Calibration) -> None:
    """Same step, same SOC: a SOC that has been low for long raises s, so ECMS charges more."""
    inp = make_inputs(cal=cal, t_out=60.0, v_mps=14.0, soc=cal.ecms.soc_ref - 0.02,
                      engine_on=True, eng_rpm=1600.0)
    fresh = Memory(engine_on=True, engine_steps=100)
    long_low = dataclasses.replace(fresh, soc_error_integral=cal.aecms.integral_max)
    a, _ = decide(inp, fresh, cal, "aecms")
    b, _ = decide(inp, long_low, cal, "aecms")
    assert a.engine_on and b.engine_on
    assert b.engine_torque_nm * b.engine_speed_rpm > a.engine_torque_nm * a.engine_speed_rpm


def test_engine_off_means_zero_setpoints(cal: Calibration) -> None:
    d, _ = decide(make_inputs(cal=cal, t_out=-200.0, v_mps=20.0), Memory.initial(), cal, "ecms")
    assert not d.engine_on and d.engine_speed_rpm == 0.0 and d.engine_torque_nm == 0.0
    assert d.mode in (1, 2)
