"""Session start: bounded wait, one line naming the bus and what was heard, DBC hash check."""

from __future__ import annotations

import uuid
from collections.abc import Iterator

import can
import pytest

from dbc import dbc_hash
from dbc.codec import Codec
from hil_runner.errors import ControllerStartError
from hil_runner.loop.handshake import Hello, start_session

CODEC = Codec()


@pytest.fixture()
def pair() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    ch = f"hs-{uuid.uuid4().hex[:8]}"  # in-process virtual bus: nothing leaves the process
    a = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    b = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    yield a, b
    a.shutdown()
    b.shutdown()


def _hello(dbc: int) -> can.Message:
    return CODEC.encode("CTRL_HELLO", {"HelloStrategyId": 2, "HelloDbcHash": dbc,
                                       "HelloCalibrationHash": 0x1234})


def test_hello_with_our_dbc_starts_the_session(pair: tuple[can.BusABC, can.BusABC]) -> None:
    bench, ecu = pair
    ecu.send(_hello(dbc_hash()))
    hello = start_session(bench, CODEC, dbc_hash(), label="virtual", timeout_s=2.0)
    assert hello == Hello(2, dbc_hash(), 0x1234)
    got = ecu.recv(timeout=1.0)
    assert got is not None and CODEC.decode(got).signals["BenchCommand"] == 1


def test_silence_is_one_line_naming_the_bus_and_what_was_heard(
    pair: tuple[can.BusABC, can.BusABC]
) -> None:
    bench, ecu = pair
    bad = _hello(dbc_hash())
    bad.data[0] ^= 0xFF
    ecu.send(bad)
    ecu.send(can.Message(arbitration_id=0x7AB, data=bytes(8), is_extended_id=False))
    with pytest.raises(ControllerStartError) as exc:
        start_session(bench, CODEC, dbc_hash(), label="my-bus", timeout_s=0.4)
    msg = str(exc.value)
    assert "\n" not in msg and "no CTRL_HELLO within 0.4 s" in msg and "on my-bus" in msg
    assert "CTRL_HELLO with a bad CRC x1" in msg and "unknown id 0x7AB x1" in msg


def test_nothing_heard_says_so(pair: tuple[can.BusABC, can.BusABC]) -> None:
    with pytest.raises(ControllerStartError, match="heard nothing"):
        start_session(pair[0], CODEC, dbc_hash(), label="b", timeout_s=0.2)


def test_another_dbc_is_refused(pair: tuple[can.BusABC, can.BusABC]) -> None:
    bench, ecu = pair
    ecu.send(_hello(dbc_hash() ^ 1))
    with pytest.raises(ControllerStartError, match="mismatched DBCs"):
        start_session(bench, CODEC, dbc_hash(), label="b", timeout_s=2.0)
