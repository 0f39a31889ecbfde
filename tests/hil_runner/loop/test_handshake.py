"""Session start: bounded wait, one line naming the bus and what was heard, DBC hash check,
and the session nonce: only a hello echoing this start's nonce is an answer."""

from __future__ import annotations

import uuid
from collections.abc import Iterator

import can
import pytest
from stub_ecu import CODEC, StubEcu, hello

from dbc import dbc_hash
from hil_runner.errors import ControllerStartError, SecondControllerError
from hil_runner.loop.handshake import Hello, NonceSource, start_session


@pytest.fixture()
def pair() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    ch = f"hs-{uuid.uuid4().hex[:8]}"  # in-process virtual bus: nothing leaves the process
    a = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    b = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    yield a, b
    a.shutdown()
    b.shutdown()


def test_hello_echoing_the_nonce_starts_the_session(pair: tuple[can.BusABC, can.BusABC]) -> None:
    bench, ecu = pair
    stub = StubEcu(ecu)
    try:
        got, session = start_session(bench, CODEC, dbc_hash(), label="virtual", timeout_s=2.0)
    finally:
        stub.stop()
    assert stub.starts and set(stub.starts) == {session.nonce}
    assert got == Hello(2, dbc_hash() & 0xFFFFFF, 0x1234, session.nonce)
    assert session.answers == 1 <= session.starts


def test_a_start_up_hello_is_heard_not_taken(pair: tuple[can.BusABC, can.BusABC]) -> None:
    """The issue's bug: an ECU's own hello at start-up (nonce 0) answered nothing."""
    bench, ecu = pair
    ecu.send(hello(0))
    ecu.send(hello(0x33))  # an answer to some other start
    with pytest.raises(ControllerStartError) as exc:
        start_session(bench, CODEC, dbc_hash(), label="b", timeout_s=0.3,
                      nonces=_fixed(0x44))
    msg = str(exc.value)
    assert "no CTRL_HELLO answering BENCH_CONTROL start (session nonce 44)" in msg
    assert "start-up CTRL_HELLO (nonce 0) x1" in msg
    assert "CTRL_HELLO for another start (nonce 33) x1" in msg


def test_a_start_up_hello_brings_the_next_start_at_once(
    pair: tuple[can.BusABC, can.BusABC]
) -> None:
    """A controller that comes up after the first START missed it; its start-up hello makes
    the bench start it again at once. The bench's clock barely moves here (1 ms a reading,
    the run bounded at 0.2 s), so the 0.25 s repeat can never be what answers it."""
    bench, ecu = pair
    starts = 0

    def answer(nonce: int) -> list[can.Message]:
        nonlocal starts
        starts += 1
        return [hello(0)] if starts == 1 else [hello(nonce)]  # up only after the first

    ticks = iter(range(10**6))
    stub = StubEcu(ecu, answer)
    try:
        got, session = start_session(bench, CODEC, dbc_hash(), label="virtual", timeout_s=0.2,
                                     clock=lambda: next(ticks) * 0.001)
    finally:
        stub.stop()
    assert session.starts == 2 and got.nonce == session.nonce


def test_silence_is_one_line_naming_the_bus_and_what_was_heard(
    pair: tuple[can.BusABC, can.BusABC]
) -> None:
    bench, ecu = pair
    bad = hello(0)
    bad.data[0] ^= 0xFF
    ecu.send(bad)
    ecu.send(can.Message(arbitration_id=0x7AB, data=bytes(8), is_extended_id=False))
    with pytest.raises(ControllerStartError) as exc:
        start_session(bench, CODEC, dbc_hash(), label="my-bus", timeout_s=0.4)
    msg = str(exc.value)
    assert "\n" not in msg and "within 0.4 s on my-bus" in msg
    assert "CTRL_HELLO with a bad CRC x1" in msg and "unknown id 0x7AB x1" in msg


def test_nothing_heard_says_so(pair: tuple[can.BusABC, can.BusABC]) -> None:
    with pytest.raises(ControllerStartError, match="heard nothing"):
        start_session(pair[0], CODEC, dbc_hash(), label="b", timeout_s=0.2)


def test_another_dbc_is_refused(pair: tuple[can.BusABC, can.BusABC]) -> None:
    bench, ecu = pair
    stub = StubEcu(ecu, lambda n: [hello(n, strategy_id=0, dbc=dbc_hash() ^ 1)])
    try:
        with pytest.raises(ControllerStartError, match="mismatched DBCs"):
            start_session(bench, CODEC, dbc_hash(), label="b", timeout_s=2.0)
    finally:
        stub.stop()


def test_a_refusal_with_our_dbc_names_the_protocol_version(
    pair: tuple[can.BusABC, can.BusABC]
) -> None:
    bench, ecu = pair
    stub = StubEcu(ecu, lambda n: [hello(n, strategy_id=0)])
    try:
        with pytest.raises(ControllerStartError, match="refused the session.*Version 2"):
            start_session(bench, CODEC, dbc_hash(), label="b", timeout_s=2.0)
    finally:
        stub.stop()


def test_two_answers_to_one_start_are_a_second_controller(
    pair: tuple[can.BusABC, can.BusABC]
) -> None:
    bench, ecu = pair
    stub = StubEcu(ecu, lambda n: [hello(n), hello(n, strategy_id=1)])
    try:
        with pytest.raises(SecondControllerError, match="2 CTRL_HELLO answer the 1 "):
            start_session(bench, CODEC, dbc_hash(), label="b", timeout_s=2.0)
    finally:
        stub.stop()


def test_nonces_are_never_zero_nor_the_previous_one() -> None:
    src = NonceSource()
    seq = [src.next() for _ in range(2000)]
    assert all(1 <= n <= 255 for n in seq)
    assert all(a != b for a, b in zip(seq, seq[1:], strict=False))
    assert len(set(seq)) > 200  # spread over the byte, not a short cycle


def _fixed(n: int) -> NonceSource:
    class Fixed(NonceSource):
        def next(self) -> int:
            return n
    return Fixed()
