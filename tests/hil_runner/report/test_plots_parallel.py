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


@pytest.mark.parametrize(("load", "want"), [(0.3, 2), (1.5, 1)])
def test_a_second_process_only_when_a_cpu_is_idle(
    monkeypatch: pytest.MonkeyPatch, load: float, want: int
) -> None:
    monkeypatch.setattr(plots.os, "cpu_count", lambda: 2)
    monkeypatch.setattr(plots.os, "getloadavg", lambda: (load, load, load))
    assert plots.figure_workers() == want
