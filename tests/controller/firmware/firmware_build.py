"""Build the C firmware core once per test session, or skip its tests with the reason.

Not a conftest.py on purpose: the controller tests import ``conftest`` by module name, and
a second conftest.py below tests/controller would shadow theirs.
"""

from __future__ import annotations

import ctypes
import fcntl
import functools
import hashlib
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from controller import ccore

FIRMWARE = Path(__file__).resolve().parents[3] / "controller" / "firmware"


def make(target: str, *variables: str) -> str | None:
    """Run ``make -C controller/firmware <target> VAR=...``; the failure text, or None.

    One make at a time per firmware tree: pytest-xdist workers share its build/ folder.
    """
    tag = hashlib.sha256(str(FIRMWARE).encode()).hexdigest()[:12]
    with open(Path(tempfile.gettempdir()) / f"ahs2-firmware-{tag}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        res = subprocess.run(["make", "-C", str(FIRMWARE), target, f"PYTHON={sys.executable}",
                              *variables], capture_output=True, text=True)
    if res.returncode != 0:
        return f"make -C {FIRMWARE} {target} failed:\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"
    return None


def need_toolchain() -> None:
    missing = [t for t in ("gcc", "make") if shutil.which(t) is None]
    if missing:
        pytest.skip(f"{' and '.join(missing)} not found: the C firmware cannot be built here")


@functools.cache
def _make_once(target: str) -> str | None:
    return make(target)


def build_firmware(target: str) -> None:
    """Build ``target`` (once per session); skip without a toolchain, fail on a build error."""
    need_toolchain()
    error = _make_once(target)
    if error is not None:
        pytest.fail(error)


def built_core() -> ccore.CCore:
    build_firmware("lib")
    return ccore.load(FIRMWARE / "build" / "libahs2core.so")


class CNode:
    """The firmware's portable node (ahs2_node.c) in the shared library, driven by frames.

    No clock (ExecTime 0), so its frames are reproducible and comparable byte for byte.
    """

    class Frame(ctypes.Structure):
        _fields_ = [("id", ctypes.c_uint32), ("dlc", ctypes.c_uint8), ("flags", ctypes.c_uint8),
                    ("data", ctypes.c_uint8 * 8)]

    def __init__(self, core: ccore.CCore, strategy: str, dbc_crc32: int,
                 step_clock_s: float | None = None, xcp: bool = False) -> None:
        lib = ctypes.CDLL(str(core.path))
        lib.ahs2_node_size.restype = ctypes.c_uint32
        lib.ahs2_node_init.argtypes = [ctypes.c_void_p, ctypes.c_int32, ctypes.c_uint32,
                                       ctypes.c_uint32, ctypes.c_uint64, ctypes.c_void_p,
                                       ctypes.c_void_p]
        lib.ahs2_node_on_frame.argtypes = [ctypes.c_void_p, ctypes.POINTER(self.Frame),
                                           ctypes.c_uint64, ctypes.POINTER(self.Frame),
                                           ctypes.POINTER(ctypes.c_uint32)]
        lib.ahs2_node_on_frame.restype = ctypes.c_int
        lib.ahs2_node_hello.argtypes = [ctypes.c_void_p, ctypes.POINTER(self.Frame)]
        self._lib = lib
        self._buf = ctypes.create_string_buffer(lib.ahs2_node_size())
        lib.ahs2_node_init(self._buf, ccore.STRATEGY_IDS[strategy], dbc_crc32,
                           core.calibration_crc32, 10_000_000, None, None)
        if step_clock_s is not None:
            lib.ahs2_node_set_step_clock.argtypes = [ctypes.c_void_p, ctypes.c_uint64]
            lib.ahs2_node_set_step_clock(self._buf, int(round(step_clock_s * 1e9)))
        self._out = (self.Frame * 2)()
        self._n = ctypes.c_uint32(0)
        self.event = 0
        self._xcp = None
        if xcp:  # the firmware's XCP slave (ahs2_xcp.c), its DTOs after each step's frames
            lib.ahs2_xcp_size.restype = ctypes.c_uint32
            self._xcp = ctypes.create_string_buffer(lib.ahs2_xcp_size())
            lib.ahs2_xcp_init(self._xcp, b"AHS2 C node test")
            lib.ahs2_node_attach_xcp(self._buf, self._xcp)
            lib.ahs2_node_xcp_poll.restype = ctypes.c_uint32
            lib.ahs2_node_xcp_poll.argtypes = [ctypes.c_void_p, ctypes.POINTER(self.Frame),
                                               ctypes.c_uint32]
            self._dtos = (self.Frame * 32)()

    def hello(self) -> tuple[int, bytes]:
        f = self.Frame()
        self._lib.ahs2_node_hello(self._buf, ctypes.byref(f))
        return f.id, bytes(f.data)

    def on_frame(self, frame_id: int, data: bytes, now_s: float,
                 dlc: int = 8) -> list[tuple[int, bytes]]:
        f = self.Frame(id=frame_id, dlc=dlc, flags=0)
        f.data[:] = list(data.ljust(8, b"\0")[:8])
        self.event = self._lib.ahs2_node_on_frame(self._buf, ctypes.byref(f),
                                                  int(round(now_s * 1e9)), self._out,
                                                  ctypes.byref(self._n))
        out = [(self._out[k].id, bytes(self._out[k].data)) for k in range(self._n.value)]
        if self._xcp is not None and out:
            n = self._lib.ahs2_node_xcp_poll(self._buf, self._dtos, 32)
            out += [(self._dtos[k].id, bytes(self._dtos[k].data)) for k in range(n)]
        return out
