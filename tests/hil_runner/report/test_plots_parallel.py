"""hil_runner.report.plots: figures drawn by two processes are the ones one process draws."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from hil_runner.report import plots
from hil_runner.report.data import load_run_folder


def test_two_workers_draw_the_same_figures_in_report_order(
    make_run_folder: Callable[..., Path], tmp_path: Path
) -> None:
    d = make_run_folder("par", command="cycle", runs=(("ftp75", "rb"),))
    folder = load_run_folder(d)
    one = plots.make_figures(folder, tmp_path / "one", dpi=40, workers=1)
    two = plots.make_figures(folder, tmp_path / "two", dpi=40, workers=2)
    assert [f.filename for f in two] == [f.filename for f in one] and len(one) >= 5
    assert two == one  # captions and notes came back from the workers
    for f in one:
        assert (tmp_path / "two" / f.filename).read_bytes() == (
            tmp_path / "one" / f.filename).read_bytes(), f.filename


@pytest.mark.parametrize(("idle", "want"), [(1.7, 2), (0.95, 2), (0.5, 1), (0.0, 1)])
def test_a_second_process_only_when_a_cpu_is_idle_now(
    monkeypatch: pytest.MonkeyPatch, idle: float, want: int
) -> None:
    monkeypatch.setattr(plots.os, "cpu_count", lambda: 2)
    monkeypatch.setattr(plots, "idle_cpus", lambda: idle)
    # the load average is not asked: it still counts a paper job's own bus runs
    load = 1.5 if want == 2 else 0.0
    monkeypatch.setattr(plots.os, "getloadavg", lambda: (load, load, load))
    assert plots.figure_workers() == want


@pytest.mark.parametrize(("load", "want"), [(0.3, 2), (1.5, 1)])
def test_without_proc_stat_the_load_average_decides(
    monkeypatch: pytest.MonkeyPatch, load: float, want: int
) -> None:
    monkeypatch.setattr(plots.os, "cpu_count", lambda: 2)
    monkeypatch.setattr(plots, "idle_cpus", lambda: None)
    monkeypatch.setattr(plots.os, "getloadavg", lambda: (load, load, load))
    assert plots.figure_workers() == want


def test_idle_cpus_counts_the_idle_ticks_of_the_window(monkeypatch: pytest.MonkeyPatch) -> None:
    ticks = iter([(1000, 4000), (1150, 4200)])  # 150 of 200 ticks idle
    monkeypatch.setattr(plots, "_cpu_ticks", lambda: next(ticks))
    monkeypatch.setattr(plots.os, "cpu_count", lambda: 2)
    assert plots.idle_cpus(0.0) == pytest.approx(1.5)
    monkeypatch.undo()
    real = plots.idle_cpus()  # this machine's /proc/stat, if it has one
    assert real is None or 0.0 <= real <= (plots.os.cpu_count() or 1) + 1e-9


def test_workers_closed_under_the_jobs_signal_handler_end_quietly(
    make_run_folder: Callable[..., Path], tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """``hil-run paper`` draws its figures inside ``stop_signals``; the forked workers must
    not inherit its raising handler, or the pool's SIGTERM at exit prints their tracebacks."""
    from hil_runner.loop.stop import stop_signals

    folder = load_run_folder(make_run_folder("sig", command="cycle", runs=(("ftp75", "rb"),)))
    with stop_signals():
        figs = plots.make_figures(folder, tmp_path / "figs", dpi=40, workers=2)
    assert len(figs) >= 5
    err = capfd.readouterr().err
    assert "Traceback" not in err and "RunInterrupted" not in err
