"""The node with its XCP endpoint: commands between steps, changes at step boundaries, DAQ last."""

from __future__ import annotations

import struct

import can
import pytest

from controller.calibration import Calibration
from controller.node import ControllerNode
from controller.xcp.endpoint import XcpEndpoint
from dbc import dbc_hash
from dbc.codec import Codec

CMD, RES = 0x6F0, 0x6F1


def step(node: ControllerNode, codec: Codec, k: int) -> list[can.Message]:
    """One step's plant frames (demand last), as in tests/controller/test_node.py."""
    c = k % 16
    frames = [
        codec.encode("PLANT_BATTERY", {"Soc": 0.5, "BattVoltage": 300.0, "BattCurrent": 0.0},
                     counter=c),
        codec.encode("PLANT_POWERTRAIN", {"EngineOn": 1, "ModeActual": 1, "TraceMiss": 0,
                                          "EngSpeed": 2000.0, "VehSpeed": 12.0,
                                          "EngTorque": 80.0}, counter=c),
        codec.encode("PLANT_MG", {"GearActual": 0, "Mg1Speed": 1000.0, "Mg2Speed": 3000.0,
                                  "FrictionBrakeTorque": 0.0}, counter=c),
        codec.encode("PLANT_DEMAND", {"Step": k, "OutTorqueReq": 400.0, "OutSpeed": 60.0},
                     counter=c),
    ]
    return [out for f in frames for out in node.on_message(f, k * 0.1)]


@pytest.fixture(scope="module")
def cal() -> Calibration:
    return Calibration.load_default()


def xcp(node: ControllerNode, *b: int) -> bytes:
    (res,) = node.on_message(can.Message(arbitration_id=CMD, data=bytes(b),
                                         is_extended_id=False), 0.0)
    assert res.arbitration_id == RES and res.data[0] == 0xFF, bytes(res.data).hex(" ")
    return bytes(res.data)


def addr(node: ControllerNode, name: str) -> int:
    assert node.xcp is not None
    items = node.xcp.slave.page.items + node.xcp.slave.meas.items
    return next(it.address for it in items if it.name == name)


def node_with_daq(cal: Calibration, codec: Codec) -> ControllerNode:
    node = ControllerNode(cal, "ecms", codec, dbc_hash=dbc_hash(),
                          xcp=XcpEndpoint(cal, CMD, RES))
    xcp(node, 0xFF, 0)
    xcp(node, 0xD5, 0, 1, 0)
    xcp(node, 0xD4, 0, 0, 0, 1)
    xcp(node, 0xD3, 0, 0, 0, 0, 2)
    xcp(node, 0xE2, 0, 0, 0, 0, 0)
    xcp(node, 0xE1, 0xFF, 4, 0, *struct.pack("<I", addr(node, "step")))
    xcp(node, 0xE1, 0xFF, 1, 0, *struct.pack("<I", addr(node, "chosen.engine_on")))
    xcp(node, 0xE0, 0, 0, 0, 0, 0, 1, 0)
    xcp(node, 0xDE, 1, 0, 0)  # start list 0
    return node


def test_download_takes_effect_at_the_next_step_and_is_recorded(cal: Calibration) -> None:
    codec = Codec()
    node = node_with_daq(cal, codec)
    for k in range(3):
        assert len(step(node, codec, k)) == 2  # command + diag only: DAQ waits for the poll
        (dto,) = node.poll_xcp()
        assert dto.arbitration_id == RES and struct.unpack_from("<I", dto.data, 1)[0] == k
    assert node.poll_xcp() == []  # once per step
    a = addr(node, "ecms.soc_ref")
    xcp(node, 0xF6, 0, 0, 0, *struct.pack("<I", a))
    v = struct.pack("<d", 0.59)
    xcp(node, 0xF0, 6, *v[:6])
    xcp(node, 0xF0, 2, *v[6:])
    assert node.calibration.ecms.soc_ref == cal.ecms.soc_ref  # not between steps
    step(node, codec, 3)
    assert node.calibration.ecms.soc_ref == 0.59
    assert node.report()["xcp"]["calibration_changes"] == [
        {"step": 3, "characteristic": "ecms.soc_ref", "old": cal.ecms.soc_ref, "new": 0.59}]


def test_a_node_without_xcp_ignores_xcp_frames(cal: Calibration) -> None:
    codec = Codec()
    node = ControllerNode(cal, "ecms", codec, dbc_hash=dbc_hash())
    assert node.on_message(can.Message(arbitration_id=CMD, data=bytes([0xFF, 0] + [0] * 6),
                                       is_extended_id=False), 0.0) == []
    assert node.poll_xcp() == [] and "xcp" not in node.report()


def test_measurements_hold_the_steps_internals(cal: Calibration) -> None:
    codec = Codec()
    node = node_with_daq(cal, codec)
    step(node, codec, 0)
    node.poll_xcp()
    assert node.xcp is not None
    m = node.xcp.slave.meas
    assert m.read("step") == 0 and m.read("in.soc") == pytest.approx(0.5)
    assert m.read("strategy.s_dis") > 0  # ECMS ran: its factor is measured
    assert m.read("chosen.engine_on") == 1  # 400 Nm at SOC 0.5: the engine runs
    assert m.read("strategy.candidates_evaluated") >= m.read("strategy.candidates_feasible") > 0
    assert m.read("strategy.cost_gps") > 0
