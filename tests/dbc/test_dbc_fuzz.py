"""Garbage in: only DecodeError out, never a value outside the DBC range."""

from __future__ import annotations

import can
from e2e.crc import calculate_crc8_h2f
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc import load_database
from dbc.codec import Codec, Decoded, DecodeError
from dbc.e2e import data_id_list
from dbc.tracker import RxMonitor

CODEC = Codec(load_database())
IDS = [CODEC.frame_id(n) for n in CODEC.message_names]


def assert_in_range(d: Decoded) -> None:
    specs = {s.name: s for s in CODEC.signals(d.name)}
    assert set(d.signals) == set(specs)
    assert 0 <= d.counter <= 15
    for k, v in d.signals.items():
        assert specs[k].minimum <= v <= specs[k].maximum, (d.name, k, v)


frame_ids = st.one_of(st.sampled_from(IDS), st.integers(0, 0x7FF), st.integers(0, 0x1FFFFFFF))


@st.composite
def garbage(draw: st.DrawFn) -> can.Message:
    data = draw(st.binary(min_size=0, max_size=64))
    return can.Message(
        arbitration_id=draw(frame_ids),
        is_extended_id=draw(st.booleans()),
        data=data,
        dlc=draw(st.one_of(st.just(len(data)), st.integers(0, 64))),
        is_remote_frame=draw(st.booleans()) and draw(st.booleans()),
        is_fd=draw(st.booleans()) and draw(st.booleans()),
        check=False,
    )


@st.composite
def good_crc(draw: st.DrawFn) -> can.Message:
    """Random payloads that pass the CRC: they reach the range checks."""
    fid = draw(st.sampled_from(IDS))
    data = bytearray(draw(st.binary(min_size=8, max_size=8)))
    data[0] = calculate_crc8_h2f(bytes(data[1:]) + bytes([data_id_list(fid)[data[1] & 0x0F]]))
    return can.Message(arbitration_id=fid, data=data, is_extended_id=False)


frames = st.one_of(garbage(), good_crc())


@settings(max_examples=1500, deadline=None)
@given(frames)
def test_decode_raises_only_decode_error(msg: can.Message) -> None:
    try:
        d = CODEC.decode(msg)
    except DecodeError as exc:
        assert "\n" not in str(exc)
        return
    assert_in_range(d)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(frames, st.floats(0, 10)), max_size=40))
def test_rx_monitor_never_raises(stream: list[tuple[can.Message, float]]) -> None:
    mon = RxMonitor(CODEC, CODEC.message_names)
    for msg, t in sorted(stream, key=lambda x: x[1]):
        d = mon.feed(msg, t)
        if d is not None:
            assert_in_range(d)
        mon.can_valid(t)
    total = sum(c.get("received", 0) for n, c in mon.counters().items() if n != "_bus")
    bus = mon.counters()["_bus"]
    assert total + bus["unknown"] + bus["ignored"] == len(stream)


@settings(max_examples=500, deadline=None)
@given(st.data())
def test_encode_any_in_range_value_round_trips(data: st.DataObject) -> None:
    name = data.draw(st.sampled_from(CODEC.message_names))
    sig = {
        s.name: data.draw(st.floats(s.minimum, s.maximum, allow_nan=False))
        for s in CODEC.signals(name)
    }
    d = CODEC.decode(CODEC.encode(name, sig))
    assert_in_range(d)
    for s in CODEC.signals(name):
        assert abs(d.signals[s.name] - sig[s.name]) <= abs(s.scale) / 2 * (1 + 1e-9), s.name
