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
    assert ccore.library_path() == ccore.FIRMWARE_DIR / "build" / "libahs2core.so"


def test_reason_text_matches_the_python_tags() -> None:
    assert ccore.reason_text(2, ccore.FLAG_HELD | ccore.FLAG_STEER) == "mode2+held+steer"
    assert ccore.reason_text(6, 0) == "zero_demand"


def test_controller_core_c_without_library_fails_in_one_line(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    from controller.__main__ import main

    monkeypatch.setenv(ccore.LIB_ENV, str(tmp_path / "missing.so"))
    assert main(["--strategy", "rb", "--core", "c", "--bus", "virtual:ccore-missing"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not built" in err[0] and err[0].startswith("controller: ")
