"""Freshness: counters, drops, timeouts, recovery, hooks (time passed in)."""

from __future__ import annotations

import random

import can
import pytest

from dbc import load_database
from dbc.codec import Codec, Decoded
from dbc.e2e import E2EStatus
from dbc.errors import ConfigError, DecodeError, UnknownMessageError
from dbc.tracker import MessageTracker, RxMonitor

PLANT = ("PLANT_BATTERY", "PLANT_POWERTRAIN", "PLANT_MG", "PLANT_DEMAND")


def tx() -> Codec:
    return Codec(load_database())


def battery(c: Codec, counter: int | None = None, soc: float = 0.5) -> can.Message:
    return c.encode("PLANT_BATTERY", {"Soc": soc, "BattVoltage": 300.0, "BattCurrent": -5.0},
                    counter=counter)


def step_frames(c: Codec, step: int) -> list[can.Message]:
    k = step % 16
    return [
        battery(c, k),
        c.encode("PLANT_POWERTRAIN", {"EngineOn": 1, "ModeActual": 1, "TraceMiss": 0,
                                      "EngSpeed": 1200.0, "VehSpeed": 10.0, "EngTorque": 50.0},
                 counter=k),
        c.encode("PLANT_MG", {
            "GearActual": 0, "Mg1Speed": 1.0, "Mg2Speed": 2.0, "FrictionBrakeTorque": 0},
                 counter=k),
        c.encode("PLANT_DEMAND", {"Step": step, "OutTorqueReq": 100.0, "OutSpeed": 30.0},
                 counter=k),
    ]


def test_default_timeout_is_three_cycles() -> None:
    mon = RxMonitor(tx(), PLANT)
    assert all(tr.timeout_s == pytest.approx(0.3) for tr in mon.trackers.values())
    assert mon.trackers["PLANT_DEMAND"].cycle_time_s == pytest.approx(0.1)


def test_valid_stream_and_latest_values() -> None:
    c, mon = tx(), RxMonitor(tx(), PLANT)
    assert not mon.can_valid(0.0)  # nothing received yet
    assert mon.faults(0.0)[0] == "PLANT_BATTERY (0x110): no valid frame received yet"
    for step in range(20):
        for f in step_frames(c, step):
            assert mon.feed(f, step * 0.1) is not None
        assert mon.can_valid(step * 0.1)
    assert mon.values("PLANT_DEMAND")["Step"] == 19
    d = mon.latest("PLANT_BATTERY")
    assert d is not None and d.e2e_status is E2EStatus.OK
    cnt = mon.counters()
    assert cnt["PLANT_DEMAND"]["ok"] == 20 and cnt["PLANT_DEMAND"]["initial"] == 1
    assert cnt["PLANT_DEMAND"]["lost"] == 0 and cnt["_bus"] == {"unknown": 0, "ignored": 0}


def test_first_frame_is_initial() -> None:
    mon = RxMonitor(tx(), ["PLANT_BATTERY"])
    d = mon.feed(battery(tx(), 9), 0.0)
    assert d is not None and d.e2e_status is E2EStatus.INITIAL


def test_corrupted_frame_dropped_and_counted() -> None:
    c, mon = tx(), RxMonitor(tx(), ["PLANT_BATTERY"])
    assert mon.feed(battery(c, 0), 0.0) is not None
    for bit in range(64):
        good = battery(c, 1)
        data = bytearray(good.data)
        data[bit // 8] ^= 1 << (bit % 8)
        bad = can.Message(arbitration_id=good.arbitration_id, data=data, is_extended_id=False)
        assert mon.feed(bad, 0.05) is None
    cnt = mon.counters()["PLANT_BATTERY"]
    assert cnt["crc_errors"] == 64 and cnt["ok"] == 1
    assert mon.trackers["PLANT_BATTERY"].last_status is E2EStatus.WRONG_CRC
    assert mon.values("PLANT_BATTERY")["Soc"] == pytest.approx(0.5)
    d = mon.feed(battery(c, 1, soc=0.6), 0.1)  # the real next frame is still in sequence
    assert d is not None and d.e2e_status is E2EStatus.OK


def test_repeated_counter_counted_and_dropped() -> None:
    c, mon = tx(), RxMonitor(tx(), ["PLANT_BATTERY"])
    assert mon.feed(battery(c, 4, soc=0.4), 0.0) is not None
    assert mon.feed(battery(c, 4, soc=0.9), 0.1) is None
    assert mon.counters()["PLANT_BATTERY"]["repeated"] == 1
    assert mon.values("PLANT_BATTERY")["Soc"] == pytest.approx(0.4)  # not the repeated one


def test_repeated_frames_do_not_keep_a_stream_fresh() -> None:
    c, mon = tx(), RxMonitor(tx(), ["PLANT_BATTERY"])
    mon.feed(battery(c, 4), 0.0)
    for i in range(1, 10):
        mon.feed(battery(c, 4), i * 0.1)  # a sender stuck on one counter
    assert not mon.can_valid(0.9)
    assert mon.counters()["PLANT_BATTERY"]["repeated"] == 9


def test_skipped_counter_counted_as_lost() -> None:
    c, mon = tx(), RxMonitor(tx(), ["PLANT_BATTERY"])
    mon.feed(battery(c, 0), 0.0)
    d = mon.feed(battery(c, 3), 0.3)  # 1 and 2 lost
    assert d is not None and d.e2e_status is E2EStatus.OK_SOME_LOST
    mon.feed(battery(c, 5), 0.5)  # 4 lost
    cnt = mon.counters()["PLANT_BATTERY"]
    assert cnt["lost"] == 3 and cnt["some_lost"] == 2 and cnt["ok"] == 3


def test_wrong_sequence_dropped_then_resync() -> None:
    c, mon = tx(), RxMonitor(tx(), ["PLANT_BATTERY"])
    mon.feed(battery(c, 0), 0.0)
    assert mon.feed(battery(c, 8), 0.1) is None
    assert mon.counters()["PLANT_BATTERY"]["wrong_sequence"] == 1
    d = mon.feed(battery(c, 9), 0.2)
    assert d is not None and d.e2e_status is E2EStatus.OK


def test_counter_wrap_is_in_sequence() -> None:
    c, mon = tx(), RxMonitor(tx(), ["PLANT_BATTERY"])
    statuses = []
    for i in range(40):
        d = mon.feed(battery(c), i * 0.1)  # the codec's own counter, wrapping 15 -> 0
        assert d is not None
        statuses.append(d.e2e_status)
    assert statuses == [E2EStatus.INITIAL] + [E2EStatus.OK] * 39


def test_timeout_after_three_cycles_and_recovery() -> None:
    c = tx()
    events: list[tuple[str, str, float]] = []
    mon = RxMonitor(tx(), PLANT,
                    on_timeout=lambda n, t: events.append(("timeout", n, t)),
                    on_recover=lambda n, t: events.append(("recover", n, t)))
    for step in range(5):
        for f in step_frames(c, step):
            mon.feed(f, step * 0.1)
    last = 0.4
    assert mon.can_valid(last + 0.3)  # exactly three cycles of silence: still fresh
    assert not mon.can_valid(last + 0.31)
    assert mon.stale(last + 0.31) == list(PLANT)
    assert mon.faults(last + 0.31)[0].startswith(
        "PLANT_BATTERY (0x110): no valid frame for 0.310 s > timeout 0.300 s")
    assert not mon.can_valid(last + 0.5)  # counted once, not per call
    assert all(mon.counters()[n]["timeouts"] == 1 for n in PLANT)
    assert [e[0] for e in events] == ["timeout"] * 4
    # the stream comes back with an arbitrary counter: INITIAL, accepted, fresh again
    for f in step_frames(c, 11):
        d = mon.feed(f, 1.2)
        assert d is not None and d.e2e_status is E2EStatus.INITIAL
    assert mon.can_valid(1.2)
    assert [e[0] for e in events] == ["timeout"] * 4 + ["recover"] * 4


def test_silence_ended_by_a_frame_still_counts_a_timeout() -> None:
    c, fired = tx(), []
    mon = RxMonitor(tx(), ["PLANT_BATTERY"], on_timeout=lambda n, t: fired.append(t))
    mon.feed(battery(c, 0), 0.0)
    mon.feed(battery(c, 1), 2.0)  # nobody asked can_valid in between
    assert mon.counters()["PLANT_BATTERY"]["timeouts"] == 1
    assert fired == [2.0]
    assert mon.can_valid(2.0)


def test_one_stale_message_invalidates_all() -> None:
    c, mon = tx(), RxMonitor(tx(), PLANT)
    for step in range(10):
        for f in step_frames(c, step):
            if f.arbitration_id != c.frame_id("PLANT_MG") or step < 3:
                mon.feed(f, step * 0.1)
    assert not mon.can_valid(0.9)
    assert mon.stale(0.9) == ["PLANT_MG"]


def test_custom_timeouts_and_event_messages() -> None:
    c = tx()
    mon = RxMonitor(tx(), ["PLANT_BATTERY", "BENCH_CONTROL"], timeout_s={"PLANT_BATTERY": 1.0})
    assert mon.trackers["BENCH_CONTROL"].timeout_s is None
    mon.feed(battery(c, 0), 0.0)
    assert mon.can_valid(0.99)  # event message never gates, never times out
    assert not mon.can_valid(1.01)
    with pytest.raises(ConfigError, match="PLANT_MG"):
        RxMonitor(tx(), ["PLANT_BATTERY"], timeout_s={"PLANT_MG": 1.0})
    with pytest.raises(UnknownMessageError):
        RxMonitor(tx(), ["PLANT_BATERY"])
    with pytest.raises(ConfigError):
        MessageTracker("X", 1, 0.1, timeout_s=0.0)


def test_ignored_unknown_and_malformed_frames_counted() -> None:
    c, mon = tx(), RxMonitor(tx(), ["PLANT_BATTERY"])
    good = battery(c, 0)
    assert mon.feed(c.encode("PLANT_MG", {
            "GearActual": 0, "Mg1Speed": 0, "Mg2Speed": 0,
                                          "FrictionBrakeTorque": 0}), 0.0) is None
    assert mon.feed(can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False),
                    0.0) is None
    assert mon.feed(can.Message(arbitration_id=good.arbitration_id, data=good.data,
                                is_extended_id=True), 0.0) is None
    assert mon.feed(can.Message(arbitration_id=good.arbitration_id, data=good.data[:4],
                                is_extended_id=False), 0.0) is None
    cnt = mon.counters()
    assert cnt["_bus"] == {"unknown": 2, "ignored": 1}
    assert cnt["PLANT_BATTERY"]["format_errors"] == 1 and cnt["PLANT_BATTERY"]["received"] == 1


def test_range_error_counted_and_dropped() -> None:
    from e2e.crc import calculate_crc8_h2f

    from dbc.e2e import data_id_list

    mon = RxMonitor(tx(), ["PLANT_BATTERY"])
    data = bytearray(8)
    data[1] = 0x02
    data[2] = data[3] = 0xFF  # Soc 1.31
    data[0] = calculate_crc8_h2f(bytes(data[1:]) + bytes([data_id_list(0x110)[2]]))
    assert mon.feed(can.Message(arbitration_id=0x110, data=data, is_extended_id=False),
                    0.0) is None
    assert mon.counters()["PLANT_BATTERY"]["range_errors"] == 1
    assert mon.latest("PLANT_BATTERY") is None


def test_stuck_counter_stays_stale_after_timeout() -> None:
    c, mon = tx(), RxMonitor(tx(), ["PLANT_BATTERY"])
    mon.feed(battery(c, 4), 0.0)
    assert mon.feed(battery(c, 4), 1.0) is None  # after the timeout, same counter: REPEATED
    assert not mon.can_valid(1.0)
    d = mon.feed(battery(c, 9), 1.1)  # any new counter recovers
    assert d is not None and d.e2e_status is E2EStatus.INITIAL and mon.can_valid(1.1)


def test_xcp_frames_are_counted_apart_from_foreign_ones() -> None:
    c, mon = tx(), RxMonitor(tx(), ["PLANT_BATTERY"])
    xcp_id = c.db.get_message_by_name("XCP_RES").frame_id
    assert xcp_id in c.transport_ids and c.name_of(xcp_id) is None  # the codec leaves it
    for _ in range(3):
        assert mon.feed(can.Message(arbitration_id=xcp_id, data=bytes([0xFF] + [0] * 7),
                                    is_extended_id=False), 0.0) is None
    assert mon.counters()["_bus"] == {"unknown": 0, "ignored": 0, "xcp": 3}


class _LongWay(Decoded):
    """A Decoded the in-sequence shortcut does not take (it wants the exact class)."""

    __slots__ = ()


def _long_way(d: Decoded | DecodeError) -> Decoded | DecodeError:
    if isinstance(d, DecodeError):
        return d
    return _LongWay(d.name, d.frame_id, d.signals, d.counter, d.e2e_status, d.timestamp)


def _state(rx: RxMonitor) -> list[object]:
    out: list[object] = [rx.counters(), dict(rx._valid), rx.long_judged > 0]
    for tr in rx.trackers.values():
        r = tr.receiver
        latest = None if tr.latest is None else (tr.latest.name, tr.latest.counter,
                                                 tr.latest.signals, tr.latest.e2e_status)
        out += [tr.last_rx_s, tr.last_status, tr.stale_latched, latest,
                r.last_counter, r.lost_data, r.resyncing]
    return out


def _random_frames(c: Codec, rng: random.Random) -> list[tuple[float, can.Message]]:
    """A step's frames mostly in sequence; sometimes repeated, skipped, jumped, corrupted,
    cut short, late (a timeout) or early (time going back)."""
    out, k, t = [], 0, 0.0
    for _ in range(400):
        u = rng.random()
        k += 0 if u < 0.05 else (rng.randrange(2, 9) if u < 0.12 else 1)
        t += 0.1 if rng.random() < 0.9 else rng.choice([0.0, -0.05, 0.5, 2.0])
        for msg in step_frames(c, k):
            v = rng.random()
            if v < 0.03:
                msg.data[3] ^= 0x10  # bad CRC
            elif v < 0.04:
                msg = can.Message(arbitration_id=msg.arbitration_id, data=msg.data[:6],
                                  is_extended_id=False)
            if rng.random() < 0.98:
                out.append((t, msg))
    return out


def test_in_sequence_shortcut_accounts_as_the_long_way() -> None:
    c, rng = tx(), random.Random(22)
    hooks: dict[str, list[tuple[str, str, float]]] = {"fast": [], "long": [], "feed": []}

    def monitor(key: str) -> RxMonitor:
        log = hooks[key]
        return RxMonitor(c, PLANT, timeout_s=0.35,
                         on_timeout=lambda n, t: log.append(("timeout", n, t)),
                         on_recover=lambda n, t: log.append(("recover", n, t)))

    fast, long, feed = monitor("fast"), monitor("long"), monitor("feed")
    frames = _random_frames(c, rng)
    for t, msg in frames:
        try:
            d: Decoded | DecodeError = c.decode(msg)
        except DecodeError as exc:
            d = exc
        got = [rx_out(fast.feed_checked(msg, t, d)), rx_out(feed.feed(msg, t)),
               rx_out(long.feed_checked(msg, t, _long_way(d)))]
        assert got[0] == got[1] == got[2], (t, msg)
        assert _state(fast) == _state(long) == _state(feed)
    assert hooks["fast"] == hooks["long"] == hooks["feed"] != []
    assert long.long_judged == len(frames) > fast.long_judged  # the shortcut did run
    bad = long.counters()["PLANT_MG"]
    assert bad["crc_errors"] and bad["repeated"] and bad["wrong_sequence"] and bad["lost"]
    assert bad["timeouts"] and bad["format_errors"]


def rx_out(d: Decoded | None) -> object:
    return None if d is None else (d.name, d.counter, d.signals, d.e2e_status, d.timestamp)


def test_shortcut_leaves_a_resync_to_the_long_way() -> None:
    """After a timeout the next new counter is INITIAL, even when the clock went back so
    far that the message looks fresh and valid again (the shortcut would call it OK)."""
    c = tx()
    rx = RxMonitor(c, ["PLANT_BATTERY"], timeout_s=0.35)
    assert rx.feed(battery(c, 1), 0.0) is not None
    assert rx.can_valid(1.0) is False  # the timeout resyncs the receiver
    assert rx.feed(battery(c, 1), 1.0) is None  # a repeat keeps it resyncing
    assert rx.can_valid(0.1) is True  # time went back: fresh and valid again
    d = rx.feed(battery(c, 2), 0.2)
    assert d is not None and d.e2e_status is E2EStatus.INITIAL
    assert rx.counters()["PLANT_BATTERY"]["initial"] == 2
