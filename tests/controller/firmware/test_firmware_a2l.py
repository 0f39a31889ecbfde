"""The firmware build's A2L (``make a2l``): addresses read from the ELF, parsed with pya2ldb."""

from __future__ import annotations

import dataclasses
import struct
from pathlib import Path

import pya2l
import pytest
from firmware_build import FIRMWARE, build_firmware
from pya2l import model

from controller.calibration import Calibration
from controller.firmware import a2l
from controller.xcp.memory import CalibrationPage, MeasurementArea

ELF = FIRMWARE / "build" / "ahs2_ecu"


@pytest.fixture(scope="module")
def parsed():  # noqa: ANN201 - a pya2l session
    build_firmware("a2l")
    session = pya2l.import_a2l(str(FIRMWARE / "build" / "ahs2_ecu.a2l"), in_memory=True,
                               progress_bar=False, loglevel="ERROR")
    yield session
    session.close()


def test_every_calibration_item_is_at_the_address_the_slave_serves(parsed) -> None:  # noqa: ANN001
    cal = Calibration.load_default()
    chars = {c.name: c for c in parsed.query(model.Characteristic).all()}
    page = CalibrationPage(cal)
    assert set(chars) == {it.name for it in page.items}
    for it in page.items:
        assert chars[it.name].address == it.address, it.name
    meas = {m.name for m in parsed.query(model.Measurement).all()}
    assert meas == {it.name for it in MeasurementArea().items}
    mod = parsed.query(model.Module).one()
    assert "C firmware" in mod.longIdentifier


def test_the_addresses_come_from_the_elf(tmp_path: Path) -> None:
    build_firmware("ecu")
    cal = Calibration.load_default()
    sym = a2l.symbols(ELF)
    items_at, _ = sym["ahs2_xcp_items"]
    # move the characteristic ecms.s_dis in the ELF's item table: the A2L follows the binary
    k = [it.name for it in CalibrationPage(cal).items].index("ecms.s_dis")
    data = bytearray(ELF.read_bytes())
    row = a2l.read_at(ELF, items_at + k * a2l.ITEM_SIZE, a2l.ITEM_SIZE)
    at = data.find(row)  # the row's place in the file (its name pointer makes it unique)
    assert at >= 0 and data.find(row, at + 1) < 0
    struct.pack_into("<I", data, at + a2l.ITEM_OFFSET_AT, 0x123)
    moved = tmp_path / "ahs2_ecu"
    moved.write_bytes(data)
    text = a2l.firmware_a2l(moved, cal, 0x6F0, 0x6F1)
    assert "/begin CHARACTERISTIC ecms.s_dis \"calibration ecms.s_dis\" VALUE 0x00010123" in text


def test_an_elf_built_for_another_calibration_is_refused(tmp_path: Path) -> None:
    build_firmware("ecu")
    cal = Calibration.load_default()
    other = CalibrationPage(cal)  # same shape, another value: the reference page differs
    changed = dataclasses.replace(cal, ecms=dataclasses.replace(cal.ecms, s_dis=1.25))
    assert other.encode(changed) != other.encode(cal)
    with pytest.raises(a2l.A2lBuildError, match="reference page is not calibration"):
        a2l.firmware_a2l(ELF, changed, 0x6F0, 0x6F1)
    assert a2l.main(["--elf", str(tmp_path / "nothing"), "--out", str(tmp_path / "o.a2l")]) == 2
