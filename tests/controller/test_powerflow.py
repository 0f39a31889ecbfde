"""powerflow.evaluate_ev: the engine-at-rest evaluation every strategy makes each step, as
floats, gives evaluate()'s numbers bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from controller.calibration import Calibration
from controller.powerflow import PowerFlow, battery_state, evaluate, evaluate_ev

FIELDS = ("w_mg1_radps", "w_mg2_radps", "t_mg1_nm", "t_mg2_nm", "p_mg1_w", "p_mg2_w",
          "p_batt_w", "p_chem_w", "violation")


def _bits(flow: PowerFlow) -> dict[str, bytes]:
    return {f: np.asarray(getattr(flow, f), dtype=np.float64).tobytes() for f in FIELDS}


@pytest.fixture(scope="module")
def cal() -> Calibration:
    return Calibration.load_default()


def test_evaluate_ev_equals_evaluate_bit_for_bit(cal: Calibration) -> None:
    rng = np.random.default_rng(7)
    lim = cal.limits
    # the cycles' range and far beyond it (every limit violated somewhere), both signs,
    # exact zeros (signed zeros must come out as evaluate's), SOC at and past its window
    w_out = np.concatenate([rng.uniform(-150.0, 1500.0, 3000), [0.0, -0.0, 1e-9, 2500.0]])
    t_out = np.concatenate([rng.uniform(-3000.0, 3000.0, 3000), [0.0, -0.0, -1e-9, 0.0]])
    socs = [lim.soc_min, lim.soc_max, 0.2, 0.5, 0.9]
    feasible = 0
    for k, (w, t) in enumerate(zip(w_out, t_out, strict=True)):
        batt = battery_state(cal, socs[k % len(socs)] if k % 7 == 0 else
                             float(rng.uniform(0.3, 0.7)))
        want = evaluate(cal, batt, np.array([1, 2]), 0.0, 0.0, float(w), float(t))
        got = evaluate_ev(cal, batt, float(w), float(t))
        assert _bits(got) == _bits(want), (k, w, t, batt.soc)
        assert list(got.mode) == [1, 2]
        feasible += int(want.feasible.sum())
    # both outcomes were met, or the comparison would say little
    assert 0 < feasible < 2 * w_out.size


def test_chemical_power_array_and_scalar_forms_equal_the_formula(cal: Calibration) -> None:
    """chemical_power (4 R chosen per point) and chemical_power_scalar give the written
    formula's floats, across both signs, zeros and beyond the maximum-power point."""
    import math

    from controller.powerflow import chemical_power, chemical_power_scalar

    rng = np.random.default_rng(3)
    for soc in (0.2, 0.45, 0.6, 0.9):
        batt = battery_state(cal, soc)
        p_top = batt.voc_v ** 2 / (4.0 * batt.r_dis_ohm)
        p = np.concatenate([rng.uniform(-2.0 * p_top, 2.0 * p_top, 500),
                            [0.0, -0.0, p_top, -p_top, 1e-300, -1e-300]])
        r = np.where(p > 0.0, batt.r_dis_ohm, batt.r_chg_ohm)
        disc = np.maximum(batt.voc_v * batt.voc_v - 4.0 * r * p, 0.0)
        want = batt.voc_v * (2.0 * p / (batt.voc_v + np.sqrt(disc)))
        assert chemical_power(batt, p).tobytes() == want.tobytes()
        scalar = [chemical_power_scalar(batt, float(v)) for v in p]
        assert np.array(scalar).tobytes() == want.tobytes()
        assert all(math.isfinite(v) for v in scalar)


def test_repeated_calls_give_what_a_first_call_gives(cal: Calibration) -> None:
    """The one-entry caches of battery_state and of ev_points' machine figures: a call at
    the last call's point (a standstill, an SOC that did not move by a CAN step) gives the
    numbers a fresh evaluation gives, whatever the battery, the zero's sign or the
    calibration in between."""
    import dataclasses

    from controller.powerflow import _battery_state

    # limits every moving point breaks and a lower pack limit: other figures, same point
    other = dataclasses.replace(cal, limits=dataclasses.replace(
        cal.limits, mg_speed_max_rpm=1.0, mg_power_max_w=1.0, batt_power_max_w=1000.0))
    points = [(0.0, 0.0), (0.0, 0.0), (-0.0, 0.0), (-0.0, -0.0), (0.0, -0.0),
              (300.0, 150.0), (300.0, 150.0), (300.0, 150.0), (-20.0, -800.0)]
    socs = [0.5, 0.5, 0.2, 0.9, 0.9, -0.0, 0.0, 0.0, 0.55]
    for (w, t), soc in zip(points, socs, strict=True):
        for c in (cal, cal, other, other, cal):  # each point again, then on the other one
            batt = battery_state(c, soc)
            fresh = _battery_state(c, soc)
            assert np.array(dataclasses.astuple(batt)).tobytes() == \
                np.array(dataclasses.astuple(fresh)).tobytes(), soc
            want = evaluate(c, fresh, np.array([1, 2]), 0.0, 0.0, w, t)
            assert _bits(evaluate_ev(c, batt, w, t)) == _bits(want), (w, t, soc)
