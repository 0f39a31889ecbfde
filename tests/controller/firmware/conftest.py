"""Fixtures of the firmware tests."""

from __future__ import annotations

import pytest
from firmware_build import built_core

from controller import ccore


@pytest.fixture(scope="module")
def c_core() -> ccore.CCore:
    """The C core of the shipped calibration (make lib, once per module)."""
    return built_core()
