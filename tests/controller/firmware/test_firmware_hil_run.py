"""``hil-run ... --core c``: offline runs (and their balance iterations) on the C core."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from controller import ccore
from hil_runner.cli import main


def summary_of(out: Path) -> dict[str, object]:
    runs = json.loads((out / "summary.json").read_text())["runs"]
    assert len(runs) == 1
    return dict(runs[0])


@pytest.mark.parametrize("strategy", ["ecms", "aecms", "ecms-free"])
def test_offline_run_on_the_c_core_gives_the_python_figures(
        c_core: ccore.CCore, monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
        strategy: str) -> None:
    monkeypatch.setenv(ccore.LIB_ENV, str(c_core.path))
    runs = {}
    for core in ("python", "c"):
        out = tmp_path / core
        assert main(["cycle", "hwfet", "--strategy", strategy, "--bus", "offline", "--quiet",
                     "--no-balance", "--duration-s", "150", "--core", core,
                     "--out", str(out)]) == 0
        runs[core] = summary_of(out)
    py, c = runs["python"], runs["c"]
    assert c["controller_core"] == "c" and py["controller_core"] == "python"
    for key in ("mpg", "fuel_kg", "soc_start", "soc_end", "nec_j"):
        assert c[key] == py[key], key
