"""--controller external: the controller started first in its own process (as in the README's
two terminals), the runner hosting the loopback hub on the port both name; same results as
offline; clear errors when nothing answers or the request cannot work."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from hil_runner.cli import main

COLS = ["engine_on", "mode", "engine_speed_rpm", "engine_torque_nm", "fuel_g", "soc"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _run(out: Path) -> tuple[dict, pd.DataFrame]:
    summary = json.loads((out / "summary.json").read_text())
    return summary, pd.read_csv(out / "ftp75_ecms" / "timeseries.csv")


def test_two_terminals_on_loopback_port_equal_offline(tmp_path: Path) -> None:
    port = _free_port()
    log = open(tmp_path / "terminal1.log", "wb")  # noqa: SIM115 - closed below
    ctl = subprocess.Popen(
        [sys.executable, "-m", "controller", "--strategy", "ecms", "--bus", f"loopback:{port}",
         "--step-clock-ms", "100"],  # freshness on step time: a stalled host cannot matter
        stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT)
    try:
        time.sleep(0.5)  # terminal 1 first: the controller waits for the hub
        common = ["--duration-s", "40", "--quiet"]
        code = main(["cycle", "ftp75", "--controller", "external", "--bus", f"loopback:{port}",
                     "--out", str(tmp_path / "ext"), *common])
        assert code == 0
        assert ctl.wait(timeout=10) == 0  # the run's shutdown ended it
    finally:
        if ctl.poll() is None:
            ctl.kill()
        log.close()
    assert main(["cycle", "ftp75", "--strategy", "ecms", "--bus", "offline", "--no-balance",
                 "--out", str(tmp_path / "off"), *common]) == 0
    (se, te), (so, to) = _run(tmp_path / "ext"), _run(tmp_path / "off")
    re, ro = se["runs"][0], so["runs"][0]
    assert te[COLS].equals(to[COLS])
    assert (re["fuel_kg"], re["soc_end"]) == (ro["fuel_kg"], ro["soc_end"])
    assert re["strategy"] == "ecms" and re["bus"].startswith(f"loopback:{port} ")
    assert re["controller"]["kind"] == "external" and re["controller"]["strategy"] == "ecms"
    assert re["controller_peak_rss_mb"] is None and re["controller"]["log"] is None
    assert not (tmp_path / "ext" / "ftp75_ecms" / "controller.log").exists()
    assert "skipped" in se["balance"]


def test_nobody_answering_is_one_line_naming_the_bus(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    port = _free_port()
    code = main(["cycle", "ftp75", "--controller", "external", "--bus", f"loopback:{port}",
                 "--hello-timeout-s", "0.5", "--duration-s", "5", "--quiet",
                 "--out", str(tmp_path / "x")])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("hil-run")]
    assert code == 1 and len(err) == 1, err  # the job failed (its folder says so), not its input
    assert f"loopback:{port}" in err[0] and "within 0.5 s" in err[0]
    summary = json.loads((tmp_path / "x" / "summary.json").read_text())
    assert summary["complete"] is False and "ControllerStartError" in summary["reason"]
    assert "no CTRL_HELLO answering BENCH_CONTROL start (session nonce" in err[0]
    assert "heard nothing" in err[0]


@pytest.mark.parametrize(("argv", "words"), [
    (["--bus", "loopback"], "name its port"),
    (["--bus", "offline"], "cannot run offline"),
    (["--bus", "loopback:1", "--fault", "kill@10"], "not --controller external"),
])
def test_impossible_requests_are_refused_before_anything_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], words: str
) -> None:
    code = main(["cycle", "ftp75", "--controller", "external", "--quiet",
                 "--out", str(tmp_path / "x"), *argv])
    # only hil-run's own lines: a bus an earlier test left to the collector may warn here
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("hil-run")]
    assert code == 2 and len(err) == 1 and words in err[0], err


def test_paper_for_an_ecu_runs_its_strategy_only() -> None:
    from hil_runner.cli import build_parser
    from hil_runner.commands.run import _specs

    args = build_parser().parse_args(["paper", "--bus", "offline"])
    assert [(s.cycle, s.strategy) for s in _specs(args, "ecms")] == [
        ("ftp75", "ecms"), ("hwfet", "ecms")]
    assert len(_specs(args)) == 4


def test_one_serving_controller_answers_run_after_run(tmp_path: Path) -> None:
    port = _free_port()
    log = open(tmp_path / "terminal1.log", "wb")  # noqa: SIM115 - closed below
    ctl = subprocess.Popen(
        [sys.executable, "-m", "controller", "--strategy", "rb", "--serve",
         "--bus", f"loopback:{port}"],
        stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT)
    try:
        for i in range(2):  # each run is a session: start ... shutdown; the ECU stays up
            assert main(["cycle", "hwfet", "--controller", "external", "--bus",
                         f"loopback:{port}", "--duration-s", "5", "--quiet",
                         "--out", str(tmp_path / f"r{i}")]) == 0
            assert ctl.poll() is None
        runs = [json.loads((tmp_path / f"r{i}" / "summary.json").read_text())["runs"][0]
                for i in range(2)]
        assert runs[0]["fuel_kg"] == runs[1]["fuel_kg"] and runs[0]["steps_run"] == 50
    finally:
        ctl.terminate()
        ctl.wait(timeout=10)
        log.close()


def _serve(port: int, log_path: Path, *extra: str) -> subprocess.Popen[bytes]:
    log = open(log_path, "wb")  # noqa: SIM115 - the child holds it; closed with the process
    try:
        return subprocess.Popen(
            [sys.executable, "-m", "controller", "--strategy", "ecms", "--bus",
             f"loopback:{port}", "--step-clock-ms", "100", *extra],
            stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT)
    finally:
        log.close()


@pytest.mark.parametrize("xcp", [True, False])
def test_xcp_set_against_an_external_ecu_is_recorded_by_the_runner(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], xcp: bool
) -> None:
    port = _free_port()
    ctl = _serve(port, tmp_path / "terminal1.log", *(["--xcp"] if xcp else []))
    try:
        time.sleep(0.5)
        code = main(["cycle", "ftp75", "--controller", "external", "--bus", f"loopback:{port}",
                     "--xcp-set", "50:ecms.s_dis=0.3", "--duration-s", "10", "--quiet",
                     "--out", str(tmp_path / "ext")])
    finally:
        ctl.terminate()
        ctl.wait(timeout=10)
    if not xcp:  # the hello says no XCP: refused at the handshake, in one line
        err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("hil-run")]
        assert code == 1 and len(err) == 1, err
        assert "announces no XCP (CTRL_HELLO.HelloXcp = 0)" in err[0]
        return
    assert code == 0
    run = json.loads((tmp_path / "ext" / "ftp75_ecms" / "run.json").read_text())
    assert run["controller"]["xcp"] is True
    # the ECU reports nothing itself: the runner's record, with the value it read back
    assert run["xcp"] == {"calibration_changes": [
        {"step": 50, "characteristic": "ecms.s_dis", "old": 0.905, "new": 0.3}],
        "recorded_by": "the runner (--xcp-set)"}
