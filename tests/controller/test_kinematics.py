"""Eqs (5)-(12): lossless power balance, the synchronous point, agreement with the plant."""

from __future__ import annotations

import numpy as np
import pytest

from controller.kinematics import mg_speeds, mg_torques, sync_ratio

I1, I2 = 0.40, 0.50


@pytest.mark.parametrize("mode", [1, 2])
def test_lossless_power_balance(mode: int) -> None:
    rng = np.random.default_rng(mode)
    w_e, w_out = rng.uniform(0, 600, 500), rng.uniform(0, 400, 500)
    t_e, t_out = rng.uniform(0, 250, 500), rng.uniform(-500, 800, 500)
    w1, w2 = mg_speeds(mode, w_e, w_out, I1, I2)
    t1, t2 = mg_torques(mode, t_e, t_out, I1, I2)
    np.testing.assert_allclose(t_e * w_e + t1 * w1 + t2 * w2, t_out * w_out, rtol=1e-12, atol=1e-6)


def test_synchronous_point_is_shared_by_both_modes() -> None:
    r = sync_ratio(I1, I2)
    assert r == pytest.approx((1 - I1) * (1 + I2) / I2)
    w_out = 123.0
    for mode in (1, 2):
        w1, _ = mg_speeds(mode, r * w_out, w_out, I1, I2)
        assert abs(float(w1)) < 1e-9
    assert float(mg_speeds(1, r * w_out, w_out, I1, I2)[1]) == pytest.approx(
        float(mg_speeds(2, r * w_out, w_out, I1, I2)[1]))


def test_mode_array_selects_per_element() -> None:
    modes = np.array([1, 2, 1, 2])
    w1, w2 = mg_speeds(modes, 300.0, 100.0, I1, I2)
    for k, m in enumerate(modes):
        a, b = mg_speeds(int(m), 300.0, 100.0, I1, I2)
        assert w1[k] == a and w2[k] == b


def test_same_equations_as_the_plant() -> None:
    transmission = pytest.importorskip("plant.transmission")
    rng = np.random.default_rng(7)
    for mode in (1, 2):
        w_e, w_out = rng.uniform(0, 600, 50), rng.uniform(0, 400, 50)
        t_e, t_out = rng.uniform(0, 250, 50), rng.uniform(-500, 800, 50)
        np.testing.assert_allclose(mg_speeds(mode, w_e, w_out, I1, I2),
                                   transmission.mg_speeds(mode, w_e, w_out, I1, I2))
        np.testing.assert_allclose(mg_torques(mode, t_e, t_out, I1, I2),
                                   transmission.mg_torques(mode, t_e, t_out, I1, I2))


def _bits(a: object) -> bytes:
    return np.asarray(a, dtype=np.float64).tobytes()


@pytest.mark.parametrize("mode", [1, 2])
def test_one_mode_equations_are_mg_speeds_and_torques_bit_for_bit(mode: int) -> None:
    """mode_speeds / mode_torques (one mode's equations) == mg_speeds / mg_torques."""
    from controller.kinematics import mode_speeds, mode_torques

    rng = np.random.default_rng(10 + mode)
    w_e = np.concatenate([rng.uniform(-100.0, 700.0, 200), [0.0, -0.0]])
    t_e = np.concatenate([rng.uniform(-50.0, 300.0, 200), [0.0, -0.0]])
    for w_out, t_out in [(0.0, 0.0), (-0.0, -0.0), *rng.uniform(-300.0, 900.0, (20, 2))]:
        ref = [np.broadcast_to(a, w_e.shape) for a in mg_speeds(mode, w_e, w_out, I1, I2)]
        got = [np.broadcast_to(a, w_e.shape) for a in mode_speeds(mode, w_e, w_out, I1, I2)]
        assert [_bits(a) for a in got] == [_bits(a) for a in ref]
        ref = [np.broadcast_to(a, t_e.shape) for a in mg_torques(mode, t_e, t_out, I1, I2)]
        got = [np.broadcast_to(a, t_e.shape) for a in mode_torques(mode, t_e, t_out, I1, I2)]
        assert [_bits(a) for a in got] == [_bits(a) for a in ref]
        # scalars too (the engine at rest)
        assert _bits(mode_torques(mode, 0.0, t_out, I1, I2)) == _bits(
            [float(a) for a in mg_torques(mode, 0.0, t_out, I1, I2)])
