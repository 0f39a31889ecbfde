"""The XCP conformance cases: connect, UPLOAD = calibration, DAQ on the step, DOWNLOAD next step.

An ECU announces its XCP slave in its session hello (``CTRL_HELLO.HelloXcp`` = 1): the
tester then CONNECTs on the DBC's ``XCP_CMD`` id and runs the four cases; an ECU that
announces XCP and does not answer fails them. One that announces none gets them as SKIP,
and the report says why; it is not probed. Addresses are the
bench's A2L (``hil-run a2l``, :mod:`controller.xcp.memory`): an ECU with another layout
fails the upload and DAQ cases with the address it refused.
"""

from __future__ import annotations

import functools
import struct
import time
from collections.abc import Callable

import can

from controller.calibration import Calibration
from controller.xcp.endpoint import CMD_MESSAGE, RES_MESSAGE
from controller.xcp.memory import CalibrationPage, MeasurementArea

from .schedule import Episode
from .trace import Trace, XcpTrace
from .verdict import CaseResult, Contract, err, fail, ok

#: the table UPLOADed and compared with the calibration file
UPLOAD_TABLE = "tables.batt_voc"
#: DOWNLOADed after this step's answer; a change that hardly ever binds (MG speed limit)
DOWNLOAD_AFTER_STEP = 20
DOWNLOAD_NAME, DOWNLOAD_DELTA = "limits.mg_speed_max_rpm", 1.0
REQUEST_TIMEOUT_S = 0.5
CONNECT_TRIES = 2


class _NoAnswer(Exception):
    pass


class XcpProbe:
    """The tester's XCP master (standard mode, one command at a time)."""

    def __init__(self, bus: can.BusABC, db: object, calibration: Calibration,
                 other: Callable[[can.Message], None],
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self._bus, self._other, self._clock = bus, other, clock
        self._cal = calibration
        self._page = {it.name: it for it in CalibrationPage(calibration).items}
        self._meas = {it.name: it for it in MeasurementArea().items}
        get = db.get_message_by_name  # type: ignore[attr-defined]
        self.trace = XcpTrace(get(CMD_MESSAGE).frame_id, get(RES_MESSAGE).frame_id)

    def takes(self, msg: can.Message) -> bool:
        return not msg.is_extended_id and msg.arbitration_id == self.trace.res_id

    def on_frame(self, msg: can.Message) -> None:
        if msg.data and msg.data[0] < 0xFC:  # a DTO (PID = ODT number)
            self.trace.dtos.append((msg.data[0], bytes(msg.data)))

    def _request(self, *cto: int) -> bytes:
        self._bus.send(can.Message(arbitration_id=self.trace.cmd_id,
                                   data=bytes(cto).ljust(8, b"\0"), is_extended_id=False))
        t_end = self._clock() + REQUEST_TIMEOUT_S
        while (left := t_end - self._clock()) > 0:
            msg = self._bus.recv(timeout=left)
            if msg is None:
                continue
            if not self.takes(msg):
                self._other(msg)
            elif msg.data and msg.data[0] in (0xFF, 0xFE):
                if msg.data[0] == 0xFE:
                    raise _NoAnswer(f"command 0x{cto[0]:02X} refused with error "
                                    f"0x{msg.data[1]:02X}")
                return bytes(msg.data)
            else:
                self.on_frame(msg)
        raise _NoAnswer(f"no answer to command 0x{cto[0]:02X} in {REQUEST_TIMEOUT_S:g} s")

    def setup(self, announced: bool) -> None:
        """CONNECT if the hello ``announced`` XCP; then UPLOAD the table and start a DAQ
        list (step, calibration CRC)."""
        tr = self.trace
        tr.announced = announced
        if not announced:
            return
        for _ in range(CONNECT_TRIES):
            try:
                tr.connect = self._request(0xFF, 0x00)
                tr.supported = True
                break
            except _NoAnswer as exc:
                tr.supported = False
                tr.errors.append(f"connect: {exc}")
        if not tr.supported:
            return
        try:
            it = self._page[UPLOAD_TABLE]
            tr.upload_want = tuple(getattr(self._cal.tables, UPLOAD_TABLE.split(".")[1]).raw)
            self._request(0xF6, 0, 0, 0, *struct.pack("<I", it.address))
            data = b""
            while len(data) < it.size:
                n = min(7, it.size - len(data))
                data += self._request(0xF5, n)[1:1 + n]
            tr.upload = data
            self._request(0xD6)
            self._request(0xD5, 0, 1, 0)
            self._request(0xD4, 0, 0, 0, 2)
            for odt in range(2):  # one 4-byte entry per ODT
                self._request(0xD3, 0, 0, 0, odt, 1)
            for odt, name in enumerate(("step", "node.calibration_crc")):
                self._request(0xE2, 0, 0, 0, odt, 0)
                self._request(0xE1, 0xFF, 4, 0, *struct.pack("<I", self._meas[name].address))
            self._request(0xE0, 0, 0, 0, 0, 0, 1, 0)
            self._request(0xDE, 1, 0, 0)
            tr.daq_started = True
        except _NoAnswer as exc:
            tr.errors.append(str(exc))

    def download(self, step: int) -> None:
        tr = self.trace
        if not tr.supported:
            return
        it = self._page[DOWNLOAD_NAME]
        lim = self._cal.limits
        value = struct.pack("<d", lim.mg_speed_max_rpm + DOWNLOAD_DELTA)
        try:
            self._request(0xF6, 0, 0, 0, *struct.pack("<I", it.address))
            self._request(0xF0, 6, *value[:6])
            self._request(0xF0, 2, *value[6:])
            tr.download_after_step = step
        except _NoAnswer as exc:
            tr.errors.append(f"download: {exc}")

    def stop(self) -> None:
        if self.trace.supported:
            for cto in ((0xDD, 0), (0xFE,)):
                try:
                    self._request(*cto)
                except _NoAnswer as exc:
                    self.trace.errors.append(f"stop: {exc}")


# ---------------------------------------------------------------------------- the cases
def _skip(name: str, x: XcpTrace | None) -> CaseResult | None:
    if x is None or x.announced is None:
        return err(name, "the session stopped before its hello said whether it has XCP")
    if not x.announced:
        return CaseResult(name, True, "skipped: the ECU announces no XCP "
                          "(CTRL_HELLO.HelloXcp = 0)", skipped=True)
    if not x.supported:
        return fail(name, f"the hello announces XCP (HelloXcp = 1) but no answer to "
                          f"CONNECT on 0x{x.cmd_id:03X}: {x.errors[0]}")
    return None


#: an XCP case judged on the session's XCP record (its name, the record, the whole trace)
_Judge = Callable[[str, XcpTrace, Trace], CaseResult]
_Case = Callable[[Trace, Contract, tuple[Episode, ...]], CaseResult]


def _xcp_case(name: str) -> Callable[[_Judge], _Case]:
    """A conformance case that needs the ECU's XCP: skipped (and said so) when it has none."""
    def wrap(judge: _Judge) -> _Case:
        @functools.wraps(judge)
        def case(trace: Trace, c: Contract, schedule: tuple[Episode, ...]) -> CaseResult:
            x = trace.xcp
            if (s := _skip(name, x)) is not None:
                return s
            assert x is not None
            return judge(name, x, trace)
        return case
    return wrap


def _samples(x: XcpTrace) -> list[tuple[int, int]]:
    """(step, calibration CRC) per DAQ sample: ODT 0 carries the step, ODT 1 the CRC."""
    out, step = [], None
    for pid, data in x.dtos:
        if pid == 0:
            step = struct.unpack_from("<I", data, 1)[0]
        elif pid == 1 and step is not None:
            out.append((step, struct.unpack_from("<I", data, 1)[0]))
            step = None
    return out


@_xcp_case("xcp.connect")
def xcp_connect(name: str, x: XcpTrace, trace: Trace) -> CaseResult:
    r = x.connect
    if len(r) < 8 or r[3] != 8 or struct.unpack_from("<H", r, 4)[0] != 8:
        return fail(name, f"CONNECT response {r.hex(' ')}: want MAX_CTO 8 and MAX_DTO 8 "
                          "(classic CAN)")
    if not r[1] & 0x04:
        return fail(name, f"CONNECT response {r.hex(' ')} offers no DAQ resource")
    return ok(name, f"CONNECT answered on 0x{x.res_id:03X}: {r.hex(' ')} (CAL/PAG "
                    f"{'yes' if r[1] & 1 else 'no'}, DAQ yes, "
                    f"{'Motorola' if r[2] & 1 else 'Intel'})")


@_xcp_case("xcp.upload")
def xcp_upload(name: str, x: XcpTrace, trace: Trace) -> CaseResult:
    if x.upload is None:
        return fail(name, f"UPLOAD of {UPLOAD_TABLE}: {x.errors[0] if x.errors else 'none'}")
    got = struct.unpack(f"<{len(x.upload) // 2}H", x.upload)
    if got != x.upload_want:
        diff = next(i for i, (a, b) in enumerate(zip(got, x.upload_want, strict=True))
                    if a != b)
        return fail(name, f"UPLOAD of {UPLOAD_TABLE}: raw[{diff}] = {got[diff]}, the "
                          f"calibration file has {x.upload_want[diff]}")
    return ok(name, f"UPLOAD of {UPLOAD_TABLE} ({len(got)} values) equals the calibration "
                    "file")


@_xcp_case("xcp.daq")
def xcp_daq(name: str, x: XcpTrace, trace: Trace) -> CaseResult:
    if not x.daq_started:
        return fail(name, f"DAQ list not started: {x.errors[0] if x.errors else 'unknown'}")
    steps = [s for s, _ in _samples(x)]
    answered = [w.step for w in trace.windows if w.command() is not None]
    if not steps:
        return fail(name, "no DAQ sample on the step event")
    if any(b <= a for a, b in zip(steps, steps[1:], strict=False)):
        return fail(name, "DAQ samples out of order or repeated: steps "
                          f"{steps[:8]}...")
    missing = sorted(set(answered) - set(steps))
    if missing:
        return fail(name, f"{len(missing)} answered steps without a DAQ sample, first "
                          f"{missing[0]}")
    return ok(name, f"{len(steps)} DAQ samples, one per answered step (ODT 0 step, ODT 1 "
                    "calibration CRC)")


@_xcp_case("xcp.download")
def xcp_download(name: str, x: XcpTrace, trace: Trace) -> CaseResult:
    k = x.download_after_step
    if k is None:
        return fail(name, f"DOWNLOAD of {DOWNLOAD_NAME}: "
                          f"{x.errors[-1] if x.errors else 'not sent'}")
    samples = dict(_samples(x))
    if k not in samples or k + 1 not in samples:
        return err(name, f"no DAQ sample of steps {k} and {k + 1} around the DOWNLOAD")
    before, after = samples[k], samples[k + 1]
    if before == after:
        return fail(name, f"calibration CRC {after:08x} unchanged at step {k + 1}, the step "
                          f"after the DOWNLOAD of {DOWNLOAD_NAME} (+{DOWNLOAD_DELTA:g})")
    later = {v for s, v in samples.items() if s > k}
    if len(later) != 1:
        return fail(name, f"calibration CRC changes again after step {k + 1}: "
                          f"{sorted(f'{v:08x}' for v in later)}")
    return ok(name, f"DOWNLOAD of {DOWNLOAD_NAME} after step {k}: calibration CRC "
                    f"{before:08x} -> {after:08x} from step {k + 1} on")


XCP_CASES = (xcp_connect, xcp_upload, xcp_daq, xcp_download)
