"""pyxcp as the XCP master of a lock-step loopback run (examples/xcp_session.py, docs/xcp.md).

One run of ``hil-run cycle --xcp`` on loopback:PORT with pyxcp on the bus: the UPLOADed
table equals the calibration file, DAQ on the step event gives >= 100 samples before and
after a DOWNLOAD of ``ecms.s_dis``, the change takes effect at the step boundary after it
and is in run.json, and up to that step the run equals the same run offline (XCP traffic
on the bus changes nothing), after it the decisions differ.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import pandas as pd
import pytest
from asammdf import MDF

from controller.calibration import Calibration
from controller.ecms import soc_factor
from hil_runner.cli import main

ROOT = Path(__file__).resolve().parents[3]
RUN = ["cycle", "ftp75", "--strategy", "ecms", "--duration-s", "300", "--no-balance", "--quiet"]
NEW_S_DIS = 1.4


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory, xcp_example: ModuleType,
            free_port: Callable[[], int]) -> dict[str, Any]:
    tmp = tmp_path_factory.mktemp("xcp")
    runtime = tmp / "xdg"
    runtime.mkdir(mode=0o700)
    os.environ["XDG_RUNTIME_DIR"] = str(runtime)  # module scope: the autouse fixture's is per test
    a2l = tmp / "ahs2.a2l"
    assert main(["a2l", "--out", str(a2l), "--quiet"]) == 0
    ex = xcp_example
    port = free_port()
    runner = subprocess.Popen(
        [sys.executable, "-m", "hil_runner.cli", *RUN, "--bus", f"loopback:{port}", "--xcp",
         "--out", str(tmp / "bus")], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        env=dict(os.environ), cwd=ROOT)
    try:
        args = ex.argparse.Namespace(
            port=port, a2l=a2l, calibration=None, set=[f"ecms.s_dis={NEW_S_DIS}"], steps=100,
            mf4=tmp / "daq.mf4", cmd_id=0x6F0, res_id=0x6F1, wait_s=30.0, rows=True)
        out = ex.run_session(args)
        log, _ = runner.communicate(timeout=120)
    finally:
        if runner.poll() is None:
            runner.kill()
            runner.wait()
    assert runner.returncode == 0, log.decode(errors="replace")[-2000:]
    assert main([*RUN, "--bus", "offline", "--out", str(tmp / "offline")]) == 0
    return {"out": out, "bus": tmp / "bus" / "ftp75_ecms", "offline": tmp / "offline" /
            "ftp75_ecms"}


def _change(session: dict[str, Any]) -> dict[str, Any]:
    run = json.loads((session["bus"] / "run.json").read_text())
    (change,) = run["xcp"]["calibration_changes"]
    return change


def test_upload_equals_the_calibration_file(session: dict[str, Any]) -> None:
    assert session["out"]["upload_equals_calibration"] is True


def test_the_download_is_recorded_in_the_run_summary(session: dict[str, Any]) -> None:
    change = _change(session)
    cal = Calibration.load_default()
    assert change["characteristic"] == "ecms.s_dis"
    assert (change["old"], change["new"]) == (cal.ecms.s_dis, NEW_S_DIS)
    # the DOWNLOAD went after the last sample seen; it takes effect at a later step boundary
    assert change["step"] > session["out"]["downloaded_after_step"]


def test_daq_measures_the_factor_before_and_after_the_change(session: dict[str, Any]) -> None:
    rows = session["out"]["rows"]
    assert len(rows) >= 200
    steps = [r["step"] for r in rows]
    assert steps == list(range(steps[0], steps[0] + len(steps)))  # every step, none lost
    cal = Calibration.load_default()
    at = _change(session)["step"]
    for r in rows:
        s = NEW_S_DIS if r["step"] >= at else cal.ecms.s_dis
        assert r["strategy.s_dis"] == pytest.approx(soc_factor(cal, r["in.soc"]) * s, rel=1e-4)
    mdf = MDF(session["out"]["mf4"])
    assert len(mdf.get("strategy.s_dis").samples) == len(rows)
    assert mdf.get("chosen.engine_speed_rpm").unit == "rpm"


def test_run_equals_offline_until_the_change_and_differs_after(session: dict[str, Any]) -> None:
    at = _change(session)["step"]
    bus = pd.read_csv(session["bus"] / "timeseries.csv")
    off = pd.read_csv(session["offline"] / "timeseries.csv")
    cols = ["engine_on", "mode", "engine_speed_rpm", "engine_torque_nm", "soc", "fuel_g"]
    pd.testing.assert_frame_equal(bus.loc[: at - 1, cols], off.loc[: at - 1, cols])
    assert (bus.loc[at:, "engine_torque_nm"] != off.loc[at:, "engine_torque_nm"]).any()
