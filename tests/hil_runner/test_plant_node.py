"""The plant side's command receiver: E2E checks, step match, never applies a bad command."""

from __future__ import annotations

import can
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc.codec import Codec, DecodeError
from plant.node import CommandReceiver, PlantNode, answered_step

CODEC = Codec()
CMD_ID = CODEC.frame_id("CTRL_COMMAND")


def command(step: int, counter: int, *, on: int = 1, mode: int = 1) -> can.Message:
    return CODEC.encode("CTRL_COMMAND", {"EngineOnReq": on, "ModeReq": mode, "CmdStep": step,
                                         "EngSpeedReq": 1500.0, "EngTorqueReq": 80.0},
                        counter=counter)


def test_receiver_accepts_the_steps_command_only() -> None:
    rx = CommandReceiver(CODEC)
    assert rx.feed(command(0, 0), 0.0, 0) is not None
    assert rx.feed(command(0, 0), 0.0, 1) is None  # repeated counter
    assert rx.feed(command(5, 1), 0.1, 1) is None  # right counter, wrong step
    good = rx.feed(command(2, 2), 0.2, 2)
    assert good is not None and PlantNode.command_from(good).command.engine_speed_rpm == 1500.0
    bad = command(3, 3)
    bad.data[5] ^= 0x01
    assert rx.feed(bad, 0.3, 3) is None
    c = rx.counters()["CTRL_COMMAND"]
    assert (c["repeated"], c["wrong_step"], c["crc_errors"]) == (1, 1, 1)


def diag(step: int, counter: int) -> can.Message:
    return CODEC.encode("CTRL_DIAG", {"StrategyId": 1, "DiagStep": step, "ExecTime": 300,
                                      "OverrunCount": 0, "FaultFlags": 0}, counter=counter)


def test_previous_steps_diag_is_accepted_only_when_asked() -> None:
    rx = CommandReceiver(CODEC)
    assert rx.feed(diag(4, 4), 0.5, 5, previous_diag=True) is not None
    got = rx.feed(diag(5, 5), 0.5, 5, previous_diag=True)
    assert got is not None and answered_step(got) == 5
    assert rx.feed(diag(5, 6), 0.6, 7, previous_diag=True) is None  # two steps back
    assert rx.feed(diag(7, 7), 0.7, 8) is None  # not asked
    assert rx.counters()["CTRL_DIAG"]["wrong_step"] == 2
    assert rx.feed(command(7, 0), 0.7, 8, previous_diag=True) is None  # commands never
    assert rx.counters()["CTRL_COMMAND"]["wrong_step"] == 1


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 0x7FF), st.binary(min_size=0, max_size=8), st.integers(0, 15),
       st.booleans())
def test_random_frames_never_crash_the_receiver(fid: int, data: bytes, dlc: int,
                                                ext: bool) -> None:
    rx = CommandReceiver(CODEC)
    msg = can.Message(arbitration_id=fid, data=data, dlc=dlc, is_extended_id=ext)
    dec = rx.feed(msg, 0.0, 0)
    if dec is not None:  # only a frame that decodes cleanly as our command/diag for step 0
        CODEC.decode(msg)
        assert dec.name in ("CTRL_COMMAND", "CTRL_DIAG")


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(0, 63), min_size=1, max_size=4, unique=True))
def test_corrupted_command_is_never_applied(bits: list) -> None:
    rx = CommandReceiver(CODEC)
    rx.feed(command(0, 0), 0.0, 0)
    msg = command(1, 1, on=0, mode=2)
    data = bytearray(msg.data)
    for b in bits:
        data[b // 8] ^= 1 << (b % 8)
    bad = can.Message(arbitration_id=CMD_ID, data=bytes(data), dlc=8)
    try:
        CODEC.decode(bad)
        corrupted = False
    except DecodeError:
        corrupted = True
    dec = rx.feed(bad, 0.1, 1)
    if corrupted:
        assert dec is None
    elif dec is not None:  # a bit pattern with a valid CRC is a different, valid command
        PlantNode.command_from(dec)


def _plant_state(step: int, **measured: float) -> tuple[object, object]:
    import dataclasses

    from plant.config import PlantConfig
    from plant.cycles import load_cycle
    from plant.model import Plant

    plant = Plant(PlantConfig.default(), load_cycle("ftp75"))
    for _ in range(step):
        plant.step(Plant.safe_command())
    return plant.demand(), dataclasses.replace(plant.measured(), **measured)


@settings(max_examples=60, deadline=None)
@given(soc=st.floats(0.0, 1.0), mg1=st.floats(-12000.0, 12000.0),
       brake=st.floats(0.0, 5000.0), step=st.integers(0, 40))
def test_state_frames_are_the_codecs_bytes(soc: float, mg1: float, brake: float,
                                           step: int) -> None:
    """The plant's encoders (values in a fixed order, no mapping) give the bytes of the
    reference codec's ``encode`` of the signals by name."""
    demand, measured = _plant_state(step, soc=soc, mg1_speed_rpm=mg1,
                                    friction_brake_torque_nm=brake)
    fast = PlantNode(Codec()).state_frames(demand, measured)  # type: ignore[arg-type]
    ref = PlantNode(Codec(compiled=False)).state_frames(demand, measured)  # type: ignore[arg-type]
    assert [(f.arbitration_id, bytes(f.data)) for f in fast] == [
        (f.arbitration_id, bytes(f.data)) for f in ref]


def test_a_state_value_outside_the_dbc_is_named() -> None:
    import pytest

    from dbc.errors import EncodeRangeError

    demand, measured = _plant_state(3, soc=1.5)
    with pytest.raises(EncodeRangeError, match=r"PLANT_BATTERY\.Soc = 1\.5"):
        PlantNode(Codec()).state_frames(demand, measured)  # type: ignore[arg-type]
