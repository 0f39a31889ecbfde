"""The XCP slave's protocol bytes, its calibration page and the step-boundary commit."""

from __future__ import annotations

import struct
import zlib

import pytest

from controller.calibration import Calibration
from controller.xcp.memory import CAL_BASE, MEAS_BASE, CalibrationPage
from controller.xcp.slave import XcpSlave


@pytest.fixture(scope="module")
def cal() -> Calibration:
    return Calibration.load_default()


def cmd(s: XcpSlave, *b: int) -> bytes:
    res = s.on_command(bytes(b))
    assert res is not None and len(res) == 8
    return res


def ok(s: XcpSlave, *b: int) -> bytes:
    res = cmd(s, *b)
    assert res[0] == 0xFF, f"command {b[0]:02x} answered {res.hex(' ')}"
    return res


def set_mta(s: XcpSlave, addr: int, ext: int = 0) -> None:
    ok(s, 0xF6, 0, 0, ext, *struct.pack("<I", addr))


def upload(s: XcpSlave, addr: int, n: int, ext: int = 0) -> bytes:
    set_mta(s, addr, ext)
    out = b""
    while len(out) < n:
        k = min(7, n - len(out))
        out += ok(s, 0xF5, k)[1:1 + k]
    return out


def download(s: XcpSlave, addr: int, data: bytes) -> None:
    set_mta(s, addr)
    for k in range(0, len(data), 6):
        part = data[k:k + 6]
        ok(s, 0xF0, len(part), *part)


def item(s: XcpSlave, name: str):  # noqa: ANN201 - the memory map's Item
    return next(it for it in s.page.items if it.name == name)


def test_silent_until_connect_then_connect_response(cal: Calibration) -> None:
    s = XcpSlave(cal)
    assert s.on_command(bytes([0xFD])) is None  # GET_STATUS before CONNECT: no answer
    res = ok(s, 0xFF, 0)
    # CAL/PAG + DAQ; optional comm mode info, Intel, byte granularity; MAX_CTO 8, MAX_DTO 8
    assert res[1:7] == bytes([0x05, 0x80, 8, 8, 0, 1])
    assert ok(s, 0xFD)[1] == 0  # no DAQ running
    assert cmd(s, 0xFC) == bytes([0xFE, 0x00]) + bytes(6)  # SYNCH: ERR_CMD_SYNCH
    assert cmd(s, 0xC0)[:2] == bytes([0xFE, 0x20])  # unknown command
    ok(s, 0xFE)
    assert s.on_command(bytes([0xFD])) is None


def test_get_id_points_the_mta_at_the_text(cal: Calibration) -> None:
    s = XcpSlave(cal, ident="AHS2 test node")
    ok(s, 0xFF, 0)
    res = ok(s, 0xFA, 0)
    (n,) = struct.unpack_from("<I", res, 4)
    assert n == len("AHS2 test node")
    text = b"".join(ok(s, 0xF5, min(7, n - k))[1:1 + min(7, n - k)] for k in range(0, n, 7))
    assert text == b"AHS2 test node"


def test_upload_of_a_table_is_the_calibration_file(cal: Calibration) -> None:
    s = XcpSlave(cal)
    ok(s, 0xFF, 0)
    it = item(s, "tables.batt_voc")
    raw = struct.unpack(f"<{it.count}H", upload(s, it.address, it.size))
    assert raw == cal.tables.batt_voc.raw
    it = item(s, "ecms.soc_ref")
    res = ok(s, 0xF4, 8 - 1, 0, 0, *struct.pack("<I", it.address))  # SHORT_UPLOAD 7 bytes
    assert res[1:8] == struct.pack("<d", cal.ecms.soc_ref)[:7]


def test_build_checksum_is_crc32_of_the_bytes(cal: Calibration) -> None:
    s = XcpSlave(cal)
    ok(s, 0xFF, 0)
    page = CalibrationPage(cal).encode(cal)
    set_mta(s, CAL_BASE)
    res = ok(s, 0xF3, 0, 0, 0, *struct.pack("<I", 100))
    assert res[1] == 0x09
    assert struct.unpack_from("<I", res, 4)[0] == zlib.crc32(bytes(page[:100]))


def test_download_takes_effect_at_the_commit_only_when_complete(cal: Calibration) -> None:
    s = XcpSlave(cal)
    ok(s, 0xFF, 0)
    it = item(s, "ecms.soc_ref")
    new = struct.pack("<d", 0.59)
    set_mta(s, it.address)
    ok(s, 0xF0, 6, *new[:6])
    assert s.commit(7) is cal  # half a float on the page: the old calibration runs
    ok(s, 0xF0, 2, *new[6:])
    got = s.commit(8)
    assert got.ecms.soc_ref == 0.59 and got.ecms.s_dis == cal.ecms.s_dis
    assert s.changes == [{"step": 8, "characteristic": "ecms.soc_ref",
                          "old": cal.ecms.soc_ref, "new": 0.59}]
    assert s.commit(9) is got
    # the reference page still holds the shipped value
    assert struct.unpack("<d", upload(s, it.address, 8, ext=1))[0] == cal.ecms.soc_ref


def test_table_cell_change_is_recorded_in_physical_units(cal: Calibration) -> None:
    s = XcpSlave(cal)
    ok(s, 0xFF, 0)
    it = item(s, "tables.batt_voc")
    raw3 = cal.tables.batt_voc.raw[3]
    download(s, it.address + 3 * 2, struct.pack("<H", raw3 + 10))
    got = s.commit(1)
    assert got.tables.batt_voc.raw[3] == raw3 + 10
    (ch,) = s.changes
    assert ch["characteristic"] == "tables.batt_voc[3]"
    assert ch["new"] - ch["old"] == pytest.approx(10 * it.scale)


def test_a_value_the_calibration_refuses_is_rejected_and_undone(cal: Calibration) -> None:
    s = XcpSlave(cal)
    ok(s, 0xFF, 0)
    it = item(s, "limits.soc_min")
    download(s, it.address, struct.pack("<d", 0.9))  # above soc_max
    assert s.commit(3) is cal
    assert s.changes[0]["rejected"] and s.changes[0]["new"] == 0.9
    assert struct.unpack("<d", upload(s, it.address, 8))[0] == cal.limits.soc_min


def test_write_protection(cal: Calibration) -> None:
    s = XcpSlave(cal)
    ok(s, 0xFF, 0)
    set_mta(s, item(s, "control_period_s").address)
    assert cmd(s, 0xF0, 2, 1, 2)[:2] == bytes([0xFE, 0x23])
    set_mta(s, CAL_BASE, ext=1)
    assert cmd(s, 0xF0, 2, 1, 2)[:2] == bytes([0xFE, 0x23])
    set_mta(s, MEAS_BASE)
    assert cmd(s, 0xF0, 2, 1, 2)[:2] == bytes([0xFE, 0x23])
    set_mta(s, 0x0900_0000)
    assert cmd(s, 0xF5, 4)[:2] == bytes([0xFE, 0x24])


def test_dynamic_daq_on_the_step_event(cal: Calibration) -> None:
    s = XcpSlave(cal)
    ok(s, 0xFF, 0)
    info = ok(s, 0xDA)
    assert info[1] & 0x01 and struct.unpack_from("<H", info, 4)[0] == 1  # dynamic, 1 event
    ok(s, 0xD6)
    ok(s, 0xD5, 0, 1, 0)                # ALLOC_DAQ 1
    ok(s, 0xD4, 0, 0, 0, 1)             # ALLOC_ODT list 0: 1 ODT
    ok(s, 0xD3, 0, 0, 0, 0, 2)          # ALLOC_ODT_ENTRY list 0 ODT 0: 2 entries
    ok(s, 0xE2, 0, 0, 0, 0, 0)          # SET_DAQ_PTR
    step_addr = s.meas.items[0].address
    soc_addr = next(i.address for i in s.meas.items if i.name == "in.soc")
    ok(s, 0xE1, 0xFF, 4, 0, *struct.pack("<I", step_addr))
    # 4 + 4 bytes do not fit the 7 of one CAN ODT: ERR_DAQ_CONFIG
    assert cmd(s, 0xE1, 0xFF, 4, 0, *struct.pack("<I", soc_addr))[:2] == bytes([0xFE, 0x2A])
    ok(s, 0xE2, 0, 0, 0, 0, 1)
    ok(s, 0xE1, 0xFF, 3, 0, *struct.pack("<I", soc_addr + 1))  # top 3 bytes of the f32
    ok(s, 0xE0, 0, 0, 0, 0, 0, 1, 0)   # SET_DAQ_LIST_MODE list 0, event 0, prescaler 1
    assert ok(s, 0xDE, 2, 0, 0)[1] == 0  # select; first PID 0
    assert s.sample({"step": 1}) == []  # not started yet
    ok(s, 0xDD, 1)                      # START_STOP_SYNCH start selected
    assert ok(s, 0xFD)[1] & 0x40
    (dto,) = s.sample({"step": 42, "in.soc": 0.5})
    assert dto[0] == 0 and struct.unpack_from("<I", dto, 1)[0] == 42
    assert dto[5:8] == struct.pack("<f", 0.5)[1:]
    ok(s, 0xDD, 0)
    assert s.sample({"step": 43}) == []


def test_the_page_follows_the_calibrations_fields(cal: Calibration) -> None:
    """Every section field is on the page (a new field joins it without code here), and
    the page round-trips the calibration exactly."""
    import dataclasses

    page = CalibrationPage(cal)
    names = {it.name for it in page.items}
    for sec in ("powertrain", "limits", "switch", "mode", "rb", "ecms", "aecms"):
        for f in dataclasses.fields(getattr(cal, sec)):
            assert f"{sec}.{f.name}" in names
    assert {f"tables.{n}" for n, _ in cal.tables.items()} <= names
    assert page.decode(page.encode(cal), cal).hash == cal.hash
