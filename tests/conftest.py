"""Fixtures for the whole suite."""

from __future__ import annotations

import importlib.util
import os
import socket
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import pytest

from controller.hubsecret import HUB_SECRET_ENV


@pytest.fixture(autouse=True)
def private_runtime_dir(tmp_path_factory: pytest.TempPathFactory,
                        monkeypatch: pytest.MonkeyPatch) -> Path:
    """Each test's own $XDG_RUNTIME_DIR: the loopback:PORT hub secrets that runners write
    (and controllers read) stay out of the user's real one, and tests cannot see each other's."""
    runtime = tmp_path_factory.mktemp("xdg-runtime")
    os.chmod(runtime, 0o700)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(runtime))
    monkeypatch.delenv(HUB_SECRET_ENV, raising=False)
    return runtime


@pytest.fixture(scope="session")
def free_port() -> Callable[[], int]:
    """A function giving a TCP port on 127.0.0.1 that was free a moment ago."""
    def pick() -> int:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            return int(s.getsockname()[1])
    return pick


@pytest.fixture(scope="session")
def xcp_example() -> ModuleType:
    """examples/xcp_session.py loaded as a module: the XCP recipe of the docs, as tests run it."""
    path = Path(__file__).resolve().parents[1] / "examples" / "xcp_session.py"
    spec = importlib.util.spec_from_file_location("xcp_session", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
