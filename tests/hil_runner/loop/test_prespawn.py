"""hil_runner/loop/prespawn.py: a bus job starts each next run's controller while the run
before it writes its files, and never leaves one behind."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from hil_runner.cli import main
from hil_runner.loop import session
from hil_runner.loop.prespawn import NextController
from hil_runner.loop.session import RunSpec


def test_the_next_controller_comes_up_while_the_last_run_writes_its_files(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    events: list[str] = []
    procs: list[Any] = []

    class Watched(session.ControllerProcess):
        def __init__(self, **kw: Any) -> None:
            events.append(f"spawn {kw['log_path'].parent.name}")
            super().__init__(**kw)
            procs.append(self.proc)

    real_finish = session.CycleRun.finish

    def finish(run: session.CycleRun) -> Any:
        events.append(f"finish {run.out_dir.name if run.out_dir else '?'}")
        return real_finish(run)

    monkeypatch.setattr(session, "ControllerProcess", Watched)
    monkeypatch.setattr(session.CycleRun, "finish", finish)
    out = tmp_path / "job"
    assert main(["paper", "--bus", "loopback", "--no-balance", "--duration-s", "2", "--quiet",
                 "--out", str(out)]) == 0
    runs = [r["cycle"] + "_" + r["strategy"] for r in
            json.loads((out / "summary.json").read_text())["runs"]]
    assert len(runs) == 4
    want = [f"spawn {runs[0]}"]
    for a, b in zip(runs, runs[1:], strict=False):
        want += [f"spawn {b}", f"finish {a}"]
    assert events == [*want, f"finish {runs[-1]}"]
    assert all(p.poll() is not None for p in procs)  # every one of them reaped
    for r in json.loads((out / "summary.json").read_text())["runs"]:
        assert r["complete"] and r["steps_run"] == 20


def _run(error: str | None) -> Any:
    return SimpleNamespace(error=error)


def test_no_next_controller_after_a_failed_or_last_run_or_offline(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    spawned: list[str] = []
    monkeypatch.setattr("hil_runner.loop.prespawn.spawn_controller",
                        lambda spec, *a: spawned.append(spec.strategy) or object())
    specs = [RunSpec("ftp75", "rb"), RunSpec("ftp75", "ecms")]
    endpoint: Any = SimpleNamespace()
    nxt = NextController(specs, endpoint, tmp_path / "cal.toml", tmp_path, None)
    nxt.start_after(0, _run("controller process exited with code 1"))
    nxt.start_after(1, _run(None))  # the last run: nothing follows it
    assert spawned == [] and nxt.take() is None
    nxt.start_after(0, _run(None))
    assert spawned == ["ecms"] and nxt.take() is not None and nxt.take() is None
    offline = NextController(specs, None, tmp_path / "cal.toml", tmp_path, None)
    offline.start_after(0, _run(None))
    external = NextController(specs, endpoint, tmp_path / "cal.toml", tmp_path,
                              SimpleNamespace())  # type: ignore[arg-type]
    external.start_after(0, _run(None))
    assert spawned == ["ecms"]


def test_a_controller_started_for_a_run_that_never_comes_is_reaped(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    exits: list[bool] = []

    class Proc:
        def __exit__(self, *a: Any) -> None:
            exits.append(True)

    monkeypatch.setattr("hil_runner.loop.prespawn.spawn_controller", lambda *a: Proc())
    nxt = NextController([RunSpec("ftp75", "rb"), RunSpec("hwfet", "rb")],
                         SimpleNamespace(), tmp_path, tmp_path, None)  # type: ignore[arg-type]
    nxt.start_after(0, _run(None))
    nxt.discard()
    assert exits == [True] and nxt.take() is None
    nxt.discard()  # nothing waiting: nothing to do
    assert exits == [True]
