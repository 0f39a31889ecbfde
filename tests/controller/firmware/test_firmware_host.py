"""``python -m controller --core c --xcp``: the firmware's node and XCP slave on a python-can
bus (controller/firmware/host.py)."""

from __future__ import annotations

from pathlib import Path

import can
import pytest
from firmware_build import built_core

from controller import ccore
from controller.__main__ import main
from controller.calibration import Calibration
from controller.firmware.host import FirmwareNode
from controller.xcp.memory import CalibrationPage
from dbc import dbc_hash
from dbc.codec import Codec


@pytest.fixture()
def lib(monkeypatch: pytest.MonkeyPatch) -> ccore.CCore:
    core = built_core()
    monkeypatch.setenv(ccore.LIB_ENV, str(core.path))
    return core


def test_a_calibration_the_firmware_was_not_built_for_is_refused(
        lib: ccore.CCore, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = (Path(ccore.__file__).parent / "data" / "calibration.toml").read_text()
    other = tmp_path / "other.toml"
    lines = [ln for ln in text.replace("s_dis = 0.905", "s_dis = 0.95", 1).splitlines()
             if not ln.startswith("content_hash")]  # an edited file drops its stamp
    other.write_text("\n".join(lines) + "\n")
    assert main(["--strategy", "ecms", "--core", "c", "--xcp", "--calibration", str(other),
                 "--bus", "virtual:x"]) == 2
    assert "was built for calibration" in capsys.readouterr().err


def test_the_node_answers_xcp_between_steps_with_the_c_slave(lib: ccore.CCore) -> None:
    cal = Calibration.load_default()
    node = FirmwareNode(cal, "ecms", dbc_hash(None), 0.01, 0.1, ident="AHS2 host test")
    assert node.hello().arbitration_id == 0x81
    assert Codec().decode(node.hello()).signals["HelloXcp"] == 1  # the slave is announced
    connect = can.Message(arbitration_id=0x6F0, is_extended_id=False,
                          data=bytes([0xFF, 0, 0, 0, 0, 0, 0, 0]))
    (res,) = node.on_message(connect, 0.0)
    assert res.arbitration_id == 0x6F1
    assert bytes(res.data) == bytes.fromhex("ff05800808000101")  # CAL/PAG + DAQ, 8/8
    voc = next(it for it in CalibrationPage(cal).items if it.name == "tables.batt_voc")
    up = can.Message(arbitration_id=0x6F0, is_extended_id=False,
                     data=bytes([0xF4, 4, 0, 0]) + voc.address.to_bytes(4, "little"))
    (res,) = node.on_message(up, 0.0)
    raw = cal.tables.batt_voc.raw
    assert bytes(res.data)[1:5] == b"".join(v.to_bytes(2, "little") for v in raw[:2])
    assert node.poll_xcp() == []  # no step ran: no step event
    assert node.xcp_report()["commands"] == 2


def test_a_node_without_its_slave_announces_no_xcp(lib: ccore.CCore) -> None:
    codec = Codec()
    node = FirmwareNode(Calibration.load_default(), "rb", dbc_hash(None), 0.01, 0.1,
                        ident="AHS2 host test")
    node._lib.ahs2_node_attach_xcp(node._node, None)  # as ahs2_ecu without --xcp
    got = codec.decode(node.hello()).signals
    assert got["HelloXcp"] == 0 and got["HelloStrategyId"] == 1


def _state_steps(n_steps: int) -> list[list[can.Message]]:
    """Four state frames a step from the plant's node on a short FTP-75 start (a few frames
    broken on purpose: a CRC error, a lost step), as the fast offline path sends them."""
    from plant.config import PlantConfig
    from plant.cycles import load_cycle
    from plant.model import Plant
    from plant.node import PlantNode

    codec = Codec()
    plant = Plant(PlantConfig.default(), load_cycle("ftp75", dt_s=0.1).truncated(n_steps * 0.1))
    pnode = PlantNode(codec)
    steps = []
    for k in range(n_steps):
        frames = pnode.state_frames(plant.demand(), plant.measured())
        if k == 20:
            frames[0].data[3] ^= 0x10  # bad CRC on PLANT_BATTERY
        if k != 30:  # step 30 never reaches the node
            steps.append(frames)
        plant.step(plant.safe_command())
    return steps


def test_a_batch_of_frames_gets_the_answers_and_counts_of_one_frame_at_a_time(
        lib: ccore.CCore) -> None:
    cal = Calibration.load_default()
    one, batch = (FirmwareNode(cal, "rb", dbc_hash(None), 0.01, 0.1, ident="t", xcp=False,
                               clock_ns=lambda: 0) for _ in range(2))
    steps = _state_steps(120)
    for k, frames in enumerate(steps):
        want = [a for f in frames for a in one.on_message(f, k * 0.1)]
        got = batch.on_messages(frames, k * 0.1)
        assert [(a.arbitration_id, bytes(a.data), a.dlc) for a in got] == \
            [(a.arbitration_id, bytes(a.data), a.dlc) for a in want], f"step {k}"
    assert batch.report() == one.report()
    rx = one.report()["rx"]
    assert rx["PLANT_BATTERY"]["crc_errors"] == 1 and rx["PLANT_DEMAND"]["lost"] == 1
    more = [f for frames in steps[:3] for f in frames]  # 12 frames: more than one batch holds
    assert len(batch.on_messages(more, 200.0)) == len(
        [a for f in more for a in one.on_message(f, 200.0)])


def test_a_batch_with_short_flagged_and_extended_frames_answers_as_one_at_a_time(
        lib: ccore.CCore) -> None:
    """The batch packs plain 8-byte frames on a short path; every other frame (short,
    remote, extended, bytes data) must reach C as the one-frame path hands it over."""
    cal = Calibration.load_default()
    one, batch = (FirmwareNode(cal, "rb", dbc_hash(None), 0.01, 0.1, ident="t", xcp=False,
                               clock_ns=lambda: 0) for _ in range(2))
    steps = _state_steps(12)
    for k, frames in enumerate(steps):
        if k == 4:  # a truncated PLANT_MG, then its id as a remote frame
            frames[2] = can.Message(arbitration_id=frames[2].arbitration_id,
                                    is_extended_id=False, data=bytes(frames[2].data[:4]))
        if k == 6:  # PLANT_BATTERY's id, extended: not the plant's frame
            frames[0] = can.Message(arbitration_id=frames[0].arbitration_id,
                                    is_extended_id=True, data=bytes(frames[0].data))
        if k == 8:
            frames.insert(1, can.Message(arbitration_id=frames[2].arbitration_id,
                                         is_extended_id=False, is_remote_frame=True, dlc=8))
        want = [a for f in frames for a in one.on_message(f, k * 0.1)]
        got = batch.on_messages(frames, k * 0.1)
        assert [(a.arbitration_id, bytes(a.data), a.dlc) for a in got] == \
            [(a.arbitration_id, bytes(a.data), a.dlc) for a in want], f"step {k}"
        for a in got:  # what dbc.codec's encoder builds, so the logs show the same frame
            assert (a.timestamp, a.is_extended_id, a.is_remote_frame, a.is_rx, a.channel,
                    type(a.data), len(a.data)) == (0.0, False, False, True, None, bytearray,
                                                   a.dlc)
    assert batch.report() == one.report()
    rx = one.report()["rx"]
    assert rx["PLANT_MG"]["format_errors"] == 2  # the truncated and the remote one were judged
