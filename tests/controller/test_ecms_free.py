"""ecms-free (controller/ecms_free.py): the engine state, the mode and the point from one cost."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from controller_inputs import make_inputs

from controller.calibration import Calibration, EcmsFreeCal
from controller.ecms_free import (
    crank_flows,
    factor,
    free_decision,
    headroom_ok,
    start_cost_g,
    start_mode,
)
from controller.errors import CalibrationError
from controller.interface import Memory
from controller.powerflow import battery_state, evaluate
from controller.strategy import decide

_EV = np.array([1, 2])


def _with(cal: Calibration, **kw: float) -> Calibration:
    return dataclasses.replace(cal, ecms_free=dataclasses.replace(cal.ecms_free, **kw))


def _free(cal: Calibration, inputs, memory: Memory):  # type: ignore[no-untyped-def]
    batt = battery_state(cal, inputs.soc)
    ev = evaluate(cal, batt, _EV, 0.0, 0.0, inputs.out_speed_radps, inputs.out_torque_req_nm)
    return free_decision(cal, batt, inputs, memory, ev, bool(ev.feasible.any()), True, 0.0)


def test_factor_is_a_clamped_pi_on_soc(cal: Calibration) -> None:
    f = cal.ecms_free
    assert factor(cal, cal.ecms.soc_ref, 0.0) == f.s0
    assert factor(cal, cal.ecms.soc_ref - 0.05, 0.0) == pytest.approx(f.s0 + f.kp * 0.05)
    assert factor(cal, 0.0, 1e6) == f.s_max
    assert factor(cal, 1.0, -1e6) == f.s_min


def test_a_start_costs_the_crank_energy_at_the_factor(cal: Calibration) -> None:
    w = cal.limits.eng_speed_min_rpm * np.pi / 30.0
    e_j = 0.5 * cal.ecms_free.engine_inertia_kgm2 * w * w
    g_per_j = cal.ecms.bsfc_ref_g_per_kwh / 3.6e6
    assert start_cost_g(cal, 1.0) == pytest.approx(g_per_j * e_j + cal.ecms_free.start_hysteresis_g)
    assert start_cost_g(cal, 2.0) > start_cost_g(cal, 1.0)


def test_cheap_electricity_drives_ev_and_dear_electricity_starts(cal: Calibration) -> None:
    inputs = make_inputs(t_out=60.0, v_mps=12.0, soc=0.55, cal=cal)
    cheap = _free(_with(cal, s0=0.5, s_min=0.5), inputs, Memory.initial())
    dear = _free(_with(cal, s0=3.0, s_max=3.0), inputs, Memory.initial())
    assert not cheap.decision.engine_on and cheap.decision.reason == "cost_ev"
    assert dear.decision.engine_on and dear.decision.reason == "cost_start"
    assert dear.j_on_gps < dear.j_ev_gps


def test_the_start_band_holds_the_engine_state(cal: Calibration) -> None:
    """Near the break-even point the engine keeps its state: a start and a stop must each
    repay the amortised start cost, so the same demand leaves an off engine off and an
    on engine on."""
    inputs = make_inputs(t_out=60.0, v_mps=12.0, soc=0.55, cal=cal)
    # find the factor where EV and engine-on cost the same, by bisection on s0
    lo, hi = 0.5, 3.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        c = _free(_with(cal, s0=mid, s_min=0.5, s_max=3.0, kp=0.0), inputs, Memory.initial())
        lo, hi = (mid, hi) if c.j_on_gps > c.j_ev_gps else (lo, mid)
    at = _with(cal, s0=lo, s_min=0.5, s_max=3.0, kp=0.0, start_hysteresis_g=1.0)
    off = _free(at, inputs, Memory.initial())
    running = make_inputs(t_out=60.0, v_mps=12.0, soc=0.55, cal=cal, engine_on=True,
                          eng_rpm=1400.0)
    on_memory = dataclasses.replace(Memory.initial(), engine_on=True, engine_steps=50,
                                    engine_speed_rpm=1400.0)
    on = _free(at, running, on_memory)
    assert not off.decision.engine_on and off.decision.reason == "cost_ev"
    assert on.decision.engine_on and on.decision.reason.startswith("cost_on")


def test_mode1_at_speed_cannot_crank_so_the_start_is_in_mode2(cal: Calibration) -> None:
    """At 30 m/s in mode 1 with the engine at rest MG1 turns near its speed limit and has no
    torque left to spin the engine up; mode 2 can crank it."""
    inputs = make_inputs(t_out=50.0, v_mps=30.0, soc=0.55, cal=cal, mode=1)
    batt = battery_state(cal, inputs.soc)
    cranks = crank_flows(cal, batt, inputs)
    assert not cranks.feasible[0] and cranks.feasible[1]
    assert start_mode(cranks, 1) == 2 and start_mode(cranks, 2) == 2
    d = _free(_with(cal, s0=3.0, s_max=3.0), inputs, Memory.initial()).decision
    assert d.engine_on and d.mode == 2


def test_ev_without_headroom_starts_the_engine(cal: Calibration) -> None:
    """A launch near the machines' torque limit: EV is feasible, but a demand that rises
    during the crank could not be met, so the engine starts (a drivability override)."""
    inputs = make_inputs(t_out=370.0, v_mps=1.0, soc=0.58, cal=cal)
    batt = battery_state(cal, inputs.soc)
    cranks = crank_flows(cal, batt, inputs)
    cheap = _with(cal, s0=0.5, s_min=0.5)
    assert cranks.feasible[0] and not headroom_ok(cheap, batt, cranks, 1)
    d = _free(cheap, inputs, Memory.initial()).decision
    assert d.engine_on and d.reason == "ev_headroom"
    roomy = _with(cheap, start_torque_share=1.0, start_power_share=1.0)
    assert headroom_ok(roomy, batt, cranks, 1)


def test_a_commanded_start_is_not_cancelled_while_cranking(cal: Calibration) -> None:
    inputs = make_inputs(t_out=40.0, v_mps=8.0, soc=0.59, cal=cal, eng_rpm=300.0)
    memory = dataclasses.replace(Memory.initial(), engine_on=True, engine_steps=1)
    d = _free(_with(cal, s0=0.5, s_min=0.5), inputs, memory).decision
    assert d.engine_on and d.reason.startswith("cranking")


def test_decide_runs_ecms_free_and_keeps_its_integrator(cal: Calibration) -> None:
    inputs = make_inputs(t_out=80.0, v_mps=10.0, soc=0.50, cal=cal)
    d, m = decide(inputs, Memory.initial(), cal, "ecms-free")
    assert m.soc_error_integral == pytest.approx((cal.ecms.soc_ref - 0.50) * 0.1)
    assert m.soc_latch is False
    assert d.reason.split("+")[0] in ("cost_ev", "cost_start", "ev_headroom", "ev_infeasible")


def test_calibration_section_is_optional_and_checked(cal: Calibration) -> None:
    assert cal.ecms_free == EcmsFreeCal()
    assert "ecms_free" not in cal.content_dict()
    changed = _with(cal, horizon_s=9.0)
    assert changed.content_dict()["ecms_free"]["horizon_s"] == 9.0
    assert changed.content_hash != cal.content_hash
    with pytest.raises(CalibrationError, match="start_power_share"):
        EcmsFreeCal(start_power_share=1.5)
    with pytest.raises(CalibrationError, match="s_min <= s0 <= s_max"):
        EcmsFreeCal(s0=5.0)
