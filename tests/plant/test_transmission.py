"""eCVT kinematics (eqs 5-14): lossless power balance, synchronous point, inertia bookkeeping."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from plant.config import TransmissionParams
from plant.transmission import (
    lumped_inertias,
    mg_speeds,
    mg_torques,
    mg_torques_with_inertia,
    mode1_speeds,
    mode2_speeds,
    rotating_kinetic_energy_j,
    speed_coefficients,
    sync_ratio,
    torque_coefficients,
)

ratios = st.tuples(st.floats(0.2, 0.7), st.floats(0.25, 0.9)).filter(
    lambda r: 1 - r[0] - r[0] * r[1] > 0.05
)
speed = st.floats(-1000.0, 1000.0)
torque = st.floats(-500.0, 500.0)


@settings(max_examples=500, deadline=None)
@given(st.sampled_from([1, 2]), ratios, speed, speed, torque, torque)
def test_lossless_power_balance(
    mode: int, r: tuple[float, float], w_e: float, w_out: float, t_e: float, t_out: float
) -> None:
    i1, i2 = r
    w1, w2 = mg_speeds(mode, w_e, w_out, i1, i2)
    t1, t2 = mg_torques(mode, t_e, t_out, i1, i2)
    lhs = t_e * w_e + t1 * w1 + t2 * w2
    rhs = t_out * w_out
    assert lhs == pytest.approx(rhs, abs=1e-9 * (1 + abs(t_e * w_e) + abs(t1 * w1) + abs(t2 * w2)))


def test_power_balance_vectorised_default_ratios() -> None:
    p = TransmissionParams()
    rng = np.random.default_rng(1)
    w_e, w_out, t_e, t_out = rng.uniform(-800, 800, (4, 1000))
    for mode in (1, 2):
        w1, w2 = mg_speeds(mode, w_e, w_out, p.i1, p.i2)
        t1, t2 = mg_torques(mode, t_e, t_out, p.i1, p.i2)
        np.testing.assert_allclose(t_e * w_e + t1 * w1 + t2 * w2, t_out * w_out, atol=1e-7)


@settings(max_examples=300, deadline=None)
@given(ratios, st.floats(0.0, 700.0))
def test_modes_agree_at_synchronous_point(r: tuple[float, float], w_out: float) -> None:
    i1, i2 = r
    w_e = sync_ratio(i1, i2) * w_out
    a1, a2 = mode1_speeds(w_e, w_out, i1, i2)
    b1, b2 = mode2_speeds(w_e, w_out, i1, i2)
    assert a1 == pytest.approx(0.0, abs=1e-9 * (1 + w_out))
    assert b1 == pytest.approx(0.0, abs=1e-9 * (1 + w_out))
    assert a2 == pytest.approx(b2, rel=1e-12, abs=1e-9)
    assert sync_ratio(i1, i2) == pytest.approx((1 - i1) * (1 + i2) / i2)


def test_default_sync_ratio_and_example_speeds() -> None:
    p = TransmissionParams()
    assert sync_ratio(p.i1, p.i2) == pytest.approx(1.8)
    w1, w2 = mode1_speeds(0.0, 100.0, p.i1, p.i2)  # engine stopped, mode 1
    assert (w1, w2) == (pytest.approx(-450.0), pytest.approx(300.0))


@settings(max_examples=100, deadline=None)
@given(st.sampled_from([1, 2]), speed, speed)
def test_coefficients_match_functions(mode: int, w_e: float, w_out: float) -> None:
    p = TransmissionParams()
    (a1, b1), (a2, b2) = speed_coefficients(mode, p.i1, p.i2)
    (c1, d1), (c2, d2) = torque_coefficients(mode, p.i1, p.i2)
    w1, w2 = mg_speeds(mode, w_e, w_out, p.i1, p.i2)
    assert a1 * w_e + b1 * w_out == pytest.approx(w1, abs=1e-9)
    assert a2 * w_e + b2 * w_out == pytest.approx(w2, abs=1e-9)
    t1, t2 = mg_torques(mode, w_e, w_out, p.i1, p.i2)  # same linear maps, reuse the numbers
    assert c1 * w_e + d1 * w_out == pytest.approx(t1, abs=1e-9)
    assert c2 * w_e + d2 * w_out == pytest.approx(t2, abs=1e-9)


def test_bad_mode_rejected() -> None:
    with pytest.raises(ValueError, match="mode"):
        mg_speeds(3, 1.0, 1.0, 0.4, 0.5)
    with pytest.raises(ValueError, match="mode"):
        lumped_inertias(TransmissionParams(), 0)


@settings(max_examples=200, deadline=None)
@given(
    st.sampled_from([1, 2]),
    st.floats(0, 600),
    st.floats(0, 600),
    st.floats(0, 600),
    st.floats(0, 600),
    st.floats(-300, 300),
    st.floats(0.05, 1.0),
)
def test_inertia_torques_supply_exactly_the_kinetic_energy_change(
    mode: int, we0: float, we1: float, wo0: float, wo1: float, t_out: float, dt: float
) -> None:
    """Over a step with linear speed ramps, sum of T*w_mean*dt = T_out w_out dt + delta KE."""
    p = TransmissionParams()
    t_e = 100.0
    w_e, w_out = 0.5 * (we0 + we1), 0.5 * (wo0 + wo1)
    dw_e, dw_out = (we1 - we0) / dt, (wo1 - wo0) / dt
    w1, w2 = mg_speeds(mode, w_e, w_out, p.i1, p.i2)
    dw1, dw2 = mg_speeds(mode, dw_e, dw_out, p.i1, p.i2)
    t1, t2 = mg_torques_with_inertia(mode, t_e, t_out, dw_e, dw1, dw2, p)
    work = (t_e * w_e + t1 * w1 + t2 * w2 - t_out * w_out) * dt
    dke = rotating_kinetic_energy_j(mode, we1, wo1, p) - rotating_kinetic_energy_j(
        mode, we0, wo0, p
    )
    assume(abs(dke) + abs(work) > 1e-6)
    assert work == pytest.approx(dke, rel=1e-9, abs=1e-6)


def test_lumped_inertias_follow_the_member_layout() -> None:
    p = TransmissionParams()
    m1, m2 = lumped_inertias(p, 1), lumped_inertias(p, 2)
    assert m1.engine == pytest.approx(0.205) and m1.mg2 == pytest.approx(0.06)
    assert m2.mg1 - m1.mg1 == pytest.approx(p.ring2_inertia_kgm2)  # ring 2 joins MG1 in mode 2
