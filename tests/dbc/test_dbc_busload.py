"""Bus load against a hand calculation from include/linux/can/length.h."""

from __future__ import annotations

import pytest

from dbc import load_database
from dbc.busload import bus_load, can_bitstuffing_len, frame_bits
from dbc.errors import ConfigError


def test_standard_8_byte_frame_by_hand() -> None:
    # CAN_FRAME_HEADER_SFF_BITS 19 + 8*8 data + CAN_FRAME_CRC_FIELD_BITS 16 = 99
    # can_bitstuffing_len(99) = 99 + 98/4 = 99 + 24 = 123
    # + CAN_FRAME_FOOTER_BITS 9 + CAN_INTERMISSION_BITS 3 = 135
    assert can_bitstuffing_len(99) == 123
    # "1 1111o 0000i": the first bit, then one stuff bit per four bits
    assert [can_bitstuffing_len(n) for n in (1, 4, 5, 8, 9)] == [1, 4, 6, 9, 11]
    assert frame_bits(8) == 135
    assert frame_bits(8, bitstuffing=False) == 111
    assert frame_bits(8, intermission=False) == 132
    # brief's split (stuff SOF..CRC15 = 98 bits, delimiter unstuffed) gives the same total
    assert 98 + (98 - 1) // 4 + 1 + 1 + 1 + 7 + 3 == 135


def test_other_lengths_and_extended() -> None:
    assert frame_bits(0) == 19 + 16 + (35 - 1) // 4 + 12 == 55
    # EFF: 39 + 64 + 16 = 119 -> 119 + 29 = 148 -> + 12 = 160
    assert frame_bits(8, extended=True) == 160
    with pytest.raises(ConfigError):
        frame_bits(9)


def test_bench_message_set() -> None:
    load = bus_load(load_database())
    cyclic = [f for f in load.frames if f.period_s is not None]
    assert {f.name for f in cyclic} == {
        "PLANT_DEMAND", "PLANT_BATTERY", "PLANT_POWERTRAIN", "PLANT_MG", "CTRL_COMMAND",
        "CTRL_DIAG"}
    assert all(f.bits == 135 and f.period_s == pytest.approx(0.1) for f in cyclic)
    # 6 frames x 135 bits / 0.1 s = 8100 bit/s of 500 kbit/s
    assert load.bits_per_s == pytest.approx(8100.0)
    assert load.utilisation == pytest.approx(0.0162)
    assert load.utilisation_no_stuffing == pytest.approx(6 * 111 / 0.1 / 500e3)
    assert load.burst_bits == 810 and load.burst_s == pytest.approx(1.62e-3)


def test_period_and_bitrate_override() -> None:
    load = bus_load(load_database(), period_s=0.01, bitrate=250_000)
    assert load.utilisation == pytest.approx(6 * 135 / 0.01 / 250e3)
    with pytest.raises(ConfigError):
        bus_load(load_database(), period_s=0)
