"""ECMS: picks the cheapest feasible candidate; never an infeasible one; bounded work."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from controller_inputs import make_inputs

from controller.calibration import Calibration
from controller.ecms import (
    aecms_factor,
    aecms_integral_next,
    ecms_factors,
    ecms_point,
    engine_terms,
    equivalent_fuel_gps,
    grid_speeds_rpm,
    grid_torques_nm,
    soc_factor,
)
from controller.interface import Inputs
from controller.kinematics import RADPS_PER_RPM
from controller.powerflow import battery_state, evaluate


def brute_force(cal: Calibration, inp: Inputs, mode: int) -> tuple[float, float, float]:
    """(cost, speed, torque) of the cheapest feasible engaged-mode candidate, one by one."""
    batt = battery_state(cal, inp.soc)
    lim = cal.limits
    step = lim.eng_speed_rate_max_rpm_per_s * cal.control_period_s
    n0 = inp.eng_speed_rpm
    from controller.mode import sync_speed_next_rpm
    extra = np.clip([n0 - step, n0, n0 + step, sync_speed_next_rpm(cal, inp)],
                    lim.eng_speed_min_rpm, lim.eng_speed_max_rpm)
    running = inp.engine_on and n0 >= lim.eng_speed_min_rpm
    best = (np.inf, np.nan, np.nan)
    for n in list(grid_speeds_rpm(cal)) + list(extra):
        if running and abs(n - n0) > step + 1e-6:
            continue
        for t in grid_torques_nm(cal):
            e = engine_terms(cal, np.array([n]), np.array([t]))
            pf = evaluate(cal, batt, mode, n * RADPS_PER_RPM, t, inp.out_speed_radps,
                          inp.out_torque_req_nm, engine_violation=e.violation.ravel())
            if pf.violation[0] > 0:
                continue
            eqv = equivalent_fuel_gps(cal, pf.p_chem_w, *ecms_factors(cal, inp.soc))
            c = float(e.fuel_gps[0, 0] + eqv[0])
            if c < best[0]:
                best = (c, float(n), float(t))
    return best


def _with(cal: Calibration, **limits: float) -> Calibration:
    return dataclasses.replace(cal, limits=dataclasses.replace(cal.limits, **limits))


def _cheap_battery(cal: Calibration) -> Calibration:
    """Battery energy almost free: the unconstrained optimum would run the engine at idle."""
    return dataclasses.replace(cal, ecms=dataclasses.replace(cal.ecms, s_dis=0.01))


def test_cheapest_fuel_point_violating_battery_limit_is_not_chosen(cal: Calibration) -> None:
    c = _with(_cheap_battery(cal), batt_power_max_w=5000.0)
    inp = make_inputs(cal=c, t_out=200.0, v_mps=15.0, soc=0.5, engine_on=True, eng_rpm=2000.0)
    r = ecms_point(c, battery_state(c, inp.soc), inp, 1, False,
                   ecms_factors(c, inp.soc))
    assert not r.fallback
    assert r.p_batt_w <= 5000.0 + 1e-9
    # without the limit the same cost function would pick a lower engine torque
    free = _cheap_battery(cal)
    r_free = ecms_point(free, battery_state(free, inp.soc), inp, 1, False,
                   ecms_factors(free, inp.soc))
    assert r_free.p_batt_w > 5000.0 and r_free.engine_torque_nm < r.engine_torque_nm
    cost, n, t = brute_force(c, inp, 1)
    assert (r.engine_speed_rpm, r.engine_torque_nm) == (n, t)
    assert r.cost_gps == pytest.approx(cost)


def test_cheapest_point_violating_mg_torque_limit_is_not_chosen(cal: Calibration) -> None:
    """108 km/h, mode 1: T_MG2 = -0.6 T_e + T_out/3 must stay under MG2's ~78 Nm there."""
    c = _cheap_battery(cal)
    inp = make_inputs(cal=c, t_out=450.0, v_mps=30.0, soc=0.5, engine_on=True, eng_rpm=4000.0)
    batt = battery_state(c, inp.soc)
    lowest = evaluate(c, batt, 1, 4000.0 * RADPS_PER_RPM, 10.0, inp.out_speed_radps, 450.0)
    assert lowest.violation[0] > 0.0                    # the low-fuel corner is infeasible
    r = ecms_point(c, batt, inp, 1, False,
                   ecms_factors(c, inp.soc))
    assert not r.fallback
    pt = c.powertrain
    t_mg2 = -(1 - pt.i1) * r.engine_torque_nm + pt.i2 / (1 + pt.i2) * 450.0
    n_mg2 = 3.0 * inp.out_speed_radps * 30 / np.pi
    assert abs(t_mg2) <= c.tables.mg_max_torque.lookup(n_mg2) + 1e-9
    cost, n, t = brute_force(c, inp, 1)
    assert (r.engine_speed_rpm, r.engine_torque_nm) == (n, t)


def test_charging_is_worth_it_only_with_a_low_soc(cal: Calibration) -> None:
    lo = make_inputs(cal=cal, t_out=40.0, v_mps=12.0, soc=0.41, engine_on=True, eng_rpm=1500.0)
    hi = dataclasses.replace(lo, soc=0.59)
    r_lo = ecms_point(cal, battery_state(cal, lo.soc), lo, 1, False,
                   ecms_factors(cal, lo.soc))
    r_hi = ecms_point(cal, battery_state(cal, hi.soc), hi, 1, False,
                   ecms_factors(cal, hi.soc))
    assert soc_factor(cal, 0.41) > soc_factor(cal, 0.59)
    assert r_lo.p_batt_w < r_hi.p_batt_w


def test_infeasible_demand_falls_back_to_least_violation(cal: Calibration) -> None:
    inp = make_inputs(cal=cal, t_out=5000.0, v_mps=10.0, soc=0.5, engine_on=True, eng_rpm=2000.0)
    r = ecms_point(cal, battery_state(cal, inp.soc), inp, 1, False,
                   ecms_factors(cal, inp.soc))
    assert r.fallback and r.n_feasible == 0
    assert abs(r.engine_speed_rpm - 2000.0) <= 300.0 + 1e-6      # still a reachable speed


def test_never_infeasible_and_always_the_cheapest(cal: Calibration) -> None:
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(25):
        v = float(rng.uniform(2, 32))
        mode = int(rng.integers(1, 3))
        inp = make_inputs(cal=cal, t_out=float(rng.uniform(5, 400)), v_mps=v,
                          soc=float(rng.uniform(0.4, 0.6)), engine_on=True, mode=mode,
                          eng_rpm=float(rng.uniform(1000, 4500)))
        batt = battery_state(cal, inp.soc)
        r = ecms_point(cal, batt, inp, mode, False,
                   ecms_factors(cal, inp.soc))
        if r.fallback:
            continue
        e = engine_terms(cal, np.array([r.engine_speed_rpm]), np.array([r.engine_torque_nm]))
        pf = evaluate(cal, batt, mode, r.engine_speed_rpm * RADPS_PER_RPM, r.engine_torque_nm,
                      inp.out_speed_radps, inp.out_torque_req_nm,
                      engine_violation=e.violation.ravel())
        assert pf.violation[0] == 0.0
        assert abs(r.engine_speed_rpm - inp.eng_speed_rpm) <= 300.0 + 1e-6
        if not r.steering:
            cost, _, _ = brute_force(cal, inp, mode)
            assert r.cost_gps == pytest.approx(cost)
        checked += 1
    assert checked >= 15


def test_candidate_count_is_the_stated_worst_case(cal: Calibration) -> None:
    cranking = make_inputs(cal=cal, t_out=100.0, v_mps=15.0, engine_on=True, eng_rpm=400.0)
    r = ecms_point(cal, battery_state(cal, cranking.soc), cranking, 1, True,
                   ecms_factors(cal, cranking.soc))
    assert r.n_evaluated == cal.ecms.candidate_count
    assert cal.ecms.candidate_count == (21 + 4) * 27  # one mode: it is chosen first
    # running at 2000 rpm: only the reachable 1800/2000/2200 grid speeds + the 4 extras
    inp = dataclasses.replace(cranking, eng_speed_rpm=2000.0)
    r = ecms_point(cal, battery_state(cal, inp.soc), inp, 1, True, ecms_factors(cal, inp.soc))
    assert r.n_evaluated == (3 + 4) * 27


def test_cranking_engine_targets_any_speed(cal: Calibration) -> None:
    """Not yet running (measured 300 rpm): any grid speed may be the target."""
    inp = make_inputs(cal=cal, t_out=150.0, v_mps=15.0, engine_on=True, eng_rpm=300.0)
    r = ecms_point(cal, battery_state(cal, inp.soc), inp, 1, False,
                   ecms_factors(cal, inp.soc))
    assert not r.fallback and r.engine_speed_rpm >= cal.limits.eng_speed_min_rpm


def test_equivalence_factor_feedback(cal: Calibration) -> None:
    e = cal.ecms
    half = 0.5 * (cal.limits.soc_max - cal.limits.soc_min)
    assert soc_factor(cal, e.soc_ref) == pytest.approx(1.0)
    assert soc_factor(cal, 0.4) == pytest.approx(1.0 + e.soc_gain * (e.soc_ref - 0.4) / half)
    assert soc_factor(cal, 0.6) == pytest.approx(1.0 - e.soc_gain * (0.6 - e.soc_ref) / half)
    assert soc_factor(cal, -5.0) == e.factor_max and soc_factor(cal, 5.0) == e.factor_min
    assert ecms_factors(cal, 0.45) == (soc_factor(cal, 0.45) * e.s_dis,
                                       soc_factor(cal, 0.45) * e.s_chg)
    m = equivalent_fuel_gps(cal, np.array([3600.0, -3600.0, 0.0]), 1.3, 0.7)
    # 1 Wh per s at BSFC_ref: s * BSFC_ref / 1000 g/s
    assert m[0] == pytest.approx(1.3 * e.bsfc_ref_g_per_kwh / 1000.0)
    assert m[1] == pytest.approx(-0.7 * e.bsfc_ref_g_per_kwh / 1000.0)
    assert m[2] == 0.0


def test_shipped_factors_count_the_path_loss_once(cal: Calibration) -> None:
    """Voc*I already holds this step's path losses: one factor for both directions."""
    assert cal.ecms.s_dis == cal.ecms.s_chg
    assert cal.limits.soc_min < 0.55 <= cal.ecms.soc_ref <= 0.6  # in the engine-off band


def test_aecms_pi_on_soc(cal: Calibration) -> None:
    a, ref, dt = cal.aecms, cal.ecms.soc_ref, cal.control_period_s
    assert aecms_factor(cal, ref, 0.0) == pytest.approx(a.s0)
    assert aecms_factor(cal, ref - 0.05, 0.0) == pytest.approx(a.s0 + a.kp * 0.05)
    assert aecms_factor(cal, ref, 2.0) == pytest.approx(a.s0 + a.ki * 2.0)
    assert aecms_factor(cal, 0.0, a.integral_max) == a.s_max
    assert aecms_factor(cal, 1.0, -a.integral_max) == a.s_min
    assert aecms_integral_next(cal, ref - 0.1, 1.0) == pytest.approx(1.0 + 0.1 * dt)
    assert aecms_integral_next(cal, 0.0, a.integral_max) == a.integral_max  # anti-windup
    assert aecms_integral_next(cal, 1.0, -a.integral_max) == -a.integral_max


def test_grid_evaluation_equals_pointwise_evaluation(cal: Calibration) -> None:
    """evaluate_grid (outer-product lookups) gives evaluate's numbers on the flattened pairs."""
    from controller.powerflow import evaluate_grid

    rng = np.random.default_rng(8)
    for _ in range(20):
        mode = int(rng.integers(1, 3))
        inp = make_inputs(cal=cal, t_out=float(rng.uniform(-50, 450)),
                          v_mps=float(rng.uniform(0, 33)), soc=float(rng.uniform(0.39, 0.61)))
        batt = battery_state(cal, inp.soc)
        speeds = np.sort(rng.uniform(500, 6500, 7))
        torques = np.sort(rng.uniform(0, 300, 5))
        e = engine_terms(cal, speeds, torques)
        g = evaluate_grid(cal, batt, mode, speeds * RADPS_PER_RPM, torques, inp.out_speed_radps,
                          inp.out_torque_req_nm, e.violation)
        n, t = (a.ravel() for a in np.meshgrid(speeds, torques, indexing="ij"))
        pf = evaluate(cal, batt, mode, n * RADPS_PER_RPM, t, inp.out_speed_radps,
                      inp.out_torque_req_nm, engine_violation=e.violation.ravel())
        np.testing.assert_array_equal(g.p_batt_w, pf.p_batt_w)
        np.testing.assert_array_equal(g.violation > 0, pf.violation > 0)
        np.testing.assert_allclose(g.violation, pf.violation, rtol=1e-12, atol=1e-15)
        np.testing.assert_array_equal(e.fuel_gps.ravel(),
                                      cal.tables.engine_fuel_rate.lookup_array(n, t))


def _grid_reference(cal: Calibration, batt, mode: int, w_e, t_e, w_out: float, t_out: float,
                    engine_violation):  # type: ignore[no-untyped-def]
    """evaluate_grid as first written (both machines as one (2S, 2T) outer product, the
    diagonal blocks taken): the reference its restacked form must equal bit for bit."""
    from controller.kinematics import RPM_PER_RADPS, mg_speeds, mg_torques
    from controller.powerflow import _add_battery_violation, _t_ref, chemical_power

    pt, lim, tab = cal.powertrain, cal.limits, cal.tables
    n_s, n_t = np.size(w_e), np.size(t_e)
    w1, w2 = mg_speeds(mode, w_e, w_out, pt.i1, pt.i2)
    t1, t2 = mg_torques(mode, t_e, t_out, pt.i1, pt.i2)
    w12 = np.concatenate([np.broadcast_to(w1, (n_s,)), np.broadcast_to(w2, (n_s,))])
    t12 = np.concatenate([np.broadcast_to(t1, (n_t,)), np.broadcast_to(t2, (n_t,))])
    n12 = w12 * RPM_PER_RADPS
    an = np.abs(n12)
    p = tab.mg_elec_power.lookup_outer(n12, t12)
    p_grid = p[:n_s, :n_t] + p[n_s:, n_t:]
    v_speed = np.maximum(an - lim.mg_speed_max_rpm, 0.0) * (1.0 / lim.mg_speed_max_rpm)
    excess = np.abs(t12)[None, :] - tab.mg_max_torque.lookup_array(an)[:, None]
    np.maximum(excess, 0.0, out=excess)
    excess *= 1.0 / _t_ref(cal)
    excess += v_speed[:, None]
    over = np.abs(np.outer(w12, t12))
    over -= lim.mg_power_max_w
    np.maximum(over, 0.0, out=over)
    over *= 1.0 / lim.mg_power_max_w
    excess += over
    v_grid = excess[:n_s, :n_t] + excess[n_s:, n_t:]
    v_grid += engine_violation
    p_batt = p_grid.ravel()
    viol = v_grid.ravel()
    _add_battery_violation(cal, batt, p_batt, viol)
    return p_batt, chemical_power(batt, p_batt), viol


def test_grid_evaluation_equals_its_reference_bit_for_bit(cal: Calibration) -> None:
    """evaluate_grid (machines stacked, axes located together) == the outer-product form,
    every float; and few_speed_terms == engine_terms."""
    from controller.ecms import few_speed_terms
    from controller.powerflow import evaluate_grid

    rng = np.random.default_rng(9)
    lim = cal.limits
    feasible = 0
    for k in range(60):
        mode = 1 + k % 2
        soc = [lim.soc_min, lim.soc_max][k % 2] if k % 5 == 0 else float(rng.uniform(0.3, 0.7))
        batt = battery_state(cal, soc)
        w_out = float(rng.uniform(0.0, 900.0)) if k % 7 else 0.0
        t_out = float(rng.uniform(-400.0, 900.0)) if k % 11 else -0.0
        speeds = np.sort(rng.uniform(0.0, 7000.0, 3 + k % 25))
        torques = grid_torques_nm(cal) if k % 3 else np.sort(rng.uniform(-20.0, 300.0, 9))
        e = engine_terms(cal, speeds, torques)
        few = few_speed_terms(cal, speeds, torques)
        for a, b in zip(dataclasses.astuple(few), dataclasses.astuple(e), strict=True):
            assert a.tobytes() == b.tobytes()
        g = evaluate_grid(cal, batt, mode, speeds * RADPS_PER_RPM, torques, w_out, t_out,
                          e.violation)
        ref = _grid_reference(cal, batt, mode, speeds * RADPS_PER_RPM, torques, w_out, t_out,
                              e.violation)
        assert [a.tobytes() for a in (g.p_batt_w, g.p_chem_w, g.violation)] == [
            a.tobytes() for a in ref]
        feasible += int(np.count_nonzero(g.violation <= 0.0))
    assert feasible > 0
