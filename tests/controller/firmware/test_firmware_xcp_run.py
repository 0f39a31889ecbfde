"""pyxcp as the XCP master of the C firmware ECU on a lock-step loopback run.

``hil-run cycle --core c --xcp`` spawns the firmware's own node and XCP slave
(controller/firmware/host.py: ahs2_node.c + ahs2_xcp.c from the shared library) on
loopback:PORT; examples/xcp_session.py, with the addresses of the firmware build's A2L,
UPLOADs a table (equal to the calibration file), measures >= 100 steps by DAQ before and
after a DOWNLOAD of ``ecms.s_dis``, and the run's run.json has the C slave's record of the
change. Up to that step the run equals the Python core's offline run to the bit; after it
the decisions differ.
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
from firmware_build import FIRMWARE, build_firmware, built_core

from controller import ccore
from controller.calibration import Calibration
from controller.ecms import soc_factor
from hil_runner.cli import main

ROOT = Path(__file__).resolve().parents[3]
RUN = ["cycle", "ftp75", "--strategy", "ecms", "--duration-s", "300", "--no-balance", "--quiet"]
NEW_S_DIS = 1.4


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory, xcp_example: ModuleType,
            free_port: Callable[[], int]) -> dict[str, Any]:
    core = built_core()
    build_firmware("a2l")
    tmp = tmp_path_factory.mktemp("cxcp")
    runtime = tmp / "xdg"
    runtime.mkdir(mode=0o700)
    env = dict(os.environ, XDG_RUNTIME_DIR=str(runtime), **{ccore.LIB_ENV: str(core.path)})
    saved = {k: os.environ.get(k) for k in ("XDG_RUNTIME_DIR", ccore.LIB_ENV)}
    os.environ.update({k: env[k] for k in saved})
    ex = xcp_example
    port = free_port()
    runner = subprocess.Popen(
        [sys.executable, "-m", "hil_runner.cli", *RUN, "--bus", f"loopback:{port}", "--xcp",
         "--core", "c", "--out", str(tmp / "bus")], stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, env=env, cwd=ROOT)
    try:
        args = ex.argparse.Namespace(
            port=port, a2l=FIRMWARE / "build" / "ahs2_ecu.a2l", calibration=None,
            set=[f"ecms.s_dis={NEW_S_DIS}"], steps=100, mf4=tmp / "daq.mf4", cmd_id=0x6F0,
            res_id=0x6F1, wait_s=30.0, rows=True)
        out = ex.run_session(args)
        log, _ = runner.communicate(timeout=180)
    finally:
        if runner.poll() is None:
            runner.kill()
            runner.wait()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    assert runner.returncode == 0, log.decode(errors="replace")[-2000:]
    assert main([*RUN, "--bus", "offline", "--out", str(tmp / "offline")]) == 0
    return {"out": out, "bus": tmp / "bus" / "ftp75_ecms", "offline": tmp / "offline" /
            "ftp75_ecms"}


def _run(session: dict[str, Any]) -> dict[str, Any]:
    return dict(json.loads((session["bus"] / "run.json").read_text()))


def test_the_c_slave_uploads_the_calibration_files_table(session: dict[str, Any]) -> None:
    assert session["out"]["upload_equals_calibration"] is True
    assert _run(session)["controller_core"] == "c"


def test_the_c_slaves_record_of_the_download_is_in_run_json(session: dict[str, Any]) -> None:
    xcp = _run(session)["xcp"]
    (change,) = xcp["calibration_changes"]
    cal = Calibration.load_default()
    assert change["characteristic"] == "ecms.s_dis"
    assert (change["old"], change["new"]) == (cal.ecms.s_dis, NEW_S_DIS)
    assert change["step"] > session["out"]["downloaded_after_step"]
    assert xcp["daq_steps"] >= 200 and "changes_not_kept" in xcp  # the C slave's keys


def test_daq_measures_the_c_cores_factor_before_and_after(session: dict[str, Any]) -> None:
    rows = session["out"]["rows"]
    assert len(rows) >= 200
    steps = [r["step"] for r in rows]
    assert steps == list(range(steps[0], steps[0] + len(steps)))  # every step, none lost
    cal = Calibration.load_default()
    at = _run(session)["xcp"]["calibration_changes"][0]["step"]
    for r in rows:
        s = NEW_S_DIS if r["step"] >= at else cal.ecms.s_dis
        assert r["strategy.s_dis"] == pytest.approx(soc_factor(cal, r["in.soc"]) * s, rel=1e-4)


def test_run_equals_offline_until_the_change_and_differs_after(session: dict[str, Any]) -> None:
    at = _run(session)["xcp"]["calibration_changes"][0]["step"]
    bus = pd.read_csv(session["bus"] / "timeseries.csv")
    off = pd.read_csv(session["offline"] / "timeseries.csv")
    cols = ["engine_on", "mode", "engine_speed_rpm", "engine_torque_nm", "soc", "fuel_g"]
    pd.testing.assert_frame_equal(bus.loc[: at - 1, cols], off.loc[: at - 1, cols])
    assert (bus.loc[at:, "engine_torque_nm"] != off.loc[at:, "engine_torque_nm"]).any()


def test_scripted_changes_give_the_python_nodes_run(monkeypatch: pytest.MonkeyPatch,
                                                    tmp_path: Path) -> None:
    """--xcp-set in lock-step: the runner downloads before the given steps; the C node and
    slave record the same changes at the same steps and drive the same run to the bit as
    the Python node and slave."""
    monkeypatch.setenv(ccore.LIB_ENV, str(built_core().path))
    runs = {}
    for core in ("c", "python"):
        out = tmp_path / core
        assert main(["cycle", "ftp75", "--strategy", "ecms", "--duration-s", "90",
                     "--no-balance", "--quiet", "--bus", "loopback", "--xcp", "--core", core,
                     "--xcp-set", "300:ecms.soc_ref=0.58", "--xcp-set", "600:ecms.s_dis=1.1",
                     "--out", str(out)]) == 0
        runs[core] = (json.loads((out / "ftp75_ecms" / "run.json").read_text()),
                      pd.read_csv(out / "ftp75_ecms" / "timeseries.csv"))
    (c_run, c_ts), (py_run, py_ts) = runs["c"], runs["python"]
    assert c_run["controller_core"] == "c"
    changes = c_run["xcp"]["calibration_changes"]
    assert [(x["step"], x["characteristic"], x["new"]) for x in changes] == [
        (300, "ecms.soc_ref", 0.58), (600, "ecms.s_dis", 1.1)]
    assert changes == py_run["xcp"]["calibration_changes"]
    cols = ["engine_on", "mode", "engine_speed_rpm", "engine_torque_nm", "soc", "fuel_g"]
    pd.testing.assert_frame_equal(c_ts[cols], py_ts[cols])
