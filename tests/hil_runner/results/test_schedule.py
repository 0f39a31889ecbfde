import numpy as np

from hil_runner.results.schedule import schedule_figures


def test_period_and_lateness_of_a_schedule_with_one_stall():
    starts = np.arange(100) * 0.1
    starts[50:] += 0.25  # one stall of 250 ms; later steps keep their slots' offset
    f = schedule_figures(starts, 0.1, realtime=True)
    assert abs(f["period_p50_ms"] - 100.0) < 1e-6
    assert abs(f["period_max_ms"] - 350.0) < 1e-6
    assert abs(f["lateness_max_ms"] - 250.0) < 1e-6
    assert f["lagging_steps"] == 50  # 250 ms >= one period behind from step 50 on


def test_lock_step_reports_period_only():
    f = schedule_figures(np.array([0.0, 0.002, 0.004]), 0.1, realtime=False)
    assert abs(f["period_p50_ms"] - 2.0) < 1e-9
    assert f["lateness_max_ms"] is None and f["lagging_steps"] is None


def test_too_few_steps_give_none():
    f = schedule_figures(np.array([0.0]), 0.1, realtime=True)
    assert f["period_p50_ms"] is None and f["lateness_max_ms"] == 0.0
