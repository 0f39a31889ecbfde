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


def test_paper_offline_end_to_end(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    """The main job, shortened: balance, four runs, summary with composite and improvement,
    the paper's tables printed, and the report written."""
    import json

    out = tmp_path / "paper"
    code = main(["paper", "--bus", "offline", "--duration-s", "60", "--out", str(out)])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    assert printed.err == ""  # nothing but errors on stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is True and s["reason"] == "done"
    assert [(r["cycle"], r["strategy"]) for r in s["runs"]] == [
        ("ftp75", "rb"),
        ("ftp75", "ecms"),
        ("hwfet", "rb"),
        ("hwfet", "ecms"),
    ]
    assert set(s["composite"]) == {"rb", "ecms"}
    assert set(s["improvement"]) == {"city", "highway", "composite"}
    assert len(s["balance"]) == 4
    # balanced on the C core where it builds, each offline run timed
    core = s["balance_core"].split()[0]
    assert core in ("c", "python") and (core == "c") == (s["balance_core"] == "c")
    assert all(b["core"] == core and len(b["run_wall_s"]) == len(b["points"])
               for b in s["balance"])
    for r in s["runs"]:
        assert r["soc_start"] == pytest.approx(
            next(
                b["soc_start"]
                for b in s["balance"]
                if (b["cycle"], b["strategy"]) == (r["cycle"], r["strategy"])
            )
        )
        assert r["bus"] == "offline" and r["timing"]["bus"] == "offline"
    assert "Table 3" in printed.out and "Table 5" in printed.out
    assert (out / "report.html").stat().st_size > 10_000
    assert (out / "ftp75_ecms" / "can.blf").exists()
