"""Engine on/off (paper section 3.4): bands, the 0.6 / 0.55 latch, defaults, anti-chatter."""

from __future__ import annotations

import dataclasses

import pytest
from controller_inputs import make_inputs

from controller.calibration import Calibration
from controller.interface import Memory
from controller.strategy import decide
from controller.switch import engine_switch, paper_rule, update_latch


def kph(v: float) -> float:
    return v / 3.6


@pytest.fixture()
def free(cal: Calibration) -> Calibration:
    """No minimum on/off times, so every step shows the rule itself."""
    return dataclasses.replace(cal, switch=dataclasses.replace(cal.switch, min_on_time_s=0.0,
                                                               min_off_time_s=0.0))


@pytest.mark.parametrize("v_kph, soc, on", [
    (10, 0.449, True), (10, 0.45, False),          # v < 20: off when SOC >= 0.45
    (19.99, 0.449, True), (20.0, 0.449, True),     # 20 km/h belongs to the middle band
    (20.0, 0.549, True), (20.0, 0.55, False),      # 20 <= v < 40: off when SOC >= 0.55
    (39.99, 0.55, False), (40.0, 0.55, True),      # 40 km/h belongs to the top band
    (40.0, 0.599, True), (40.0, 0.6, False),       # v >= 40: off when SOC >= 0.6
    (120, 0.3, True),
])
def test_mode1_speed_bands(cal: Calibration, v_kph: float, soc: float, on: bool) -> None:
    assert paper_rule(cal, soc, kph(v_kph), 1, False)[0] is on


@pytest.mark.parametrize("soc, on", [(0.3, True), (0.599, True), (0.6, True), (0.6001, False)])
def test_mode2_runs_while_soc_does_not_exceed_06(cal: Calibration, soc: float, on: bool) -> None:
    assert paper_rule(cal, soc, kph(30), 2, False)[0] is on


def test_latch_sets_above_06_and_releases_below_055(cal: Calibration) -> None:
    seq = [0.58, 0.6, 0.601, 0.59, 0.56, 0.55, 0.5499, 0.56]
    want = [False, False, True, True, True, True, False, False]
    latch = False
    got = []
    for s in seq:
        latch = update_latch(cal, s, latch)
        got.append(latch)
    assert got == want


def _run(cal: Calibration, steps: list[dict], memory: Memory | None = None,
         strategy: str = "rb") -> list[bool]:
    mem = memory or Memory.initial()
    out = []
    for k, kw in enumerate(steps):
        d, mem = decide(make_inputs(cal=cal, step=k, engine_on=mem.engine_on,
                                    eng_rpm=mem.engine_speed_rpm, mode=mem.mode, **kw),
                        mem, cal, strategy)
        out.append(d.engine_on)
    return out


def test_soc_rising_through_06_and_falling_back_through_055(free: Calibration) -> None:
    """At 60 km/h in mode 1: on below 0.6, off above it, and off until SOC < 0.55."""
    socs = [0.58, 0.595, 0.605, 0.59, 0.57, 0.551, 0.549, 0.56, 0.59]
    on = _run(free, [dict(soc=s, v_mps=kph(60), t_out=80.0) for s in socs])
    assert on == [True, True, False, False, False, False, True, True, True]


def test_speed_crossing_20_and_40_kph(free: Calibration) -> None:
    """SOC 0.5: EV below 20 km/h, engine from 20 km/h; SOC 0.57: engine only from 40 km/h."""
    speeds = [10, 19, 21, 30, 39, 41, 50, 35, 15]
    on = _run(free, [dict(soc=0.5, v_mps=kph(v), t_out=80.0) for v in speeds])
    assert on == [False, False, True, True, True, True, True, True, False]
    on = _run(free, [dict(soc=0.57, v_mps=kph(v), t_out=80.0) for v in speeds])
    assert on == [False, False, False, False, False, True, True, False, False]


def test_zero_demand_stops_the_engine_at_once(cal: Calibration) -> None:
    mem = Memory(engine_on=True, engine_steps=1, engine_speed_rpm=1500.0)   # just started
    d, _ = decide(make_inputs(cal=cal, t_out=-40.0, v_mps=kph(50), soc=0.45, engine_on=True,
                              eng_rpm=1500.0), mem, cal, "rb")
    assert not d.engine_on and d.reason == "zero_demand"
    d, _ = decide(make_inputs(cal=cal, t_out=0.0, v_mps=0.0, soc=0.3), Memory.initial(), cal, "rb")
    assert not d.engine_on


def test_minimum_on_and_off_times_hold_the_state(cal: Calibration) -> None:
    n_on = round(cal.switch.min_on_time_s / cal.control_period_s)
    n_off = round(cal.switch.min_off_time_s / cal.control_period_s)
    # engine started one step ago at 60 km/h, then SOC reads high: held on until min_on_time
    mem = Memory(engine_on=True, engine_steps=1, engine_speed_rpm=1700.0)
    on = _run(cal, [dict(soc=0.59, v_mps=kph(30), t_out=80.0)] * (n_on + 2), memory=mem)
    assert on == [True] * (n_on - 1) + [False] * 3
    # engine stopped one step ago, demand asks for it: held off until min_off_time
    mem = Memory(engine_on=False, engine_steps=1)
    on = _run(cal, [dict(soc=0.42, v_mps=kph(30), t_out=80.0)] * (n_off + 2), memory=mem)
    assert on == [False] * (n_off - 1) + [True] * 3


def test_ev_infeasible_starts_the_engine_despite_latch_and_timer(cal: Calibration) -> None:
    mem = Memory(engine_on=False, engine_steps=1, soc_latch=True)
    inp = make_inputs(cal=cal, t_out=2000.0, v_mps=kph(50), soc=0.59)  # far beyond MG2 alone
    r = engine_switch(cal, inp, mem, ev_feasible=False)
    assert r.engine_on and r.reason == "ev_infeasible" and r.soc_latch
    d, _ = decide(inp, mem, cal, "ecms")
    assert d.engine_on


def test_soc_at_window_bottom_starts_the_engine(free: Calibration) -> None:
    """At SOC <= soc_min EV may not discharge (eq 27): the engine starts even where the band
    rule says EV (here a calibration whose low-speed threshold is below the window)."""
    cal = dataclasses.replace(free, switch=dataclasses.replace(free.switch, soc_off_low_speed=0.3))
    assert _run(cal, [dict(soc=0.41, v_mps=kph(10), t_out=30.0)]) == [False]
    assert _run(cal, [dict(soc=0.40, v_mps=kph(10), t_out=30.0)]) == [True]
    assert _run(cal, [dict(soc=0.40, v_mps=kph(10), t_out=-30.0)]) == [False]   # regen is fine
