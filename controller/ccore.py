"""The C firmware core (``controller/firmware``) behind the Python ``decide`` signature.

The firmware sources (``src/``, ``Makefile``, ``gen.py``) are installed with the package.
:func:`load` opens ``$AHS2_CCORE_LIB`` if set; otherwise the library built from the installed
sources, the DBC and the shipped calibration, which it builds on first use (``make lib``, needs
a C compiler and make) into a per-user cache folder keyed by the hash of those inputs: never
into site-packages (may be read-only), never stale. :meth:`CCore.decide` runs one step with
the same arguments and results as :func:`controller.strategy.decide`. The calibration is
compiled into the library, so the library refuses (``CCoreError``) a ``Calibration`` whose
hash differs from the one it was built with; nothing here needs a compiler unless the
library is asked for.
"""

from __future__ import annotations

import ctypes
import hashlib
import importlib.metadata
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from .calibration import Calibration
from .errors import ControllerError
from .interface import STEPS_SATURATED, Decision, Inputs, Memory

__all__ = ["CCore", "CCoreError", "decide", "library_path", "load"]

LIB_ENV = "AHS2_CCORE_LIB"
CACHE_ENV = "AHS2_CACHE_DIR"
LIB_NAME = "libahs2core.so"
FIRMWARE_DIR = Path(__file__).resolve().parent / "firmware"
#: every input of ``make lib`` besides the compiler: what the cache key hashes
BUILD_INPUTS = ("Makefile", "gen.py", "src/*.c", "src/*.h")
STRATEGY_IDS = {"rb": 1, "ecms": 2, "aecms": 4, "ecms-free": 6}  # = carcontroller.STRATEGY_IDS
C_STEPS_SATURATED = 1_000_000
#: enum ahs2_reason of ahs2_core.h, in its order
REASONS = ("", "soc_latch", "mode2", "mode1_low_speed", "mode1_mid_speed", "mode1_high_speed",
           "zero_demand", "ev_infeasible", "bad_inputs",
           "cost_on", "cost_stop", "cost_start", "cost_ev", "cranking", "ev_headroom")
FLAG_HELD, FLAG_STEER, FLAG_GEAR, FLAG_GEAR_STEER = 0x01, 0x02, 0x04, 0x08


def calibration_mismatch(path: Path, built_crc32: int, asked_crc32: int) -> str:
    """The one line for a C core built for another calibration than the one asked for."""
    return (f"C core {path} was built for calibration {built_crc32:08x}, asked to run "
            f"{asked_crc32:08x}: build one with 'make -C {FIRMWARE_DIR} lib BUILD=<folder> "
            f"CALIBRATION=<that file>' and set {LIB_ENV}=<folder>/{LIB_NAME}")


class CCoreError(ControllerError, RuntimeError):
    """The C core is not built, does not load, or was built for another calibration."""


class CInputs(ctypes.Structure):
    _fields_ = [("out_torque_req_nm", ctypes.c_double), ("out_speed_radps", ctypes.c_double),
                ("veh_speed_mps", ctypes.c_double), ("soc", ctypes.c_double),
                ("batt_voltage_v", ctypes.c_double), ("batt_current_a", ctypes.c_double),
                ("eng_speed_rpm", ctypes.c_double), ("mode", ctypes.c_int32),
                ("engine_on", ctypes.c_uint8), ("pad_", ctypes.c_uint8 * 3)]


class CMemory(ctypes.Structure):
    _fields_ = [("engine_speed_rpm", ctypes.c_double), ("engine_torque_nm", ctypes.c_double),
                ("soc_error_integral", ctypes.c_double),
                ("mode", ctypes.c_int32), ("engine_steps", ctypes.c_int32),
                ("mode_steps", ctypes.c_int32), ("engine_on", ctypes.c_uint8),
                ("soc_latch", ctypes.c_uint8), ("pad_", ctypes.c_uint8 * 2)]


class CDecision(ctypes.Structure):
    _fields_ = [("engine_speed_rpm", ctypes.c_double), ("engine_torque_nm", ctypes.c_double),
                ("mode", ctypes.c_int32), ("engine_on", ctypes.c_uint8),
                ("fallback", ctypes.c_uint8), ("reason", ctypes.c_uint8),
                ("reason_flags", ctypes.c_uint8)]


def _abi() -> int:
    return (ctypes.sizeof(CInputs) << 16) | (ctypes.sizeof(CMemory) << 8) | ctypes.sizeof(
        CDecision)


def cache_dir() -> Path:
    """``$AHS2_CACHE_DIR``, else ``$XDG_CACHE_HOME/ahs2-hil-bench``, else ``~/.cache/...``."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "ahs2-hil-bench"


def source_key() -> str:
    """Hash of what the library is built from: firmware sources, generator, calibration
    header exporter, shipped calibration, DBC, and the cantools that generates the codec."""
    from dbc import dbc_path

    here = Path(__file__).resolve().parent
    files = sorted({p for pattern in BUILD_INPUTS for p in FIRMWARE_DIR.glob(pattern)})
    # calibration.py: the defaults of the sections a file may omit ([ecms_free], ...) are there
    files += [here / "export_c.py", here / "calibration.py", here / "data" / "calibration.toml",
              Path(dbc_path())]
    h = hashlib.sha256()
    for f in files:
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    h.update(importlib.metadata.version("cantools").encode())
    return h.hexdigest()[:16]


def library_path() -> Path:
    """``$AHS2_CCORE_LIB`` if set, else the cached build of the installed sources."""
    env = os.environ.get(LIB_ENV)
    return Path(env) if env else cache_dir() / f"ccore-{source_key()}" / LIB_NAME


def _toolchain_missing() -> str | None:
    cc = os.environ.get("CC", "gcc")
    missing = [t for t in (cc, "make") if shutil.which(t) is None]
    if not missing:
        return None
    return (f"C core: {' and '.join(missing)} not found, so the firmware library cannot be "
            f"built: install a C compiler and make, or set {LIB_ENV} to a built {LIB_NAME}")


def build(target: Path) -> Path:
    """``make lib`` of the installed sources into a private folder, then moved to ``target``
    atomically (concurrent first uses each build, the last rename wins, all equal)."""
    problem = _toolchain_missing()
    if problem:
        raise CCoreError(problem)
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="build-", dir=target.parent) as tmp:
        cmd = ["make", "-s", "-C", str(FIRMWARE_DIR), "lib", f"BUILD={tmp}",
               f"PYTHON={sys.executable}"]
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            last = (res.stderr.strip() or res.stdout.strip() or "no output").splitlines()[-1]
            raise CCoreError(f"C core: building {target} failed ({' '.join(cmd)}): {last}")
        os.replace(Path(tmp) / LIB_NAME, target)
    return target


def reason_text(code: int, flags: int) -> str:
    text = REASONS[code] if 0 <= code < len(REASONS) else f"reason{code}"
    if flags & FLAG_HELD:
        text += "+held"
    if flags & FLAG_STEER:
        text += "+steer"
    if flags & FLAG_GEAR:
        text += "+gear"
    if flags & FLAG_GEAR_STEER:
        text += "+gear_steer"
    return text


def to_c_memory(m: Memory) -> CMemory:
    return CMemory(engine_speed_rpm=m.engine_speed_rpm, engine_torque_nm=m.engine_torque_nm,
                   mode=m.mode, engine_steps=m.engine_steps, mode_steps=m.mode_steps,
                   engine_on=int(m.engine_on), soc_latch=int(m.soc_latch),
                   soc_error_integral=m.soc_error_integral)


def from_c_memory(c: CMemory) -> Memory:
    return Memory(engine_on=bool(c.engine_on), mode=int(c.mode),
                  engine_speed_rpm=float(c.engine_speed_rpm),
                  engine_torque_nm=float(c.engine_torque_nm), engine_steps=int(c.engine_steps),
                  mode_steps=int(c.mode_steps), soc_latch=bool(c.soc_latch),
                  soc_error_integral=float(c.soc_error_integral))


class CCore:
    """One loaded library. ``decide`` has :func:`controller.strategy.decide`'s signature."""

    def __init__(self, path: Path) -> None:
        if not path.is_file():
            raise CCoreError(f"C core {path} is not built: run 'make -C {FIRMWARE_DIR} lib' "
                             "(needs gcc and make)")
        try:
            lib = ctypes.CDLL(str(path))
        except OSError as exc:
            raise CCoreError(f"C core {path} does not load: {exc}") from None
        lib.ahs2_decide.argtypes = [ctypes.POINTER(CInputs), ctypes.POINTER(CMemory),
                                    ctypes.c_int32, ctypes.POINTER(CDecision),
                                    ctypes.POINTER(CMemory)]
        lib.ahs2_decide.restype = ctypes.c_int
        lib.ahs2_core_calibration_crc32.restype = ctypes.c_uint32
        lib.ahs2_core_abi.restype = ctypes.c_uint32
        if lib.ahs2_core_abi() != _abi():
            raise CCoreError(f"C core {path}: struct layout {lib.ahs2_core_abi():#x} != "
                             f"{_abi():#x} expected by controller/ccore.py; rebuild it")
        if C_STEPS_SATURATED != STEPS_SATURATED:
            raise CCoreError(f"STEPS_SATURATED {STEPS_SATURATED} != the C core's "
                             f"{C_STEPS_SATURATED}")
        self.path = path
        self.calibration_crc32 = int(lib.ahs2_core_calibration_crc32())
        self._decide = lib.ahs2_decide
        self._in = CInputs()
        self._mem = CMemory()
        self._dec = CDecision()
        self._next = CMemory()
        self._checked: Calibration | None = None  #: the calibration last found to match

    def check_calibration(self, cal: Calibration) -> None:
        if cal.hash != self.calibration_crc32:
            raise CCoreError(calibration_mismatch(self.path, self.calibration_crc32, cal.hash))

    def decide(self, inputs: Inputs, memory: Memory, cal: Calibration,
               strategy: str) -> tuple[Decision, Memory]:
        sid = STRATEGY_IDS.get(strategy)
        if sid is None:
            raise CCoreError(f"C core: unknown strategy {strategy!r}; expected one of "
                             f"{tuple(STRATEGY_IDS)}")
        if cal is not self._checked:  # frozen: one CRC over its tables per object, not per step
            self.check_calibration(cal)
            self._checked = cal
        c = self._in
        c.out_torque_req_nm = inputs.out_torque_req_nm
        c.out_speed_radps = inputs.out_speed_radps
        c.veh_speed_mps = inputs.veh_speed_mps
        c.soc = inputs.soc
        c.batt_voltage_v = inputs.batt_voltage_v
        c.batt_current_a = inputs.batt_current_a
        c.eng_speed_rpm = inputs.eng_speed_rpm
        c.mode = inputs.mode
        c.engine_on = int(inputs.engine_on)
        self._mem = to_c_memory(memory)
        rc = self._decide(ctypes.byref(c), ctypes.byref(self._mem), sid, ctypes.byref(self._dec),
                          ctypes.byref(self._next))
        if rc != 0:
            raise CCoreError(f"C core: ahs2_decide returned {rc}")
        d = self._dec
        decision = Decision(bool(d.engine_on), int(d.mode), float(d.engine_speed_rpm),
                            float(d.engine_torque_nm), fallback=bool(d.fallback),
                            reason=reason_text(d.reason, d.reason_flags))
        return decision, from_c_memory(self._next)


_LOADED: dict[Path, CCore] = {}


def load(path: Path | None = None) -> CCore:
    """The C core at ``path`` (default :func:`library_path`, built there on first use unless
    it is ``$AHS2_CCORE_LIB``), loaded once per process."""
    if path is None and not os.environ.get(LIB_ENV):
        path = library_path()
        if not path.is_file():
            build(path)
    p = (path or library_path()).resolve()
    core = _LOADED.get(p)
    if core is None:
        core = CCore(p)
        _LOADED[p] = core
    return core


def decide(inputs: Inputs, memory: Memory, cal: Calibration,
           strategy: str) -> tuple[Decision, Memory]:
    """:func:`controller.strategy.decide` on the C core (the default library)."""
    return load().decide(inputs, memory, cal, strategy)
