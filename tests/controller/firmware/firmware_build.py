"""Build the C firmware core once per test session, or skip its tests with the reason.

Not a conftest.py on purpose: the controller tests import ``conftest`` by module name, and
a second conftest.py below tests/controller would shadow theirs.
"""

from __future__ import annotations

import functools
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from controller import ccore

FIRMWARE = Path(__file__).resolve().parents[3] / "controller" / "firmware"


@functools.cache
def _make(target: str) -> str | None:
    """Run ``make -C controller/firmware <target>``; the failure text, or None when built."""
    res = subprocess.run(["make", "-C", str(FIRMWARE), target, f"PYTHON={sys.executable}"],
                         capture_output=True, text=True)
    if res.returncode != 0:
        return f"make -C {FIRMWARE} {target} failed:\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"
    return None


def build_firmware(target: str) -> None:
    """Build ``target``; skip without a toolchain, fail on a build error."""
    missing = [t for t in ("gcc", "make") if shutil.which(t) is None]
    if missing:
        pytest.skip(f"{' and '.join(missing)} not found: the C firmware cannot be built here")
    error = _make(target)
    if error is not None:
        pytest.fail(error)


def built_core() -> ccore.CCore:
    build_firmware("lib")
    return ccore.load(FIRMWARE / "build" / "libahs2core.so")
