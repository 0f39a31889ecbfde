import os

import pytest

from hil_runner.loop import rt


def test_plan_gives_the_controller_its_own_cpu():
    p = rt.plan_cpus({0, 1, 2})
    assert p.controller_cpus == {2} and p.plant_cpus == {0, 1} and not p.warnings


def test_one_cpu_is_shared_with_a_warning():
    p = rt.plan_cpus({3})
    assert p.controller_cpus == p.plant_cpus == {3}
    assert "share" in p.warnings[0]


def test_no_cpu_is_an_error():
    with pytest.raises(ValueError):
        rt.plan_cpus(set())


def test_refused_calls_become_warnings(monkeypatch):
    def refuse(*a):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setaffinity", refuse)
    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    w = rt.apply_rt(0, frozenset({0}), 10)
    assert len(w) == 2 and "SCHED_FIFO refused" in w[1] and "Operation not permitted" in w[0]


def test_apply_and_reset_on_a_child_process():
    import subprocess
    import sys

    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(5)"])
    try:
        cpu = min(os.sched_getaffinity(0))
        w = rt.apply_rt(child.pid, frozenset({cpu}), 1)
        assert os.sched_getaffinity(child.pid) == {cpu}
        if not w:  # SCHED_FIFO permitted here
            assert os.sched_getscheduler(child.pid) == os.SCHED_FIFO
            rt.reset_scheduler(child.pid)
            assert os.sched_getscheduler(child.pid) == os.SCHED_OTHER
    finally:
        child.kill()
        child.wait()


def test_session_pins_and_releases_this_thread(monkeypatch):
    calls = []
    monkeypatch.setattr(rt, "apply_rt", lambda pid, cpus, prio: calls.append((pid, prio)) or [
        f"--rt: refused {pid}"])
    before = os.sched_getaffinity(0)
    s = rt.RtSession()
    s.pin_plant()
    s.pin_controller(1234)
    s.pin_controller(1234)
    s.release()
    assert calls == [(0, rt.PLANT_PRIORITY), (1234, rt.CONTROLLER_PRIORITY)] * 1 + [
        (1234, rt.CONTROLLER_PRIORITY)]
    assert s.warnings.count("--rt: refused 1234") == 1  # each warning once
    assert os.sched_getaffinity(0) == before
    assert s.as_dict()["warnings"] == s.warnings
