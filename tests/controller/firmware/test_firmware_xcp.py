"""The C firmware's XCP slave (ahs2_xcp.c) answers as the Python slave and its page drives
the C core: the same bytes for every command, the same commit rules and change record, and
a DOWNLOADed factor that the C core's decisions follow bit for bit with the Python core's."""

from __future__ import annotations

import ctypes
import dataclasses
import math
import struct
from typing import Any

import numpy as np
import pytest
from test_firmware_core import random_case

from controller import ccore
from controller.calibration import Calibration
from controller.strategy import Decision, Inputs, Memory, decide
from controller.xcp.endpoint import _Step, internals
from controller.xcp.memory import CAL_BASE, ID_BASE, MEAS_BASE, CalibrationPage, MeasurementArea
from controller.xcp.slave import XcpSlave

IDENT = "AHS2 xcp test"


class CXcp:
    """ahs2_xcp_t in the shared library, with the C core deciding on its committed page."""

    def __init__(self, core: ccore.CCore) -> None:
        lib = ctypes.CDLL(str(core.path))
        lib.ahs2_xcp_size.restype = ctypes.c_uint32
        lib.ahs2_xcp_on_command.restype = ctypes.c_bool
        lib.ahs2_xcp_on_command.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_uint32,
                                            ctypes.c_void_p]
        lib.ahs2_xcp_commit.restype = ctypes.c_void_p
        lib.ahs2_xcp_commit.argtypes = [ctypes.c_void_p, ctypes.c_int64]
        lib.ahs2_xcp_measure.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_int32,
                                         ctypes.POINTER(ccore.CInputs),
                                         ctypes.POINTER(ccore.CDecision),
                                         ctypes.POINTER(ccore.CMemory), ctypes.c_uint32]
        lib.ahs2_xcp_daq.restype = ctypes.c_uint32
        lib.ahs2_xcp_daq.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_uint32]
        lib.ahs2_decide_cal.argtypes = [ctypes.c_void_p, ctypes.POINTER(ccore.CInputs),
                                        ctypes.POINTER(ccore.CMemory), ctypes.c_int32,
                                        ctypes.POINTER(ccore.CDecision),
                                        ctypes.POINTER(ccore.CMemory)]
        lib.ahs2_core_calibration_size.restype = ctypes.c_uint32
        self.lib = lib
        self.buf = ctypes.create_string_buffer(lib.ahs2_xcp_size())
        lib.ahs2_xcp_init(self.buf, IDENT.encode())
        self.cal_ptr: int | None = None

    def on_command(self, cto: bytes) -> bytes | None:
        res = (ctypes.c_uint8 * 8)()
        if not self.lib.ahs2_xcp_on_command(self.buf, cto, len(cto), res):
            return None
        return bytes(res)

    def commit(self, step: int) -> None:
        self.cal_ptr = self.lib.ahs2_xcp_commit(self.buf, step)

    def page(self) -> bytes:
        assert self.cal_ptr is not None
        return ctypes.string_at(self.cal_ptr, self.lib.ahs2_core_calibration_size())

    def decide(self, inp: Inputs, mem: Memory, strategy: str) -> tuple[Decision, Memory]:
        c_in, d, nxt = _c_inputs(inp), ccore.CDecision(), ccore.CMemory()
        rc = self.lib.ahs2_decide_cal(self.cal_ptr, ctypes.byref(c_in),
                                      ctypes.byref(ccore.to_c_memory(mem)),
                                      ccore.STRATEGY_IDS[strategy], ctypes.byref(d),
                                      ctypes.byref(nxt))
        assert rc == 0
        return (Decision(bool(d.engine_on), int(d.mode), float(d.engine_speed_rpm),
                         float(d.engine_torque_nm), fallback=bool(d.fallback),
                         reason=ccore.reason_text(d.reason, d.reason_flags)),
                ccore.from_c_memory(nxt))

    def sample(self, inp: Inputs, dec: Decision, nxt: Memory, strategy: str) -> list[bytes]:
        steer = 0x02 if "+steer" in dec.reason else 0  # AHS2_REASON_FLAG_STEER
        d = ccore.CDecision(dec.engine_speed_rpm, dec.engine_torque_nm, dec.mode,
                            int(dec.engine_on), int(dec.fallback), 0, steer)
        self.lib.ahs2_xcp_measure(self.buf, inp.step, ccore.STRATEGY_IDS[strategy],
                                  ctypes.byref(_c_inputs(inp)), ctypes.byref(d),
                                  ctypes.byref(ccore.to_c_memory(nxt)), 0)
        out = (ctypes.c_uint8 * 8 * 32)()
        n = self.lib.ahs2_xcp_daq(self.buf, out, 32)
        return [bytes(out[k]) for k in range(n)]


def _c_inputs(i: Inputs) -> ccore.CInputs:
    return ccore.CInputs(i.out_torque_req_nm, i.out_speed_radps, i.veh_speed_mps, i.soc,
                         i.batt_voltage_v, i.batt_current_a, i.eng_speed_rpm, i.mode,
                         int(i.engine_on))


@pytest.fixture(scope="module")
def cal() -> Calibration:
    return Calibration.load_default()


def addr(cal: Calibration, name: str) -> int:
    return next(it.address for it in CalibrationPage(cal).items if it.name == name)


def meas(name: str) -> int:
    return next(it.address for it in MeasurementArea().items if it.name == name)


def cto(*b: int) -> bytes:
    return bytes(b).ljust(8, b"\0")


def set_mta(a: int, ext: int = 0) -> bytes:
    return cto(0xF6, 0, 0, ext, *struct.pack("<I", a))


def download(a: int, data: bytes) -> list[bytes]:
    return [set_mta(a)] + [cto(0xF0, len(data[k:k + 6]), *data[k:k + 6])
                           for k in range(0, len(data), 6)]


def script(cal: Calibration) -> list[bytes]:
    """Every command the slave knows, good and bad, in one master's session."""
    voc = addr(cal, "tables.batt_voc")
    return [
        cto(0xFD),                                   # not connected: no answer
        cto(0xFF, 0), cto(0xFD), cto(0xFB), cto(0xFC), cto(0xC0),
        cto(0xFA, 0), cto(0xF5, 7), cto(0xF5, 6), cto(0xFA, 1),
        set_mta(voc), *[cto(0xF5, 7)] * 4, cto(0xF5, 8), cto(0xF5, 0),
        set_mta(voc, 1), cto(0xF5, 7),
        cto(0xF4, 4, 0, 0, *struct.pack("<I", addr(cal, "ecms.s_dis"))),
        cto(0xF4, 4, 0, 1, *struct.pack("<I", addr(cal, "ecms.s_dis"))),
        cto(0xF4, 4, 0, 0, *struct.pack("<I", 0x50000)),
        set_mta(CAL_BASE), cto(0xF3, 0, 0, 0, *struct.pack("<I", CalibrationPage(cal).size)),
        set_mta(MEAS_BASE), cto(0xF3, 0, 0, 0, *struct.pack("<I", 8)),
        set_mta(ID_BASE + 3), cto(0xF5, 5),
        set_mta(CAL_BASE), cto(0xF0, 2, 1, 2),      # control_period_s: read-only
        set_mta(voc, 1), cto(0xF0, 2, 1, 2),        # the reference page
        set_mta(MEAS_BASE), cto(0xF0, 2, 1, 2), cto(0xF0, 7, 1, 2),
        cto(0xDA), cto(0xD9), cto(0xD7, 0, 0, 0), cto(0xD7, 0, 1, 0),
        cto(0xE1, 0xFF, 4, 0, 0, 0, 0, 0),           # WRITE_DAQ before SET_DAQ_PTR
        cto(0xD5, 0, 9, 0), *daq_setup(), cto(0xE1, 0xFF, 4, 0, 0, 0, 2, 0), cto(0xFD),
        cto(0xD4, 0, 5, 0, 1), cto(0xE0, 0x10, 0, 0, 0, 0, 1, 0),
        cto(0xE0, 0, 0, 0, 1, 0, 1, 0), cto(0xDE, 3, 0, 0), cto(0xE2, 0, 0, 0, 0, 2),
        cto(0xE1, 0xFF, 8, 0, 0, 0, 2, 0),
    ]


def daq_setup() -> list[bytes]:
    """One list of three ODTs (step + mode, s_dis, calibration CRC), selected and started."""
    return [cto(0xD6), cto(0xD5, 0, 1, 0), cto(0xD4, 0, 0, 0, 3),
           cto(0xD3, 0, 0, 0, 0, 2), cto(0xD3, 0, 0, 0, 1, 1), cto(0xD3, 0, 0, 0, 2, 1),
           cto(0xE2, 0, 0, 0, 0, 0), cto(0xE1, 0xFF, 4, 0, *struct.pack("<I", meas("step"))),
           cto(0xE1, 0xFF, 1, 0, *struct.pack("<I", meas("chosen.mode"))),
           cto(0xE2, 0, 0, 0, 1, 0),
           cto(0xE1, 0xFF, 4, 0, *struct.pack("<I", meas("strategy.s_dis"))),
           cto(0xE2, 0, 0, 0, 2, 0),
           cto(0xE1, 0xFF, 4, 0, *struct.pack("<I", meas("node.calibration_crc"))),
           cto(0xE0, 0, 0, 0, 0, 0, 1, 0), cto(0xDE, 2, 0, 0), cto(0xDD, 1)]


def test_every_command_answers_as_the_python_slave(c_core: ccore.CCore,
                                                   cal: Calibration) -> None:
    py, c = XcpSlave(cal, IDENT), CXcp(c_core)
    for k, frame in enumerate(script(cal) + [cto(0xFE), cto(0xFD)]):
        want, got = py.on_command(frame), c.on_command(frame)
        assert got == want, (f"command {k} {frame.hex(' ')}: C {got and got.hex(' ')}, "
                             f"Python {want and want.hex(' ')}")


def _change(py: XcpSlave, c: CXcp, frames: list[bytes]) -> None:
    for f in frames:
        assert c.on_command(f) == py.on_command(f) == cto(0xFF)


def test_a_download_takes_effect_at_the_commit_and_the_c_core_follows_it(
        c_core: ccore.CCore, cal: Calibration) -> None:
    py, c = XcpSlave(cal, IDENT), CXcp(c_core)
    assert c.on_command(cto(0xFF, 0)) == py.on_command(cto(0xFF, 0))
    c.commit(0)
    reference = c.page()
    assert reference == bytes(CalibrationPage(cal).encode(cal)), "page != the Python page"
    value = struct.pack("<d", 1.4)
    frames = download(addr(cal, "ecms.s_dis"), value)
    _change(py, c, frames[:2])                  # 6 of 8 bytes: not yet
    assert py.commit(5) is cal
    c.commit(5)
    assert c.page() == reference
    _change(py, c, frames[2:])
    new = py.commit(6)
    c.commit(6)
    assert new.ecms.s_dis == 1.4 and c.page() == bytes(CalibrationPage(cal).encode(new))
    rows = c_changes(c)
    assert rows == [(6, "ecms.s_dis", cal.ecms.s_dis, 1.4, False)]
    assert py.changes == [{"step": 6, "characteristic": "ecms.s_dis", "old": cal.ecms.s_dis,
                           "new": 1.4}]
    rng = np.random.default_rng(21)
    moved = 0
    for k in range(400):
        inp, mem = random_case(rng, k)
        want = decide(inp, mem, new, "ecms")
        assert c.decide(inp, mem, "ecms") == want, (inp, mem)
        moved += want != decide(inp, mem, cal, "ecms")
    assert moved > 0, "s_dis = 1.4 changed no decision: the test shows nothing"


class CChange(ctypes.Structure):
    _fields_ = [("step", ctypes.c_int64), ("item", ctypes.c_uint32),
                ("element", ctypes.c_uint32), ("old", ctypes.c_double),
                ("new", ctypes.c_double), ("rejected", ctypes.c_bool)]


def c_changes(c: CXcp) -> list[tuple[int, str, float, float, bool]]:
    """The C slave's change records (ahs2_xcp_changes)."""
    ptr = ctypes.POINTER(CChange)()
    c.lib.ahs2_xcp_changes.restype = ctypes.c_uint32
    n = c.lib.ahs2_xcp_changes(c.buf, ctypes.byref(ptr))
    names = [it.name for it in CalibrationPage(Calibration.load_default()).items]
    return [(r.step, names[r.item] + (f"[{r.element}]" if r.element else ""), r.old, r.new,
             r.rejected) for r in (ptr[k] for k in range(n))]


@pytest.mark.parametrize(("name", "value"), [("ecms.s_dis", math.nan),
                                             ("ecms.speed_count", 20)])
def test_a_page_the_core_cannot_run_is_refused_whole(c_core: ccore.CCore, cal: Calibration,
                                                     name: str, value: Any) -> None:
    c = CXcp(c_core)
    c.on_command(cto(0xFF, 0))
    c.commit(0)
    before = c.page()
    code = "<i" if isinstance(value, int) else "<d"
    for f in download(addr(cal, "ecms.s_chg"), struct.pack("<d", 1.1)) + download(
            addr(cal, name), struct.pack(code, value)):
        assert c.on_command(f) == cto(0xFF)
    c.commit(3)
    assert c.page() == before, "a refused page must not run, not even its good value"
    a = addr(cal, "ecms.s_chg")
    raw = b"".join((c.on_command(cto(0xF4, 4, 0, 0, *struct.pack("<I", a + k))) or b"")[1:5]
                   for k in (0, 4))
    assert struct.unpack("<d", raw)[0] == cal.ecms.s_chg, "the working page shows what runs"
    rows = c_changes(c)
    assert sorted(r[1] for r in rows) == sorted(["ecms.s_chg", name]) and all(r[4] for r in rows)


def test_a_value_written_equal_changes_nothing(c_core: ccore.CCore, cal: Calibration) -> None:
    c = CXcp(c_core)
    c.on_command(cto(0xFF, 0))
    for f in download(addr(cal, "ecms.s_dis"), struct.pack("<d", cal.ecms.s_dis)):
        assert c.on_command(f) == cto(0xFF)
    c.commit(4)
    assert c_changes(c) == []
    counts = (ctypes.c_uint32 * 5)()
    c.lib.ahs2_xcp_counts(c.buf, counts)
    assert counts[4] == cal.hash, "node.calibration_crc moved without a change"


def test_daq_gives_the_python_slaves_samples(c_core: ccore.CCore, cal: Calibration) -> None:
    py, c = XcpSlave(cal, IDENT), CXcp(c_core)
    for f in [cto(0xFF, 0), *daq_setup()]:
        assert c.on_command(f) == py.on_command(f)
    assert py.daq_running
    c.commit(0)
    rng = np.random.default_rng(3)
    mem = Memory()
    for k in range(120):
        inp, _ = random_case(rng, k)
        dec, nxt = decide(inp, mem, cal, "ecms")
        want = py.sample(internals(_Step(inp, dec, nxt, cal, "ecms", 0)))
        got = c.sample(inp, dec, nxt, "ecms")
        assert [d.ljust(8, b"\0") for d in want] == got, k
        mem = dataclasses.replace(nxt)
    assert py.dtos_sent == 3 * 120


def search_daq_setup() -> list[bytes]:
    """One list of three ODTs: the candidate search's cost and its two counts."""
    names = ("strategy.cost_gps", "strategy.candidates_evaluated",
             "strategy.candidates_feasible")
    out = [cto(0xD6), cto(0xD5, 0, 1, 0), cto(0xD4, 0, 0, 0, 3)]
    out += [cto(0xD3, 0, 0, 0, k, 1) for k in range(3)]
    for k, name in enumerate(names):
        out += [cto(0xE2, 0, 0, 0, k, 0),
                cto(0xE1, 0xFF, 4, 0, *struct.pack("<I", meas(name)))]
    return [*out, cto(0xE0, 0, 0, 0, 0, 0, 1, 0), cto(0xDE, 2, 0, 0), cto(0xDD, 1)]


@pytest.mark.parametrize("strategy", ["ecms", "aecms", "ecms-free"])
def test_the_c_slave_measures_the_candidate_search_as_the_python_one(
    c_core: ccore.CCore, cal: Calibration, strategy: str
) -> None:
    py, c = XcpSlave(cal, IDENT), CXcp(c_core)
    for f in [cto(0xFF, 0), *search_daq_setup()]:
        assert c.on_command(f) == py.on_command(f)
    c.commit(0)
    rng = np.random.default_rng(11)
    mem, searched = Memory(), 0
    for k in range(150):
        inp, _ = random_case(rng, k)
        dec, nxt = decide(inp, mem, cal, strategy)
        want = py.sample(internals(_Step(inp, dec, nxt, cal, strategy, 0)))
        got = c.sample(inp, dec, nxt, strategy)
        assert [d.ljust(8, b"\0") for d in want] == got, (k, dec)
        evaluated = struct.unpack_from("<I", got[1], 1)[0]
        searched += evaluated > 0
        mem = dataclasses.replace(nxt)
    assert searched > 20, "hardly any engine-on step: the comparison shows little"

