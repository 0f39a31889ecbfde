"""Fuzz the controller node: random frames never crash it, bad frames are never acted on."""

from __future__ import annotations

import can
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controller.calibration import Calibration
from controller.node import ControllerNode
from dbc import dbc_hash
from dbc.codec import Codec, DecodeError

CODEC = Codec()
CAL = Calibration.load_default()
OUR_IDS = [CODEC.frame_id(n) for n in CODEC.message_names]
DEMAND_ID = CODEC.frame_id("PLANT_DEMAND")
SETTINGS = settings(max_examples=150, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


def _node_after_one_good_step() -> ControllerNode:
    from tests.controller.test_node import step

    node = ControllerNode(CAL, "ecms", CODEC, dbc_hash=dbc_hash())
    step(node, CODEC, 0)
    return node


frame_ids = st.one_of(st.sampled_from(OUR_IDS), st.integers(0, 0x7FF))
raw_frames = st.builds(
    lambda fid, data, dlc, ext: can.Message(arbitration_id=fid, data=data, dlc=dlc,
                                            is_extended_id=ext),
    frame_ids, st.binary(min_size=0, max_size=8), st.integers(0, 15), st.booleans(),
)


@SETTINGS
@given(st.lists(raw_frames, min_size=1, max_size=30))
def test_random_frames_never_crash_and_bad_demands_get_no_command(msgs: list) -> None:
    node = _node_after_one_good_step()
    for i, msg in enumerate(msgs):
        if msg.arbitration_id == CODEC.frame_id("BENCH_CONTROL") and not msg.is_extended_id:
            continue  # a valid START with another DBC hash is an intended refusal
        out = node.on_message(msg, 0.1 + i * 1e-3)
        if out:
            # an answer only ever follows a PLANT_DEMAND that decodes cleanly
            assert msg.arbitration_id == DEMAND_ID and not msg.is_extended_id
            CODEC.decode(msg)
            cmd = CODEC.decode(out[0])
            assert cmd.name == "CTRL_COMMAND"


@SETTINGS
@given(st.lists(st.integers(0, 63), min_size=1, max_size=3, unique=True),
       st.integers(1, 200))
def test_bit_flips_of_a_valid_demand_are_never_acted_on(bits: list, k: int) -> None:
    from tests.controller.test_node import frames

    node = _node_after_one_good_step()
    f = frames(CODEC, 1)
    for name in ("PLANT_BATTERY", "PLANT_POWERTRAIN", "PLANT_MG"):
        node.on_message(f[name], 0.1)
    msg = f["PLANT_DEMAND"]
    data = bytearray(msg.data)
    for b in bits:
        data[b // 8] ^= 1 << (b % 8)
    bad = can.Message(arbitration_id=msg.arbitration_id, data=bytes(data), dlc=8,
                      is_extended_id=False)
    try:
        CODEC.decode(bad)
        corrupted = False
    except DecodeError:
        corrupted = True
    out = node.on_message(bad, 0.1)
    if corrupted:
        assert out == []


@SETTINGS
@given(st.fixed_dictionaries({
    "Soc": st.floats(0, 1), "BattVoltage": st.floats(0, 650), "BattCurrent": st.floats(-320, 320),
    "EngSpeed": st.floats(0, 8000), "VehSpeed": st.floats(0, 80), "EngTorque": st.floats(-200, 400),
    "OutTorqueReq": st.floats(-3000, 3000), "OutSpeed": st.floats(-200, 1600),
    "EngineOn": st.integers(0, 1), "ModeActual": st.integers(1, 2),
}))
def test_random_in_range_values_always_give_an_in_range_command(v: dict) -> None:
    node = ControllerNode(CAL, "ecms", CODEC, dbc_hash=dbc_hash())
    out = []
    msgs = [
        CODEC.encode("PLANT_BATTERY", {k: v[k] for k in ("Soc", "BattVoltage", "BattCurrent")},
                     counter=0),
        CODEC.encode("PLANT_POWERTRAIN", {"EngineOn": v["EngineOn"], "ModeActual": v["ModeActual"],
                                          "TraceMiss": 0, "EngSpeed": v["EngSpeed"],
                                          "VehSpeed": v["VehSpeed"], "EngTorque": v["EngTorque"]},
                     counter=0),
        CODEC.encode("PLANT_MG", {
            "GearActual": 0, "Mg1Speed": 0.0, "Mg2Speed": 0.0, "FrictionBrakeTorque": 0.0},
                     counter=0),
        CODEC.encode("PLANT_DEMAND", {"Step": 0, "OutTorqueReq": v["OutTorqueReq"],
                                      "OutSpeed": v["OutSpeed"]}, counter=0),
    ]
    for m in msgs:
        out += node.on_message(m, 0.0)
    assert len(out) == 2
    cmd = CODEC.decode(out[0]).signals  # the encoder is strict: decoding proves the ranges
    assert cmd["ModeReq"] in (1, 2)
