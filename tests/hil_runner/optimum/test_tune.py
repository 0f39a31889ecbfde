"""tune: brentq on the ECMS equivalence factor gives a charge-balanced run."""

from __future__ import annotations

import pytest

from hil_runner.calibrate import build_calibration
from hil_runner.optimum.tune import TUNE_TOLERANCE, scaled, tune
from plant.config import PlantConfig


def test_scaled_scales_both_factors() -> None:
    cal = build_calibration(PlantConfig.default())
    s = scaled(cal, 1.5)
    assert s.ecms.s_dis == pytest.approx(1.5 * cal.ecms.s_dis)
    assert s.ecms.s_chg == pytest.approx(1.5 * cal.ecms.s_chg)
    assert s.hash != cal.hash


def test_tune_converges_on_a_short_cycle() -> None:
    res = tune("ftp75", duration_s=100.0)
    assert res.converged
    assert abs(res.nec_share) <= TUNE_TOLERANCE
    assert res.evaluations <= 25
    factors = [r["factor"] for r in res.curve]
    assert factors == sorted(factors)
    # nec_share rises with the factor (the search relies on it)
    assert res.curve[0]["nec_share"] < 0 < res.curve[-1]["nec_share"]
