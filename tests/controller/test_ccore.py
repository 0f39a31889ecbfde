"""controller.ccore without a built library: a clear error, nothing else needs a compiler."""

from __future__ import annotations

from pathlib import Path

import pytest

from controller import ccore


def test_missing_library_names_the_make_command(tmp_path: Path) -> None:
    with pytest.raises(ccore.CCoreError, match=r"not built: run 'make -C .*firmware lib'"):
        ccore.load(tmp_path / "libahs2core.so")


def test_unloadable_library_is_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "libahs2core.so"
    bad.write_bytes(b"not an ELF file")
    with pytest.raises(ccore.CCoreError, match="does not load"):
        ccore.load(bad)


def test_library_path_follows_the_environment(monkeypatch: pytest.MonkeyPatch,
                                              tmp_path: Path) -> None:
    monkeypatch.setenv(ccore.LIB_ENV, str(tmp_path / "x.so"))
    assert ccore.library_path() == tmp_path / "x.so"
    monkeypatch.delenv(ccore.LIB_ENV)
    monkeypatch.setenv(ccore.CACHE_ENV, str(tmp_path / "cache"))
    assert ccore.library_path() == tmp_path / "cache" / f"ccore-{ccore.source_key()}" / (
        "libahs2core.so")


def test_cache_key_follows_the_firmware_sources(monkeypatch: pytest.MonkeyPatch,
                                                tmp_path: Path) -> None:
    fw = tmp_path / "firmware"
    fw.mkdir()
    for name in ("Makefile", "gen.py"):
        (fw / name).write_text((ccore.FIRMWARE_DIR / name).read_text())
    (fw / "src").mkdir()
    (fw / "src" / "ahs2_core.c").write_text("int x;\n")
    monkeypatch.setattr(ccore, "FIRMWARE_DIR", fw)
    before = ccore.source_key()
    (fw / "src" / "ahs2_core.c").write_text("int y;\n")
    assert ccore.source_key() != before


def test_no_compiler_is_one_clear_line(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv(ccore.LIB_ENV, raising=False)
    monkeypatch.setenv(ccore.CACHE_ENV, str(tmp_path / "cache"))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    with pytest.raises(ccore.CCoreError) as err:
        ccore.load()
    text = str(err.value)
    assert "\n" not in text and "no-such-cc not found" in text and ccore.LIB_ENV in text
    assert not (tmp_path / "cache").exists() or not list((tmp_path / "cache").rglob("*.so"))


def test_reason_text_matches_the_python_tags() -> None:
    assert ccore.reason_text(2, ccore.FLAG_HELD | ccore.FLAG_STEER) == "mode2+held+steer"
    assert ccore.reason_text(6, 0) == "zero_demand"
    assert ccore.reason_text(2, ccore.FLAG_HELD | ccore.FLAG_GEAR) == "mode2+held+gear"
    assert ccore.reason_text(2, ccore.FLAG_GEAR_STEER) == "mode2+gear_steer"


def test_controller_core_c_without_library_fails_in_one_line(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    from controller.__main__ import main

    monkeypatch.setenv(ccore.LIB_ENV, str(tmp_path / "missing.so"))
    assert main(["--strategy", "rb", "--core", "c", "--bus", "virtual:ccore-missing"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not built" in err[0] and err[0].startswith("controller: ")


def test_reasons_and_strategy_ids_follow_the_c_header() -> None:
    """REASONS / STRATEGY_IDS are read by code number: they must be the header's, in order."""
    import re

    from controller.carcontroller import STRATEGY_IDS

    header = (ccore.FIRMWARE_DIR / "src" / "ahs2_core.h").read_text()
    enum = {int(v): k.lower() for k, v in re.findall(r"AHS2_REASON_(\w+) = (\d+)", header)}
    assert enum[0] == "none" and enum[13] == "cranking"
    assert tuple(enum[i] for i in range(1, len(enum))) == ccore.REASONS[1:]
    defines = {k.lower().replace("_", "-"): int(v)
               for k, v in re.findall(r"#define AHS2_STRATEGY_(\w+) \((\d+)\)", header)}
    assert defines == ccore.STRATEGY_IDS
    assert {k: v for k, v in STRATEGY_IDS.items() if k != "safe"} == ccore.STRATEGY_IDS
