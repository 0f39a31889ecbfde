"""hil_runner.commands.run: the job's summary and report (complete only once the report is
written, and why not when it is not)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

import hil_runner.commands.run as jobs
from hil_runner.cli import main
from hil_runner.loop.stop import RunInterrupted


def _short(out: Path) -> list[str]:
    return ["cycle", "ftp75", "--strategy", "rb", "--bus", "offline", "--no-balance",
            "--duration-s", "5", "--quiet", "--out", str(out)]


def test_complete_only_once_the_report_is_written(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    seen: list[dict[str, Any]] = []
    real = jobs.write_report

    def watched(out: Path, **kw: Any) -> Path:
        seen.append(json.loads((out / "summary.json").read_text()))
        return real(out, **kw)

    monkeypatch.setattr(jobs, "write_report", watched)
    assert main(_short(tmp_path / "o")) == 0
    assert seen[0]["complete"] is False and seen[0]["reason"] == "writing the report"
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["complete"] is True and s["reason"] == "done"
    assert "complete: **yes**" in (tmp_path / "o" / "report.md").read_text()
    # the job's phases are timed (no balance asked: that phase is next to nothing)
    assert set(s["phases_s"]) == {"balance", "runs", "report"}
    assert s["phases_s"]["runs"] > 0 and s["phases_s"]["report"] > 0
    assert "phases_s" not in seen[0] or "report" not in seen[0]["phases_s"]


def test_a_signal_while_the_report_is_written_is_not_complete(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def interrupted(out: Path, **kw: Any) -> Path:
        raise RunInterrupted("SIGTERM")

    monkeypatch.setattr(jobs, "write_report", interrupted)
    assert main(_short(tmp_path / "o")) == 130
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["complete"] is False
    assert s["reason"] == "interrupted (SIGTERM) while the report was written"
    assert "interrupted (SIGTERM)" in capsys.readouterr().err


def test_a_report_that_fails_leaves_a_summary_that_says_so(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def broken(out: Path, **kw: Any) -> Path:
        raise RuntimeError("no fonts")

    monkeypatch.setattr(jobs, "write_report", broken)
    with pytest.raises(RuntimeError):
        main(_short(tmp_path / "o"))
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["complete"] is False and s["reason"] == "the report failed: RuntimeError: no fonts"


def test_band_reading_builds_the_runs_calibration_and_is_recorded(tmp_path: Path) -> None:
    from controller.calibration import Calibration

    def run(reading: str) -> dict[str, Any]:
        out = tmp_path / reading
        argv = ["cycle", "hwfet", "--strategy", "rb", "--bus", "offline", "--no-balance",
                "--duration-s", "60", "--quiet", "--out", str(out), "--band-reading", reading]
        assert main(argv) == 0
        s = json.loads((out / "summary.json").read_text())
        assert s["band_reading"] == reading
        assert Calibration.load(out / "calibration.toml").rb.band_reading == reading
        assert f"read on {reading} torque" in (out / "report.md").read_text()
        return s

    shaft, wheel = run("output_shaft"), run("wheel")
    # read on K_f times the torque, Table 2 picks other set-points: another fuel figure
    assert wheel["runs"][0]["fuel_kg"] != pytest.approx(shaft["runs"][0]["fuel_kg"], rel=1e-6)


def test_a_balance_without_the_c_core_runs_on_the_python_core_and_says_why(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from controller import ccore

    monkeypatch.setenv(ccore.LIB_ENV, str(tmp_path / "missing.so"))
    args = [a for a in _short(tmp_path / "o") if a not in ("--no-balance", "--quiet")]
    assert main(args) == 0
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["balance_core"].startswith("python (") and "not built" in s["balance_core"]
    assert s["balance"][0]["core"] == "python" and s["balance"][0]["points"]
    notes = [ln for ln in capsys.readouterr().out.splitlines() if "balance on the" in ln]
    assert len(notes) == 1 and "not built" in notes[0]
