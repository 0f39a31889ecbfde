"""Loading the DBC: package data, strict parsing, one-line errors naming the file, hash."""

from __future__ import annotations

import subprocess
import sys
import zlib
from pathlib import Path

import pytest

import dbc
from dbc import dbc_hash, dbc_path, load_database
from dbc.errors import DbcError, DbcFileError

GOOD = dbc_path().read_text()


def test_package_data_path_and_hash() -> None:
    p = dbc_path()
    assert p.name == "ahs2_bench.dbc" and p.is_file()
    assert dbc_hash() == zlib.crc32(p.read_bytes())
    assert 0 <= dbc_hash() <= 0xFFFFFFFF


def test_load_is_cached_and_complete() -> None:
    db = load_database()
    assert load_database() is db
    assert load_database(dbc_path()) is db
    names = {m.name for m in db.messages}
    assert names == {
        "BENCH_CONTROL", "CTRL_HELLO", "PLANT_DEMAND", "PLANT_BATTERY", "PLANT_POWERTRAIN",
        "PLANT_MG", "CTRL_COMMAND", "CTRL_DIAG", "XCP_CMD", "XCP_RES",
    }


def test_hash_changes_with_one_byte(tmp_path: Path) -> None:
    p = tmp_path / "copy.dbc"
    p.write_text(GOOD.replace('VERSION "ahs2-bench 1.0"', 'VERSION "ahs2-bench 1.1"'))
    assert dbc_hash(p) != dbc_hash()
    assert dbc_hash(p) == zlib.crc32(p.read_bytes())


def test_no_io_at_import() -> None:
    code = (
        "import dbc, dbc.codec, dbc.tracker, dbc.e2e, dbc.busload\n"
        "assert dbc._load.cache_info().currsize == 0\n"
        "assert dbc._hash.cache_info().currsize == 0\n"
        "assert dbc.dbc_path.cache_info().currsize == 0\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def _expect_one_line_error(path: Path, *fragments: str) -> DbcFileError:
    with pytest.raises(DbcError) as info:
        load_database(path)
    err = info.value
    assert isinstance(err, DbcFileError)
    text = str(err)
    assert "\n" not in text
    assert str(path) in text
    for f in fragments:
        assert f in text, text
    return err


def test_syntax_error(tmp_path: Path) -> None:
    p = tmp_path / "syntax.dbc"
    p.write_text(GOOD.replace("SG_ Soc : 16|16@1+", "SG_ Soc 16|16@1+"))
    _expect_one_line_error(p, "Invalid syntax")


def test_overlapping_signals_strict(tmp_path: Path) -> None:
    p = tmp_path / "overlap.dbc"
    p.write_text(GOOD.replace("SG_ BattVoltage : 32|16@1+", "SG_ BattVoltage : 24|16@1+"))
    _expect_one_line_error(p, "overlapping")


def test_missing_file(tmp_path: Path) -> None:
    _expect_one_line_error(tmp_path / "nope.dbc", "cannot read")
    with pytest.raises(DbcFileError, match="nope.dbc"):
        dbc_hash(tmp_path / "nope.dbc")


def test_e2e_layout_enforced(tmp_path: Path) -> None:
    p = tmp_path / "counter.dbc"
    # PLANT_BATTERY's bits 12-15 are free (PLANT_MG's now carry GearActual)
    p.write_text(GOOD.replace(
        "SG_ PLANT_BATTERY_Counter : 8|4@1+", "SG_ PLANT_BATTERY_Counter : 12|4@1+"))
    _expect_one_line_error(p, "PLANT_BATTERY.PLANT_BATTERY_Counter", "8|4@1+")


def test_range_that_does_not_fit_the_field(tmp_path: Path) -> None:
    p = tmp_path / "range.dbc"
    p.write_text(GOOD.replace('(2e-05,0) [0|1] ""', '(2e-05,0) [0|2] ""'))
    _expect_one_line_error(p, "PLANT_BATTERY.Soc", "[0, 100000]", "[0, 65535]")


def test_dbc_error_is_the_package_base() -> None:
    assert issubclass(DbcFileError, DbcError)
    assert dbc.DbcError is DbcError
