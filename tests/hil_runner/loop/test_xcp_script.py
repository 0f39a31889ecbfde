"""``--xcp-set``: the runner's scripted DOWNLOAD, checked first, deterministic in lock-step."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import pandas as pd
import pytest

from controller.calibration import Calibration
from hil_runner.cli import main
from hil_runner.loop.xcp_script import XcpSetError, parse_xcp_set

RUN = ["cycle", "ftp75", "--strategy", "ecms", "--duration-s", "60", "--no-balance", "--quiet"]


@pytest.fixture(scope="module")
def cal() -> Calibration:
    return Calibration.load_default()


def test_parse_a_scalar_change(cal: Calibration) -> None:
    s = parse_xcp_set("300:ecms.soc_ref=0.58", cal)
    assert (s.step, s.name, s.value, s.data) == (300, "ecms.soc_ref", 0.58,
                                                 struct.pack("<d", 0.58))
    assert parse_xcp_set("5:ecms.speed_count=11", cal).data == struct.pack("<i", 11)
    assert parse_xcp_set("5:rb.band_reading=wheel", cal).data == bytes([1])


@pytest.mark.parametrize(("text", "why"), [
    ("ecms.soc_ref=0.58", "STEP:NAME=VALUE"),
    ("0:ecms.soc_ref=0.58", ">= 1"),
    ("3:ecms.soc_rf=0.58", "not a scalar characteristic"),
    ("3:tables.batt_voc=1", "not a scalar characteristic"),
    ("3:control_period_s=0.2", "read-only"),
    ("3:ecms.soc_ref=high", "takes a number"),
    ("3:ecms.soc_ref=1.5", "outside its limits"),
])
def test_bad_changes_are_one_line(cal: Calibration, text: str, why: str) -> None:
    with pytest.raises(XcpSetError, match=why):
        parse_xcp_set(text, cal)


def test_xcp_set_needs_xcp_and_is_checked_before_any_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    assert main([*RUN, "--bus", "loopback", "--xcp-set", "5:ecms.soc_ref=0.58",
                 "--out", str(out)]) == 2
    assert "--xcp-set needs --xcp" in capsys.readouterr().err
    assert main([*RUN, "--bus", "loopback", "--xcp", "--xcp-set", "5:ecms.soc_rf=1",
                 "--out", str(out)]) == 2
    assert "not a scalar characteristic" in capsys.readouterr().err
    assert main([*RUN, "--bus", "offline", "--xcp", "--out", str(out)]) == 2
    assert not out.exists()


def test_scripted_change_acts_from_its_step(tmp_path: Path) -> None:
    at = 100
    assert main([*RUN, "--bus", "loopback", "--xcp", "--xcp-set", f"{at}:ecms.s_dis=0.3",
                 "--out", str(tmp_path / "bus")]) == 0
    assert main([*RUN, "--bus", "offline", "--out", str(tmp_path / "off")]) == 0
    run = json.loads((tmp_path / "bus" / "ftp75_ecms" / "run.json").read_text())
    assert run["xcp"]["calibration_changes"] == [
        {"step": at, "characteristic": "ecms.s_dis", "old": 0.905, "new": 0.3}]
    # the runner's own record: the old value read back from the controller before the change
    assert run["xcp_script"] == run["xcp"]["calibration_changes"]
    assert run["e2e"]["ok"]
    bus = pd.read_csv(tmp_path / "bus" / "ftp75_ecms" / "timeseries.csv")
    off = pd.read_csv(tmp_path / "off" / "ftp75_ecms" / "timeseries.csv")
    cols = ["engine_on", "mode", "engine_speed_rpm", "engine_torque_nm", "soc", "fuel_g"]
    pd.testing.assert_frame_equal(bus.loc[: at - 1, cols], off.loc[: at - 1, cols])
    assert (bus.loc[at:, "engine_torque_nm"] != off.loc[at:, "engine_torque_nm"]).any()
