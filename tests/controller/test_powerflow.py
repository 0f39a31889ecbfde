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
