"""The C E2E Profile 2 (CRC, Data IDs, receiver) equals dbc/e2e.py and the autosar-e2e library."""

from __future__ import annotations

import ctypes

import numpy as np
import pytest

from controller import ccore
from dbc.codec import Codec
from dbc.e2e import E2EReceiver, E2EStatus, compute_crc, data_id_list

STATUS = [E2EStatus.OK, E2EStatus.OK_SOME_LOST, E2EStatus.INITIAL, E2EStatus.REPEATED,
          E2EStatus.WRONG_SEQUENCE, E2EStatus.WRONG_CRC]


class CReceiver(ctypes.Structure):
    _fields_ = [("last_counter", ctypes.c_int16), ("lost_data", ctypes.c_uint8),
                ("resyncing", ctypes.c_uint8)]


@pytest.fixture(scope="module")
def lib(c_core: ccore.CCore) -> ctypes.CDLL:
    lib = ctypes.CDLL(str(c_core.path))
    lib.ahs2_crc8h2f.restype = ctypes.c_uint8
    lib.ahs2_crc8h2f.argtypes = [ctypes.c_char_p, ctypes.c_uint32]
    lib.ahs2_e2e_data_id.restype = ctypes.c_uint8
    lib.ahs2_e2e_data_id.argtypes = [ctypes.c_uint16, ctypes.c_uint8]
    lib.ahs2_e2e_crc.restype = ctypes.c_uint8
    lib.ahs2_e2e_crc.argtypes = [ctypes.c_char_p, ctypes.c_uint16]
    lib.ahs2_e2e_crc_ok.restype = ctypes.c_bool
    lib.ahs2_e2e_crc_ok.argtypes = [ctypes.c_char_p, ctypes.c_uint16]
    lib.ahs2_e2e_check.restype = ctypes.c_int
    lib.ahs2_e2e_check.argtypes = [ctypes.POINTER(CReceiver), ctypes.c_uint8, ctypes.c_bool]
    lib.ahs2_e2e_receiver_resync.argtypes = [ctypes.POINTER(CReceiver)]
    return lib


def test_crc8h2f_check_value(lib: ctypes.CDLL) -> None:
    assert lib.ahs2_crc8h2f(b"123456789", 9) == 0xDF


def test_data_id_lists_equal_for_every_message(lib: ctypes.CDLL) -> None:
    codec = Codec()
    for name in codec.message_names:
        fid = codec.frame_id(name)
        assert bytes(lib.ahs2_e2e_data_id(fid, c) for c in range(16)) == data_id_list(fid), name


def test_frame_crc_equals_library_on_random_frames(lib: ctypes.CDLL) -> None:
    rng = np.random.default_rng(2)
    codec = Codec()
    ids = [codec.frame_id(n) for n in codec.message_names]
    for _ in range(2000):
        fid = int(rng.choice(ids))
        data = bytes(rng.integers(0, 256, 8, dtype=np.uint8))
        want = compute_crc(data, data_id_list(fid))
        assert lib.ahs2_e2e_crc(data, fid) == want
        good = bytes([want]) + data[1:]
        assert lib.ahs2_e2e_crc_ok(good, fid)
        assert not lib.ahs2_e2e_crc_ok(bytes([want ^ 0x01]) + data[1:], fid)


def test_worked_example_of_docs_can_md(lib: ctypes.CDLL) -> None:
    frame = bytes.fromhex("e705d204c9094803")
    assert lib.ahs2_e2e_crc(frame, 0x100) == 0xE7


def test_receiver_sequence_verdicts_equal(lib: ctypes.CDLL) -> None:
    rng = np.random.default_rng(3)
    py = E2EReceiver()
    c = CReceiver(-1, 0, 0)
    counter = 0
    for _ in range(3000):
        if rng.random() < 0.03:  # a timeout: the tracker resyncs the receiver
            py.resync()
            lib.ahs2_e2e_receiver_resync(ctypes.byref(c))
        counter = (counter + int(rng.choice([0, 1, 1, 1, 2, 3, 4, 9]))) % 16
        crc_good = bool(rng.random() > 0.05)
        want = py.check(counter, crc_good)
        got = STATUS[lib.ahs2_e2e_check(ctypes.byref(c), counter, crc_good)]
        assert got == want
        assert c.lost_data == py.lost_data
