from __future__ import annotations

import subprocess
import sys

import pytest

from hil_runner.cli import build_parser, main


@pytest.mark.parametrize("sub", ["paper", "cycle", "replay", "calibrate", "busload"])
def test_every_subcommand_has_help(sub: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main([sub, "--help"])
    assert exc.value.code == 0
    assert "usage: hil-run" in capsys.readouterr().out


def test_top_level_help_teaches_the_buses() -> None:
    text = build_parser().format_help()
    for word in ("paper", "cycle", "loopback", "offline", "vcan0"):
        assert word in text


def test_controller_module_help() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "controller", "--help"], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0 and "--strategy" in out.stdout


def test_controller_exits_with_clear_error_when_bus_cannot_open() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "controller", "--strategy", "rb", "--bus", "socketcan:nosuch7"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2
    assert "cannot open CAN bus socketcan:nosuch7" in out.stderr


def test_bad_cycle_is_one_line_error(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("time_s,speed_mps\n0,0\n1,-3\n")
    code = main(
        [
            "cycle",
            str(bad),
            "--strategy",
            "rb",
            "--bus",
            "offline",
            "--out",
            str(tmp_path / "o"),
            "--quiet",
        ]
    )
    err = capsys.readouterr().err
    assert code != 0
    assert "bad.csv" in err and len(err.strip().splitlines()) == 1
