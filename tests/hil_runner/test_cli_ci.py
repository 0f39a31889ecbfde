"""The CLI behaves like a CI tool: exit codes, inputs checked first, progress only on a
terminal's stderr, timing verdicts and JUnit, a summary that never says "running" after
the process ended, and a runner killed with SIGKILL leaves a reportable folder."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pandas as pd
import pytest

from hil_runner.cli import build_parser, main


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.startswith("hil-run ")


def test_help_lists_the_exit_codes(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    for code in ("0 ", "1 ", "2 ", "3 ", "130 "):
        assert f"  {code}" in out


@pytest.mark.parametrize("argv", [
    ["paper"], ["cycle", "ftp75", "--strategy", "rb"], ["dp", "ftp75"], ["tune", "ftp75"],
    ["sweep", "s.toml"], ["replay", "x.blf", "--strategy", "rb"], ["report", "d"],
    ["calibrate"], ["busload"], ["timing", "d", "--max-misses", "0"],
])
def test_every_subcommand_takes_quiet_and_out(argv: list[str]) -> None:
    args = build_parser().parse_args([*argv, "--quiet", "--out", "somewhere"])
    assert args.quiet is True and args.out == Path("somewhere")


def test_every_option_has_help() -> None:
    parser = build_parser()
    subs = next(a for a in parser._actions if a.dest == "command")
    for name, p in subs.choices.items():  # type: ignore[union-attr]
        for a in p._actions:
            if a.option_strings and a.dest != "help":
                assert a.help, f"hil-run {name} {a.option_strings[0]} has no help"


def test_bad_bus_is_found_before_any_work(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "o"
    code = main(["cycle", "ftp75", "--strategy", "rb", "--bus", "nonsense", "--out", str(out)])
    cap = capsys.readouterr()
    assert code == 2 and "nonsense" in cap.err and len(cap.err.strip().splitlines()) == 1
    assert "balanced" not in cap.out and not out.exists()  # no balance step, nothing written


def test_too_fast_cycle_is_bad_input_not_a_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    csv = tmp_path / "fast.csv"
    csv.write_text("time_s,speed_mps\n0,0\n1,5\n2,500\n3,0\n")
    code = main(["cycle", str(csv), "--strategy", "rb", "--bus", "offline",
                 "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and "500" in err and "Traceback" not in err


def test_a_crash_leaves_a_summary_that_says_so(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import hil_runner.commands.run as jobs

    def boom(*a: object, **k: object) -> None:
        raise RuntimeError("simulated bug")

    monkeypatch.setattr(jobs, "run_cycle", boom)
    out = tmp_path / "o"
    with pytest.raises(RuntimeError):
        jobs.run_job(build_parser().parse_args(
            ["cycle", "ftp75", "--strategy", "rb", "--bus", "offline", "--no-balance",
             "--quiet"]), out)
    s = json.loads((out / "summary.json").read_text())
    assert s["reason"] == "RuntimeError: simulated bug" and s["complete"] is False


def test_progress_is_not_written_when_output_is_redirected(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["cycle", "ftp75", "--strategy", "rb", "--bus", "offline", "--duration-s", "30",
                 "--no-balance", "--out", str(tmp_path / "o")])
    cap = capsys.readouterr()
    assert code == 0
    assert "\r" not in cap.out and "\r" not in cap.err and "%|" not in cap.err
    # 30 s of FTP-75 burns no fuel: the line says n/a instead of crashing
    assert "ftp75 rb: " in cap.out


def test_timing_limit_broken_exits_3_with_one_line_and_junit(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, junit = tmp_path / "o", tmp_path / "j.xml"
    code = main(["cycle", "ftp75", "--strategy", "rb", "--duration-s", "3", "--no-balance",
                 "--bus", "loopback", "--fault", "delay=30ms", "--max-misses", "0",
                 "--junit", str(junit), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 3
    assert len(err) == 1 and "--max-misses 0" in err[0] and "ftp75_rb" in err[0]
    assert "deadline misses 30" in err[0]
    root = ET.parse(junit).getroot()
    failed = [tc.get("name") for tc in root.iter("testcase") if tc.find("failure") is not None]
    assert failed == ["timing --max-misses"]
    # everything was written, and the run can be judged again without re-running
    assert (out / "ftp75_rb" / "timeseries.csv").is_file()
    assert main(["timing", str(out), "--max-misses", "0"]) == 3
    assert main(["timing", str(out), "--max-misses", "30", "--quiet"]) == 0
    assert main(["timing", str(out)]) == 2  # no limit given


def test_sigkilled_runner_leaves_a_folder_the_report_can_draw(tmp_path: Path) -> None:
    out = tmp_path / "killed"
    ts_file = out / "ftp75_rb" / "timeseries.csv"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil_runner.cli", "cycle", "ftp75", "--strategy", "rb",
         "--bus", "loopback", "--no-balance", "--quiet", "--out", str(out)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 90.0
        rows = 0
        while time.monotonic() < deadline and rows < 300:
            time.sleep(0.5)
            if ts_file.is_file():
                rows = len(ts_file.read_text().splitlines()) - 1
        assert rows >= 300, f"only {rows} rows streamed"
    finally:  # the runner and its controller process, by the group we started
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    s = json.loads((out / "summary.json").read_text())
    assert s["reason"] == "running"
    ts = pd.read_csv(ts_file)
    assert len(ts) >= 300 and list(ts["step"][:3]) == [0, 1, 2]
    assert (out / "ftp75_rb" / "can.log").stat().st_size > 0
    r = subprocess.run([sys.executable, "-m", "hil_runner.cli", "report", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "never finished" in r.stderr
    md = (out / "report.md").read_text()
    assert "never finished" in md and "ftp75_rb" in md


def test_unwritable_out_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    code = main(["cycle", "ftp75", "--strategy", "rb", "--bus", "offline", "--no-balance",
                 "--duration-s", "5", "--out", str(blocker / "sub")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert str(blocker / "sub") in err
