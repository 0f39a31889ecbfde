"""Codec: round trips, strict encode, E2E fields, decode errors, speed."""

from __future__ import annotations

import math

import can
import pytest
from e2e.crc import calculate_crc8_h2f

from dbc import load_database
from dbc.codec import Codec, Decoded, DecodeError
from dbc.e2e import E2EStatus, data_id_list
from dbc.errors import (
    DlcError,
    E2ECrcError,
    EncodeError,
    EncodeRangeError,
    EncodeSignalError,
    FrameFormatError,
    SignalRangeError,
    UnknownFrameError,
    UnknownMessageError,
)

CODEC = Codec(load_database())
DB = load_database()
NAMES = CODEC.message_names


def values_at(name: str, where: str) -> dict[str, float]:
    out: dict[str, float] = {}
    for s in CODEC.signals(name):
        if where == "min":
            out[s.name] = s.minimum
        elif where == "max":
            out[s.name] = s.maximum
        else:  # zero, or the nearest in-range value
            out[s.name] = min(max(0, s.minimum), s.maximum)
    return out


@pytest.mark.parametrize("where", ["min", "max", "zero"])
@pytest.mark.parametrize("name", NAMES)
def test_round_trip_every_message(name: str, where: str) -> None:
    sig = values_at(name, where)
    msg = CODEC.encode(name, sig, counter=5)
    assert msg.arbitration_id == DB.get_message_by_name(name).frame_id
    assert msg.is_extended_id is False and msg.dlc == 8 and len(msg.data) == 8
    d = CODEC.decode(msg)
    assert isinstance(d, Decoded)
    assert d.name == name and d.frame_id == msg.arbitration_id
    assert d.counter == 5 and d.e2e_status is E2EStatus.OK and d.e2e is E2EStatus.OK
    assert set(d.signals) == set(sig)  # payload only: no counter, no CRC
    for k, v in sig.items():
        assert d.signals[k] == pytest.approx(v, abs=1e-9), k
    # cantools, reading the same bytes, agrees (our bit packing is not a private dialect)
    ref = DB.get_message_by_name(name).decode(bytes(msg.data), decode_choices=False)
    assert isinstance(ref, dict)
    assert ref[f"{name}_Counter"] == 5
    for k, v in d.signals.items():
        assert ref[k] == pytest.approx(v, abs=1e-9), k


def test_quantisation_is_nearest_raw() -> None:
    sig = {"Soc": 0.123456, "BattVoltage": 401.234, "BattCurrent": -12.345}
    d = CODEC.decode(CODEC.encode("PLANT_BATTERY", sig))
    assert d.signals["Soc"] == pytest.approx(0.12346, abs=1e-12)
    assert d.signals["BattVoltage"] == pytest.approx(401.23, abs=1e-9)
    assert d.signals["BattCurrent"] == pytest.approx(-12.34, abs=0.0051)


def test_integer_signals_decode_as_int() -> None:
    d = CODEC.decode(CODEC.encode("CTRL_DIAG", {
        "StrategyId": 2, "DiagStep": 65535, "ExecTime": 1234, "OverrunCount": 255,
        "FaultFlags": 0b1011}))
    assert d.signals == {"StrategyId": 2, "DiagStep": 65535, "ExecTime": 1234,
                         "OverrunCount": 255, "FaultFlags": 11}
    assert all(type(v) is int for v in d.signals.values())


def test_full_32_bit_hash_round_trips() -> None:
    d = CODEC.decode(CODEC.encode("BENCH_CONTROL", {
        "BenchCommand": 1, "BenchDbcHash": 0xFFFFFFFF, "BenchProtocolVersion": 2,
        "BenchSessionNonce": 0xFF}))
    assert d.signals["BenchDbcHash"] == 0xFFFFFFFF


def test_out_of_range_encode_names_signal_and_limits() -> None:
    sig = {"Soc": 1.2, "BattVoltage": 400.0, "BattCurrent": 0.0}
    with pytest.raises(EncodeRangeError) as info:
        CODEC.encode("PLANT_BATTERY", sig)
    text = str(info.value)
    assert text == "PLANT_BATTERY.Soc = 1.2 is outside the DBC range [0, 1]"
    assert isinstance(info.value, ValueError)
    err = info.value
    assert (err.message, err.signal, err.value) == ("PLANT_BATTERY", "Soc", 1.2)
    assert (info.value.minimum, info.value.maximum) == (0, 1)


def test_out_of_range_encode_unit_and_negative() -> None:
    sig = {"GearActual": 0, "Mg1Speed": -15000.5, "Mg2Speed": 0.0, "FrictionBrakeTorque": 0}
    with pytest.raises(EncodeRangeError,
                       match=r"^PLANT_MG\.Mg1Speed = -15000\.5 rpm is outside the DBC range "
                             r"\[-15000, 15000\] rpm$"):
        CODEC.encode("PLANT_MG", sig)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_values_refused(bad: float) -> None:
    with pytest.raises(EncodeRangeError, match="OutSpeed"):
        CODEC.encode("PLANT_DEMAND", {"Step": 0, "OutTorqueReq": 0.0, "OutSpeed": bad})


def test_non_number_refused() -> None:
    with pytest.raises(EncodeError, match=r"PLANT_DEMAND\.Step = 'x' is not a number"):
        CODEC.encode("PLANT_DEMAND", {"Step": "x", "OutTorqueReq": 0.0,  # type: ignore[dict-item]
                                      "OutSpeed": 0.0})


def test_signal_set_must_match() -> None:
    with pytest.raises(EncodeSignalError, match="missing OutSpeed; unknown OutSped"):
        CODEC.encode("PLANT_DEMAND", {"Step": 0, "OutTorqueReq": 0.0, "OutSped": 0.0})
    with pytest.raises(EncodeSignalError, match="unknown PLANT_DEMAND_Counter"):
        CODEC.encode("PLANT_DEMAND", {"Step": 0, "OutTorqueReq": 0.0, "OutSpeed": 0.0,
                                      "PLANT_DEMAND_Counter": 3})
    with pytest.raises(UnknownMessageError, match="'NOPE'"):
        CODEC.encode("NOPE", {})


def test_saturate_is_explicit_clamp() -> None:
    sig = CODEC.saturate("PLANT_BATTERY", {"Soc": 1.3, "BattVoltage": -1, "BattCurrent": 5.0})
    assert sig == {"Soc": 1, "BattVoltage": 0, "BattCurrent": 5.0}
    CODEC.encode("PLANT_BATTERY", sig)


def _mg(c: Codec, counter: int | None = None) -> can.Message:
    return c.encode("PLANT_MG", {"GearActual": 0, "Mg1Speed": 100.0, "Mg2Speed": -50.5,
                                 "FrictionBrakeTorque": 10}, counter=counter)


def test_counter_auto_increments_and_wraps_15_to_0() -> None:
    c = Codec(load_database())
    got = [CODEC.decode(_mg(c)).counter for _ in range(18)]
    assert got == [*range(16), 0, 1]
    # low nibble of byte 1 is the counter; other messages have their own counter
    assert _mg(c).data[1] & 0x0F == 2
    assert c.decode(c.encode("PLANT_DEMAND", {"Step": 1, "OutTorqueReq": 0, "OutSpeed": 0})
                    ).counter == 0


def test_explicit_counter_mod_16_and_resync() -> None:
    c = Codec(load_database())
    assert c.decode(_mg(c, counter=15)).counter == 15
    assert c.decode(_mg(c)).counter == 0  # auto continues after the explicit one: 15 -> 0
    assert c.decode(_mg(c, counter=31)).counter == 15
    assert c.decode(_mg(c, counter=16)).counter == 0
    assert c.decode(_mg(c, counter=-1)).counter == 15


def test_crc_is_profile2_over_bytes_1_to_7_and_data_id() -> None:
    for counter in range(16):
        msg = _mg(CODEC, counter=counter)
        data = bytes(msg.data)
        ids = data_id_list(msg.arbitration_id)
        assert data[0] == calculate_crc8_h2f(data[1:] + bytes([ids[counter]]))
        assert data[1] & 0x0F == counter


def test_high_nibble_of_byte_1_carries_payload() -> None:
    msg = CODEC.encode("PLANT_POWERTRAIN", {"EngineOn": 1, "ModeActual": 2, "TraceMiss": 1,
                                             "EngSpeed": 0, "VehSpeed": 0, "EngTorque": 0},
                       counter=9)
    assert msg.data[1] == 0x09 | (1 << 4) | (2 << 5) | (1 << 7)


@pytest.mark.parametrize("bit", range(64))
def test_any_single_bit_flip_is_wrong_crc(bit: int) -> None:
    msg = _mg(CODEC, counter=7)
    data = bytearray(msg.data)
    data[bit // 8] ^= 1 << (bit % 8)
    bad = can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=False)
    with pytest.raises(E2ECrcError) as info:
        CODEC.decode(bad)
    assert "PLANT_MG (0x130): E2E CRC mismatch" in str(info.value)


def test_masquerade_other_id_is_wrong_crc() -> None:
    msg = _mg(CODEC, counter=3)
    other = can.Message(arbitration_id=CODEC.frame_id("PLANT_DEMAND"), data=msg.data,
                        is_extended_id=False)
    with pytest.raises(E2ECrcError):
        CODEC.decode(other)


def test_unknown_and_extended_ids() -> None:
    data = bytes(8)
    with pytest.raises(UnknownFrameError, match="standard id 0x7FF is not in the DBC"):
        CODEC.decode(can.Message(arbitration_id=0x7FF, data=data, is_extended_id=False))
    with pytest.raises(UnknownFrameError, match="extended id 0x130"):
        CODEC.decode(can.Message(arbitration_id=0x130, data=_mg(CODEC).data, is_extended_id=True))


def test_wrong_dlc() -> None:
    msg = _mg(CODEC)
    short = can.Message(arbitration_id=0x130, data=msg.data[:7], is_extended_id=False)
    with pytest.raises(DlcError, match=r"PLANT_MG \(0x130\): wrong length: dlc 7, 7 data bytes"):
        CODEC.decode(short)
    lying = can.Message(arbitration_id=0x130, data=msg.data, dlc=6, is_extended_id=False,
                        check=False)
    with pytest.raises(DlcError):
        CODEC.decode(lying)
    empty = can.Message(arbitration_id=0x130, is_extended_id=False)
    with pytest.raises(DlcError):
        CODEC.decode(empty)


def test_remote_and_fd_frames() -> None:
    rtr = can.Message(arbitration_id=0x130, is_remote_frame=True, dlc=8, is_extended_id=False)
    with pytest.raises(FrameFormatError, match="remote frame"):
        CODEC.decode(rtr)
    fd = can.Message(arbitration_id=0x130, data=_mg(CODEC).data, is_fd=True,
                     is_extended_id=False)
    with pytest.raises(FrameFormatError, match="FD frame"):
        CODEC.decode(fd)


def _with_good_crc(frame_id: int, data: bytearray) -> can.Message:
    ids = data_id_list(frame_id)
    data[0] = calculate_crc8_h2f(bytes(data[1:]) + bytes([ids[data[1] & 0x0F]]))
    return can.Message(arbitration_id=frame_id, data=data, is_extended_id=False)


def test_out_of_range_raw_with_good_crc_is_an_error() -> None:
    # ModeActual raw 3 (range [1|2]) in an otherwise valid PLANT_POWERTRAIN
    data = bytearray(8)
    data[1] = 0x01 | (3 << 5)
    with pytest.raises(SignalRangeError,
                       match=r"PLANT_POWERTRAIN \(0x120\)\.ModeActual: raw 3 = 3 is outside"):
        CODEC.decode(_with_good_crc(0x120, data))
    # Soc raw 0xFFFF = 1.3107 > 1
    data = bytearray(8)
    data[2] = data[3] = 0xFF
    with pytest.raises(SignalRangeError, match="Soc"):
        CODEC.decode(_with_good_crc(0x110, data))


def test_decode_errors_are_decode_error() -> None:
    for cls in (UnknownFrameError, DlcError, FrameFormatError, E2ECrcError, SignalRangeError):
        assert issubclass(cls, DecodeError)


def test_timestamp_passed_through() -> None:
    msg = _mg(CODEC)
    msg.timestamp = 12.5
    assert CODEC.decode(msg).timestamp == 12.5
