"""XCP 1.x slave on CAN for the controller node: the protocol, no bus and no clock.

:meth:`XcpSlave.on_command` takes one CTO's bytes and returns the response's (or none);
the node calls it between control steps, so a command never runs inside a step.
:meth:`XcpSlave.commit` is called at each step boundary: a DOWNLOAD to the working page
takes effect there, and only there. :meth:`XcpSlave.sample` is called after the step's
command went out and returns the DAQ DTOs of the step event.

Supported: CONNECT, DISCONNECT, GET_STATUS, SYNCH, GET_COMM_MODE_INFO, GET_ID, SET_MTA,
UPLOAD, SHORT_UPLOAD, DOWNLOAD, BUILD_CHECKSUM (CRC-32), and dynamic DAQ (FREE_DAQ,
ALLOC_DAQ, ALLOC_ODT, ALLOC_ODT_ENTRY, SET_DAQ_PTR, WRITE_DAQ, SET_DAQ_LIST_MODE,
START_STOP_DAQ_LIST, START_STOP_SYNCH, GET_DAQ_PROCESSOR_INFO, GET_DAQ_RESOLUTION_INFO,
GET_DAQ_EVENT_INFO) with one event channel, the control step. MAX_CTO = MAX_DTO = 8,
byte order Intel, address granularity byte, DAQ identification by absolute ODT number, no
DAQ timestamps. Every frame the slave sends is padded to 8 bytes (the bench's frames are).
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from typing import Any

from ..calibration import Calibration
from ..errors import CalibrationError
from .memory import (
    CAL_BASE,
    EXT_REFERENCE,
    EXT_WORKING,
    ID_BASE,
    MEAS_BASE,
    CalibrationPage,
    MeasurementArea,
    changes,
)

MAX_CTO = MAX_DTO = 8
PROTOCOL_LAYER_VERSION = 1
TRANSPORT_LAYER_VERSION = 1
#: the one event channel: the control step (cycle 100 ms)
EVENT_STEP = 0
EVENT_NAME = b"ControlStep"
MAX_DAQ_LISTS = 4
MAX_ODT_ENTRY_SIZE = MAX_DTO - 1
PAD = 0x00

# commands
CONNECT, DISCONNECT, GET_STATUS, SYNCH = 0xFF, 0xFE, 0xFD, 0xFC
GET_COMM_MODE_INFO, GET_ID = 0xFB, 0xFA
SET_MTA, UPLOAD, SHORT_UPLOAD, BUILD_CHECKSUM = 0xF6, 0xF5, 0xF4, 0xF3
DOWNLOAD = 0xF0
SET_DAQ_PTR, WRITE_DAQ, SET_DAQ_LIST_MODE = 0xE2, 0xE1, 0xE0
START_STOP_DAQ_LIST, START_STOP_SYNCH = 0xDE, 0xDD
GET_DAQ_PROCESSOR_INFO, GET_DAQ_RESOLUTION_INFO, GET_DAQ_EVENT_INFO = 0xDA, 0xD9, 0xD7
FREE_DAQ, ALLOC_DAQ, ALLOC_ODT, ALLOC_ODT_ENTRY = 0xD6, 0xD5, 0xD4, 0xD3

# errors
ERR_CMD_SYNCH, ERR_DAQ_ACTIVE = 0x00, 0x11
ERR_CMD_UNKNOWN, ERR_CMD_SYNTAX, ERR_OUT_OF_RANGE, ERR_WRITE_PROTECTED = 0x20, 0x21, 0x22, 0x23
ERR_ACCESS_DENIED, ERR_MODE_NOT_VALID, ERR_SEQUENCE = 0x24, 0x27, 0x29
ERR_DAQ_CONFIG, ERR_MEMORY_OVERFLOW = 0x2A, 0x30

RES_OK, RES_ERR = 0xFF, 0xFE
XCP_CRC_32 = 0x09
RESOURCE_CAL_PAG, RESOURCE_DAQ = 0x01, 0x04
#: GET_STATUS session status bit: DAQ running
STATUS_DAQ_RUNNING = 0x40


class _Error(Exception):
    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


@dataclass
class DaqList:
    odts: list[list[tuple[int, int, int]]] = field(default_factory=list)  #: (ext, addr, size)
    mode: int = 0
    event: int = EVENT_STEP
    prescaler: int = 1
    selected: bool = False
    running: bool = False
    first_pid: int = 0


def _pad(b: bytes) -> bytes:
    return b + bytes([PAD]) * (MAX_CTO - len(b)) if len(b) < MAX_CTO else b


class XcpSlave:
    """One XCP slave over the node's calibration and measurement memory."""

    def __init__(self, calibration: Calibration, ident: str = "AHS2 controller") -> None:
        self.page = CalibrationPage(calibration)
        self.reference = bytes(self.page.encode(calibration))
        self.working = bytearray(self.reference)
        self.active = calibration        #: the calibration the node runs (committed)
        self.meas = MeasurementArea()
        self.ident = ident.encode("ascii")
        #: the ID region: the GET_ID text, then the event channel's name
        self.id_region = self.ident + EVENT_NAME
        self.connected = False
        self.mta = (EXT_WORKING, 0)
        self.daq: list[DaqList] = []
        self.daq_ptr: tuple[int, int, int] | None = None
        #: element start address -> bytes of it written since the last commit
        self._pending: dict[int, set[int]] = {}
        #: every calibration change: step, characteristic, old, new (rejected ones say why)
        self.changes: list[dict[str, Any]] = []
        self.steps_sampled = 0
        self.dtos_sent = 0
        self.commands = 0

    # ------------------------------------------------------------------ memory
    def _region(self, ext: int, addr: int, n: int) -> tuple[bytes | bytearray, int]:
        for base, buf, exts in ((CAL_BASE, self.working, (EXT_WORKING,)),
                                (CAL_BASE, self.reference, (EXT_REFERENCE,)),
                                (MEAS_BASE, self.meas.buf, (EXT_WORKING,)),
                                (ID_BASE, self.id_region, (EXT_WORKING,))):
            if ext in exts and base <= addr and addr + n <= base + len(buf):
                return buf, addr - base
        raise _Error(ERR_ACCESS_DENIED)

    def read(self, ext: int, addr: int, n: int) -> bytes:
        buf, off = self._region(ext, addr, n)
        return bytes(buf[off:off + n])

    def write(self, ext: int, addr: int, data: bytes) -> None:
        if ext != EXT_WORKING or not CAL_BASE <= addr <= addr + len(data) <= CAL_BASE + len(
                self.working):
            raise _Error(ERR_WRITE_PROTECTED if ext == EXT_REFERENCE or addr >= MEAS_BASE
                         else ERR_ACCESS_DENIED)
        for k in range(len(data)):
            it = self.page.item_at(addr + k)
            if it is not None and not it.writable:
                raise _Error(ERR_WRITE_PROTECTED)
        for k, b in enumerate(data):
            a = addr + k
            it = self.page.item_at(a)
            self.working[a - CAL_BASE] = b
            if it is not None:
                start = it.address + (a - it.address) // it.elem_size * it.elem_size
                self._pending.setdefault(start, set()).add(a)

    # ------------------------------------------------------------------ step boundary
    def commit(self, step: int) -> Calibration:
        """The calibration for the step about to run: the working page's, once every
        element written since the last commit is complete (a float is 8 bytes, two
        DOWNLOADs on CAN); until then, and for values the calibration refuses, the last one.
        """
        if not self._pending:
            return self.active
        for start, written in self._pending.items():
            it = self.page.item_at(start)
            assert it is not None
            if len(written) < it.elem_size:
                return self.active  # half a value on the page: not yet
        self._pending.clear()
        before = self.page.encode(self.active)
        diff = changes(self.page, before, self.working)
        try:
            new = self.page.decode(self.working, self.active)
        except CalibrationError as exc:
            # refused as a whole, and the page shows again what runs
            self.changes += [{"step": step, "characteristic": name, "old": old, "new": want,
                              "rejected": str(exc)} for name, old, want in diff]
            self.working[:] = before
            return self.active
        self.changes += [{"step": step, "characteristic": name, "old": old, "new": value}
                         for name, old, value in diff]
        self.active = new
        return new

    # ------------------------------------------------------------------ DAQ
    @property
    def daq_running(self) -> bool:
        return any(d.running for d in self.daq)

    def sample(self, values: dict[str, Any]) -> list[bytes]:
        """The step event: refresh the measurement area, return the running lists' DTOs."""
        self.meas.update(values)
        if not self.connected or not self.daq_running:
            return []
        self.steps_sampled += 1
        out = []
        for d in self.daq:
            if not d.running or (self.steps_sampled - 1) % max(d.prescaler, 1):
                continue
            for k, odt in enumerate(d.odts):
                data = b"".join(self.read(ext, addr, n) for ext, addr, n in odt)
                out.append(bytes([d.first_pid + k]) + data)
        self.dtos_sent += len(out)
        return out

    # ------------------------------------------------------------------ commands
    def on_command(self, cto: bytes) -> bytes | None:
        """The response to one command (8 bytes), or None when none is due."""
        if not cto:
            return None
        pid = cto[0]
        if not self.connected and pid != CONNECT:
            return None  # XCP: a slave not connected answers nothing but CONNECT
        self.commands += 1
        try:
            body = self._dispatch(pid, cto)
        except _Error as e:
            return _pad(bytes([RES_ERR, e.code]))
        except (IndexError, struct.error):
            return _pad(bytes([RES_ERR, ERR_CMD_SYNTAX]))
        return _pad(bytes([RES_OK]) + body)

    def _dispatch(self, pid: int, c: bytes) -> bytes:
        handler = _HANDLERS.get(pid)
        if handler is None:
            raise _Error(ERR_CMD_SYNCH if pid == SYNCH else ERR_CMD_UNKNOWN)
        return handler(self, c)

    def _connect(self, c: bytes) -> bytes:
        self.connected = True
        # resource: CAL/PAG + DAQ; comm mode basic: Intel, byte granularity, optional info
        return struct.pack("<BBBHBB", RESOURCE_CAL_PAG | RESOURCE_DAQ, 0x80, MAX_CTO, MAX_DTO,
                           PROTOCOL_LAYER_VERSION, TRANSPORT_LAYER_VERSION)

    def _disconnect(self, c: bytes) -> bytes:
        self.connected = False
        self._stop_all()
        return b""

    def _get_status(self, c: bytes) -> bytes:
        status = STATUS_DAQ_RUNNING if self.daq_running else 0
        return struct.pack("<BBBH", status, 0, 0, 0)

    def _comm_mode_info(self, c: bytes) -> bytes:
        # no master block mode, no interleaving; max_bs 0, min_st 0, queue 0, driver 1.0
        return bytes([0, 0, 0, 0, 0, 0, 0x10])

    def _get_id(self, c: bytes) -> bytes:
        if c[1] != 0:
            return struct.pack("<BBBI", 0, 0, 0, 0)  # only ASCII text is known
        self.mta = (EXT_WORKING, ID_BASE)
        return struct.pack("<BBBI", 0, 0, 0, len(self.ident))

    def _set_mta(self, c: bytes) -> bytes:
        (addr,) = struct.unpack_from("<I", c, 4)
        self.mta = (c[3], addr)
        return b""

    def _upload(self, c: bytes) -> bytes:
        n = c[1]
        if not 1 <= n <= MAX_CTO - 1:
            raise _Error(ERR_OUT_OF_RANGE)
        ext, addr = self.mta
        data = self.read(ext, addr, n)
        self.mta = (ext, addr + n)
        return data

    def _short_upload(self, c: bytes) -> bytes:
        n = c[1]
        if not 1 <= n <= MAX_CTO - 1:
            raise _Error(ERR_OUT_OF_RANGE)
        (addr,) = struct.unpack_from("<I", c, 4)
        data = self.read(c[3], addr, n)
        self.mta = (c[3], addr + n)
        return data

    def _download(self, c: bytes) -> bytes:
        n = c[1]
        if not 1 <= n <= MAX_CTO - 2 or len(c) < 2 + n:
            raise _Error(ERR_OUT_OF_RANGE)
        ext, addr = self.mta
        self.write(ext, addr, bytes(c[2:2 + n]))
        self.mta = (ext, addr + n)
        return b""

    def _checksum(self, c: bytes) -> bytes:
        (n,) = struct.unpack_from("<I", c, 4)
        ext, addr = self.mta
        crc = zlib.crc32(self.read(ext, addr, n)) & 0xFFFFFFFF
        self.mta = (ext, addr + n)
        return struct.pack("<BBBI", XCP_CRC_32, 0, 0, crc)

    # ---- DAQ configuration
    def _stop_all(self) -> None:
        for d in self.daq:
            d.running = d.selected = False

    def _list(self, number: int) -> DaqList:
        if not 0 <= number < len(self.daq):
            raise _Error(ERR_OUT_OF_RANGE)
        return self.daq[number]

    def _free_daq(self, c: bytes) -> bytes:
        self._stop_all()
        self.daq = []
        self.daq_ptr = None
        return b""

    def _alloc_daq(self, c: bytes) -> bytes:
        (n,) = struct.unpack_from("<H", c, 2)
        if self.daq or self.daq_running:
            raise _Error(ERR_SEQUENCE)
        if n > MAX_DAQ_LISTS:
            raise _Error(ERR_MEMORY_OVERFLOW)
        self.daq = [DaqList() for _ in range(n)]
        return b""

    def _alloc_odt(self, c: bytes) -> bytes:
        (number,) = struct.unpack_from("<H", c, 2)
        d = self._list(number)
        if d.odts:
            raise _Error(ERR_SEQUENCE)
        if sum(len(x.odts) for x in self.daq) + c[4] > 0xFB:
            raise _Error(ERR_MEMORY_OVERFLOW)  # absolute ODT numbers are PIDs below 0xFC
        d.odts = [[] for _ in range(c[4])]
        return b""

    def _alloc_odt_entry(self, c: bytes) -> bytes:
        (number,) = struct.unpack_from("<H", c, 2)
        odts = self._list(number).odts
        if not 0 <= c[4] < len(odts):
            raise _Error(ERR_OUT_OF_RANGE)
        odts[c[4]] = [(0, 0, 0)] * c[5]
        return b""

    def _set_daq_ptr(self, c: bytes) -> bytes:
        (number,) = struct.unpack_from("<H", c, 2)
        odts = self._list(number).odts
        if not (0 <= c[4] < len(odts) and 0 <= c[5] < len(odts[c[4]])):
            raise _Error(ERR_OUT_OF_RANGE)
        self.daq_ptr = (number, c[4], c[5])
        return b""

    def _write_daq(self, c: bytes) -> bytes:
        if self.daq_ptr is None:
            raise _Error(ERR_SEQUENCE)
        number, odt, entry = self.daq_ptr
        d = self._list(number)
        if d.running:
            raise _Error(ERR_DAQ_ACTIVE)
        size, ext = c[2], c[3]
        (addr,) = struct.unpack_from("<I", c, 4)
        if c[1] != 0xFF or not 1 <= size <= MAX_ODT_ENTRY_SIZE:
            raise _Error(ERR_OUT_OF_RANGE)  # no bit-wise entries
        entries = d.odts[odt]
        if entry >= len(entries):
            raise _Error(ERR_OUT_OF_RANGE)
        used = sum(n for k, (_, _, n) in enumerate(entries) if k != entry)
        if used + size > MAX_DTO - 1:
            raise _Error(ERR_DAQ_CONFIG)
        self.read(ext, addr, size)  # the entry must be readable memory
        entries[entry] = (ext, addr, size)
        self.daq_ptr = (number, odt, entry + 1) if entry + 1 < len(entries) else None
        return b""

    def _set_daq_list_mode(self, c: bytes) -> bytes:
        number, event = struct.unpack_from("<HH", c, 2)
        d = self._list(number)
        if event != EVENT_STEP:
            raise _Error(ERR_OUT_OF_RANGE)
        if c[1] & 0x12:  # timestamps or STIM: not offered
            raise _Error(ERR_MODE_NOT_VALID)
        d.mode, d.event, d.prescaler = c[1], event, max(c[6], 1)
        return b""

    def _first_pid(self, number: int) -> int:
        return sum(len(d.odts) for d in self.daq[:number])

    def _start_stop_daq_list(self, c: bytes) -> bytes:
        (number,) = struct.unpack_from("<H", c, 2)
        d = self._list(number)
        mode = c[1]
        if mode > 2:
            raise _Error(ERR_MODE_NOT_VALID)
        if mode and any(n == 0 for odt in d.odts for _, _, n in odt):
            raise _Error(ERR_DAQ_CONFIG)  # an entry never written
        d.first_pid = self._first_pid(number)
        if mode == 0:
            d.running = d.selected = False
        elif mode == 1:
            d.running = True
        else:
            d.selected = True
        return bytes([d.first_pid])

    def _start_stop_synch(self, c: bytes) -> bytes:
        mode = c[1]
        if mode == 0:
            self._stop_all()
        elif mode in (1, 2):
            for d in self.daq:
                if d.selected:
                    d.running = mode == 1
                    d.selected = False
        else:
            raise _Error(ERR_MODE_NOT_VALID)
        return b""

    def _daq_processor_info(self, c: bytes) -> bytes:
        # properties: dynamic config, prescaler supported, no timestamps; key byte 0: absolute
        # ODT numbers, address extension free per entry, default optimisation
        return struct.pack("<BHHBB", 0x01 | 0x02, MAX_DAQ_LISTS, 1, 0, 0)

    def _daq_resolution_info(self, c: bytes) -> bytes:
        return struct.pack("<BBBBBH", 1, MAX_ODT_ENTRY_SIZE, 1, 0, 0, 0)

    def _daq_event_info(self, c: bytes) -> bytes:
        (event,) = struct.unpack_from("<H", c, 2)
        if event != EVENT_STEP:
            raise _Error(ERR_OUT_OF_RANGE)
        # DAQ, max 255 lists, name length, cycle 100 x 1 ms, priority 0
        self.mta = (EXT_WORKING, ID_BASE + len(self.ident))
        return bytes([0x04, 0xFF, len(EVENT_NAME), 100, 6, 0])

_HANDLERS = {
    CONNECT: XcpSlave._connect, DISCONNECT: XcpSlave._disconnect,
    GET_STATUS: XcpSlave._get_status, GET_COMM_MODE_INFO: XcpSlave._comm_mode_info,
    GET_ID: XcpSlave._get_id, SET_MTA: XcpSlave._set_mta, UPLOAD: XcpSlave._upload,
    SHORT_UPLOAD: XcpSlave._short_upload, DOWNLOAD: XcpSlave._download,
    BUILD_CHECKSUM: XcpSlave._checksum, FREE_DAQ: XcpSlave._free_daq,
    ALLOC_DAQ: XcpSlave._alloc_daq, ALLOC_ODT: XcpSlave._alloc_odt,
    ALLOC_ODT_ENTRY: XcpSlave._alloc_odt_entry, SET_DAQ_PTR: XcpSlave._set_daq_ptr,
    WRITE_DAQ: XcpSlave._write_daq, SET_DAQ_LIST_MODE: XcpSlave._set_daq_list_mode,
    START_STOP_DAQ_LIST: XcpSlave._start_stop_daq_list,
    START_STOP_SYNCH: XcpSlave._start_stop_synch,
    GET_DAQ_PROCESSOR_INFO: XcpSlave._daq_processor_info,
    GET_DAQ_RESOLUTION_INFO: XcpSlave._daq_resolution_info,
    GET_DAQ_EVENT_INFO: XcpSlave._daq_event_info,
}
