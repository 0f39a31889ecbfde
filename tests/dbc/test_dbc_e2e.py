"""E2E Profile 2: Data ID rule, CRC, receiver classification."""

from __future__ import annotations

import pytest
from e2e.crc import calculate_crc8_h2f

from dbc import load_database
from dbc.e2e import (
    E2EReceiver,
    E2EStatus,
    compute_crc,
    crc_ok,
    data_id_list,
    protect,
)
from dbc.errors import ConfigError

IDS = sorted(m.frame_id for m in load_database().messages)


def test_crc8h2f_is_the_autosar_one() -> None:
    assert calculate_crc8_h2f(b"123456789") == 0xDF  # AUTOSAR CRC8H2F check value


def test_data_id_rule() -> None:
    for fid in IDS:
        ids = data_id_list(fid)
        assert len(ids) == 16
        for c in range(16):
            assert ids[c] == calculate_crc8_h2f(bytes([fid >> 8, fid & 0xFF, c]))


def test_data_ids_differ_between_messages_for_every_counter() -> None:
    for c in range(16):
        column = [data_id_list(fid)[c] for fid in IDS]
        assert len(set(column)) == len(IDS), c


def test_data_id_list_known_value() -> None:
    # the table printed in docs/can.md for PLANT_DEMAND (0x100)
    assert data_id_list(0x100).hex() == "98b7c6e9240b7a55cfe091be735c2d02"


def test_data_id_rejects_extended_ids() -> None:
    with pytest.raises(ConfigError):
        data_id_list(0x800)


def test_protect_and_check() -> None:
    ids = data_id_list(0x100)
    buf = bytearray([0, 0xA5, 1, 2, 3, 4, 5, 6])
    protect(buf, ids)
    assert buf[1] == 0xA5  # counter left alone
    assert buf[0] == compute_crc(buf, ids) == calculate_crc8_h2f(bytes(buf[1:]) + bytes([ids[5]]))
    assert crc_ok(buf, ids)
    buf[7] ^= 0x80
    assert not crc_ok(buf, ids)


def feed(r: E2EReceiver, counters: list[int]) -> list[E2EStatus]:
    return [r.check(c) for c in counters]


def test_receiver_sequence_rules() -> None:
    r = E2EReceiver(max_delta_counter=3)
    S = E2EStatus
    assert feed(r, [5, 6, 6, 7]) == [S.INITIAL, S.OK, S.REPEATED, S.OK]
    assert r.check(9) is S.OK_SOME_LOST and r.lost_data == 1
    assert r.check(12) is S.OK_SOME_LOST and r.lost_data == 2
    assert r.check(0) is S.WRONG_SEQUENCE  # delta 4
    assert r.check(1) is S.OK  # resynchronised on the wrong-sequence frame
    assert r.check(None) is S.NO_NEW_DATA
    assert r.check(2, crc_good=False) is S.WRONG_CRC
    assert r.check(2) is S.OK  # a bad CRC does not move the state


def test_receiver_wraps_15_to_0() -> None:
    r = E2EReceiver()
    assert feed(r, [14, 15, 0, 1]) == [E2EStatus.INITIAL, E2EStatus.OK, E2EStatus.OK,
                                       E2EStatus.OK]
    assert r.check(15) is E2EStatus.WRONG_SEQUENCE  # 1 -> 15 is a jump of 14


def test_receiver_reset_and_max_delta_one() -> None:
    r = E2EReceiver(max_delta_counter=1)
    assert feed(r, [0, 2]) == [E2EStatus.INITIAL, E2EStatus.WRONG_SEQUENCE]
    r.reset()
    assert r.check(9) is E2EStatus.INITIAL
    with pytest.raises(ConfigError):
        E2EReceiver(max_delta_counter=16)


def test_check_data_full_profile() -> None:
    ids = data_id_list(0x200)
    r = E2EReceiver()
    buf = bytearray([0, 0x03, 0, 0, 0, 0, 0, 0])
    protect(buf, ids)
    assert r.check_data(bytes(buf), ids) is E2EStatus.INITIAL
    assert r.check_data(bytes(buf), ids) is E2EStatus.REPEATED
    buf[1] = 0x04
    assert r.check_data(bytes(buf), ids) is E2EStatus.WRONG_CRC
    protect(buf, ids)
    assert r.check_data(bytes(buf), ids) is E2EStatus.OK
    assert r.check_data(None, ids) is E2EStatus.NO_NEW_DATA


def test_usable_statuses() -> None:
    assert {s for s in E2EStatus if s.usable} == {
        E2EStatus.OK, E2EStatus.OK_SOME_LOST, E2EStatus.INITIAL}


def test_resync_accepts_any_new_counter_but_not_a_repeat() -> None:
    r = E2EReceiver()
    r.check(3)
    r.resync()
    assert r.check(3) is E2EStatus.REPEATED
    assert r.check(12) is E2EStatus.INITIAL
    assert r.check(13) is E2EStatus.OK
    fresh = E2EReceiver()
    fresh.resync()  # nothing accepted yet: plain INITIAL
    assert fresh.check(3) is E2EStatus.INITIAL
