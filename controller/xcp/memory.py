"""The XCP memory image of the controller: a calibration page and a measurement area.

Addresses are fixed by the calibration's *structure* (its sections, fields and table sizes),
never by its values, so the A2L written from one calibration file describes every node
running a calibration of the same shape. Byte order Intel; each item starts on 8 bytes.

``CAL_BASE``   the calibration page, one item per calibration scalar, array and table:
               floats ``f64``, ints ``i32``, bools and enums ``u8``, tables their raw
               ``i16`` / ``u16`` counts (physical = raw * scale + offset)
``MEAS_BASE``  the measurement area: the decoded inputs and the strategy internals of the
               last control step (read-only); floats as ``f32``, so that every value fits
               one DAQ ODT entry on CAN (7 bytes)
``ID_BASE``    the GET_ID text

Address extension 0 is the working page (RAM, what the node runs), 1 the reference page
(the calibration the node started with, read-only).
"""

from __future__ import annotations

import bisect
import dataclasses
import math
import struct
from dataclasses import dataclass
from typing import Any

from ..calibration import BAND_READINGS, Calibration
from ..errors import CalibrationError, TableError
from ..interface import Inputs
from ..tables import Axis, Table1D, Table2D

CAL_BASE = 0x0001_0000
MEAS_BASE = 0x0002_0000
ID_BASE = 0x0003_0000
EXT_WORKING, EXT_REFERENCE = 0, 1
ALIGN = 8

#: struct code, A2L data type, byte size
DTYPES: dict[str, tuple[str, str, int]] = {
    "f64": ("d", "FLOAT64_IEEE", 8), "f32": ("f", "FLOAT32_IEEE", 4),
    "i32": ("i", "SLONG", 4), "u32": ("I", "ULONG", 4),
    "u8": ("B", "UBYTE", 1), "i16": ("h", "SWORD", 2), "u16": ("H", "UWORD", 2),
}
_TABLE_DTYPES = {"int16": "i16", "uint16": "u16"}
#: enums on the page: field name -> the values its index stands for
ENUMS: dict[str, tuple[str, ...]] = {"band_reading": BAND_READINGS}
#: fields that change the meaning of time or the file, not a tuning: visible, not writable
READ_ONLY = frozenset({"control_period_s"})
#: physical limits where a field has a natural range (the calibration's checks still apply)
_SOC_LIMITS = (0.0, 1.0)
_WIDE = (-1.0e9, 1.0e9)


@dataclass(frozen=True)
class Item:
    """One characteristic or measurement at a fixed address."""

    name: str                 #: ``section.field`` / ``tables.<name>`` / measurement name
    address: int
    dtype: str                #: a key of :data:`DTYPES`
    shape: tuple[int, ...] = ()
    unit: str = ""
    scale: float = 1.0        #: physical = raw * scale + offset
    offset: float = 0.0
    lower: float = _WIDE[0]   #: physical limits
    upper: float = _WIDE[1]
    writable: bool = True
    axes: tuple[Axis, ...] = ()
    enum: tuple[str, ...] = ()
    comment: str = ""

    @property
    def elem_size(self) -> int:
        return DTYPES[self.dtype][2]

    @property
    def count(self) -> int:
        return math.prod(self.shape) if self.shape else 1

    @property
    def size(self) -> int:
        return self.elem_size * self.count

    @property
    def end(self) -> int:
        return self.address + self.size


def _align(a: int) -> int:
    return (a + ALIGN - 1) // ALIGN * ALIGN


def _limits_for(name: str) -> tuple[float, float]:
    return _SOC_LIMITS if name.split(".")[-1].startswith("soc") else _WIDE


def _sections(cal: Calibration) -> list[str]:
    """The calibration's constant sections (every dataclass field but the tables)."""
    return [f.name for f in dataclasses.fields(cal)
            if dataclasses.is_dataclass(getattr(cal, f.name)) and f.name != "tables"]


def _scalar_item(name: str, v: Any, addr: int) -> Item | None:
    """The page item of one calibration field; None for text without a known enum (a
    string has no place in a memory page: it stays what the file says)."""
    field = name.split(".")[-1]
    if field in ENUMS:
        return Item(name, addr, "u8", lower=0, upper=len(ENUMS[field]) - 1, enum=ENUMS[field])
    if isinstance(v, bool):
        return Item(name, addr, "u8", lower=0, upper=1)
    if isinstance(v, int):
        return Item(name, addr, "i32", lower=-(2**31), upper=2**31 - 1)
    if isinstance(v, float):
        lo, hi = _limits_for(name)
        return Item(name, addr, "f64", lower=lo, upper=hi, writable=field not in READ_ONLY)
    if isinstance(v, tuple):
        shape = (len(v), len(v[0])) if v and isinstance(v[0], tuple) else (len(v),)
        flat = [x for row in v for x in row] if len(shape) == 2 else list(v)
        is_int = all(isinstance(x, int) and not isinstance(x, bool) for x in flat)
        lo, hi = _limits_for(name)
        return Item(name, addr, "i32" if is_int else "f64", shape, lower=lo, upper=hi)
    if isinstance(v, str):
        return None
    raise CalibrationError(f"xcp memory map: {name} has a type the page cannot hold "
                           f"({type(v).__name__})")


def _table_item(name: str, t: Table1D | Table2D, addr: int) -> Item:
    dtype = _TABLE_DTYPES[t.dtype]
    lo_raw, hi_raw = (-32768, 32767) if dtype == "i16" else (0, 65535)
    shape = (t.x.n, t.y.n) if isinstance(t, Table2D) else (t.x.n,)
    axes = (t.x, t.y) if isinstance(t, Table2D) else (t.x,)
    return Item(f"tables.{name}", addr, dtype, shape, t.unit, t.scale, t.offset,
                lo_raw * t.scale + t.offset, hi_raw * t.scale + t.offset, axes=axes)


def calibration_items(cal: Calibration) -> list[Item]:
    """The calibration page's layout for calibrations shaped like ``cal``."""
    items: list[Item] = []
    addr = CAL_BASE

    def add(it: Item | None) -> None:
        nonlocal addr
        if it is not None:
            items.append(it)
            addr = _align(it.end)

    add(_scalar_item("control_period_s", cal.control_period_s, addr))
    for sec in _sections(cal):
        obj = getattr(cal, sec)
        for f in dataclasses.fields(obj):
            add(_scalar_item(f"{sec}.{f.name}", getattr(obj, f.name), addr))
    for name, t in cal.tables.items():
        add(_table_item(name, t, addr))
    return items


#: the measurement area: name, dtype, unit, comment. The inputs follow from ``Inputs``.
INTERNALS: tuple[tuple[str, str, str, str], ...] = (
    ("step", "u32", "", "control step the values belong to"),
    ("strategy.s_dis", "f32", "", "equivalence factor (discharging) used this step; 0 for rb"),
    ("strategy.s_chg", "f32", "", "equivalence factor (charging) used this step; 0 for rb"),
    ("strategy.cost_gps", "f32", "g/s", "ECMS cost of the chosen point (fuel + equivalent)"),
    ("strategy.candidates_evaluated", "u32", "", "engine points ECMS evaluated this step"),
    ("strategy.candidates_feasible", "u32", "", "of those, feasible and commandable"),
    ("strategy.aecms_integral", "f32", "s", "A-ECMS integrator of SOC error after this step"),
    ("chosen.engine_on", "u8", "", "decision: engine on"),
    ("chosen.mode", "u8", "", "decision: mode (1-2 eCVT, 3-6 FG1-FG4)"),
    ("chosen.engine_speed_rpm", "f32", "rpm", "decision: engine speed set-point"),
    ("chosen.engine_torque_nm", "f32", "Nm", "decision: engine torque set-point"),
    ("chosen.fallback", "u8", "", "decision: no feasible point (least violation taken)"),
    ("node.exec_time_us", "u32", "us", "the step's execution time (as CTRL_DIAG.ExecTime)"),
    ("node.calibration_crc", "u32", "", "CRC-32 of the calibration the step ran (cal.hash)"),
)
_INPUT_UNITS = {"out_torque_req_nm": "Nm", "out_speed_radps": "rad/s", "veh_speed_mps": "m/s",
                "batt_voltage_v": "V", "batt_current_a": "A", "eng_speed_rpm": "rpm"}


def measurement_items() -> list[Item]:
    items: list[Item] = []
    addr = MEAS_BASE
    rows = list(INTERNALS)
    for f in dataclasses.fields(Inputs):
        if f.name == "step":
            continue
        dtype = "u8" if f.type in ("bool", "int") else "f32"
        rows.append((f"in.{f.name}", dtype, _INPUT_UNITS.get(f.name, ""),
                     f"decoded input {f.name} of the step"))
    for name, dtype, unit, comment in rows:
        lo, hi = (0.0, float(2 ** (8 * DTYPES[dtype][2]) - 1)) if dtype in ("u8", "u32") \
            else _WIDE
        items.append(Item(name, addr, dtype, unit=unit, lower=lo, upper=hi, writable=False,
                          comment=comment))
        addr = _align(items[-1].end)
    return items


def _pack(it: Item, value: Any, buf: bytearray) -> None:
    code = "<" + DTYPES[it.dtype][0] * it.count
    if it.shape:
        flat = [x for row in value for x in row] if len(it.shape) == 2 else list(value)
    else:
        flat = [value]
    if it.enum:
        flat = [it.enum.index(v) for v in flat]
    struct.pack_into(code, buf, it.address - CAL_BASE, *flat)


def _unpack(it: Item, buf: bytes | bytearray, base: int) -> Any:
    code = "<" + DTYPES[it.dtype][0] * it.count
    flat = list(struct.unpack_from(code, buf, it.address - base))
    if it.enum:
        return it.enum[flat[0]] if 0 <= flat[0] < len(it.enum) else flat[0]
    if it.dtype == "u8" and not it.shape and it.upper == 1:
        flat = [bool(v) for v in flat]
    if not it.shape:
        return flat[0]
    if len(it.shape) == 1:
        return tuple(flat)
    n = it.shape[1]
    return tuple(tuple(flat[k:k + n]) for k in range(0, len(flat), n))


def _value(cal: Calibration, name: str) -> Any:
    if name.startswith("tables."):
        return getattr(cal.tables, name.split(".", 1)[1]).raw
    obj: Any = cal
    for part in name.split("."):
        obj = getattr(obj, part)
    return obj


class CalibrationPage:
    """The calibration as bytes at fixed addresses, and back."""

    def __init__(self, cal: Calibration) -> None:
        self.items = calibration_items(cal)
        self.size = _align(self.items[-1].end) - CAL_BASE
        self._starts = [it.address for it in self.items]

    def encode(self, cal: Calibration) -> bytearray:
        buf = bytearray(self.size)
        for it in self.items:
            _pack(it, _value(cal, it.name), buf)
        return buf

    def item_at(self, address: int) -> Item | None:
        k = bisect.bisect_right(self._starts, address) - 1
        if k < 0:
            return None
        it = self.items[k]
        return it if address < it.end else None

    def decode(self, page: bytes | bytearray, base: Calibration) -> Calibration:
        """The calibration the page holds (``base`` gives metadata and the axes).

        Raises :class:`CalibrationError` when the values break the calibration's own rules.
        """
        sections: dict[str, dict[str, Any]] = {}
        top: dict[str, Any] = {}
        for it in self.items:
            if it.name.startswith("tables."):
                continue
            v = _unpack(it, page, CAL_BASE)
            if "." in it.name:
                sec, field = it.name.split(".", 1)
                sections.setdefault(sec, {})[field] = v
            else:
                top[it.name] = v
        try:
            new_sections = {s: dataclasses.replace(getattr(base, s), **kw)
                            for s, kw in sections.items()}
            tables = base.tables
            changed_tables = {n: dataclasses.replace(getattr(tables, n), raw=r)
                              for n, r in _table_raws(self.items, page).items()}
            tables = dataclasses.replace(tables, **changed_tables)
            return dataclasses.replace(base, tables=tables, **new_sections, **top)
        except (TableError, TypeError, ValueError) as exc:
            raise CalibrationError(str(exc)) from exc


def _table_raws(items: list[Item], page: bytes | bytearray) -> dict[str, Any]:
    return {it.name.split(".", 1)[1]: _unpack(it, page, CAL_BASE)
            for it in items if it.name.startswith("tables.")}


def physical(it: Item, raw: Any) -> Any:
    """A table item's raw counts as physical values; other items unchanged."""
    if not it.name.startswith("tables."):
        return raw
    return round(raw * it.scale + it.offset, 12)


def changes(page: CalibrationPage, old: bytes | bytearray,
            new: bytes | bytearray) -> list[tuple[str, Any, Any]]:
    """(characteristic, old, new) for every element that differs between two page images
    (tables: physical values)."""
    out: list[tuple[str, Any, Any]] = []
    for it in page.items:
        lo, hi = it.address - CAL_BASE, it.end - CAL_BASE
        if old[lo:hi] == new[lo:hi]:
            continue
        a, b = _unpack(it, old, CAL_BASE), _unpack(it, new, CAL_BASE)
        if not it.shape:
            out.append((it.name, a, b))
        elif len(it.shape) == 1:
            out += [(f"{it.name}[{i}]", physical(it, x), physical(it, y))
                    for i, (x, y) in enumerate(zip(a, b, strict=True)) if x != y]
        else:
            out += [(f"{it.name}[{i}][{j}]", physical(it, x), physical(it, y))
                    for i, (ra, rb) in enumerate(zip(a, b, strict=True))
                    for j, (x, y) in enumerate(zip(ra, rb, strict=True)) if x != y]
    return out


class MeasurementArea:
    """The last step's inputs and internals as bytes (refreshed once per step)."""

    def __init__(self) -> None:
        self.items = measurement_items()
        self.size = _align(self.items[-1].end) - MEAS_BASE
        self.buf = bytearray(self.size)
        self._struct = {it.name: (struct.Struct("<" + DTYPES[it.dtype][0]), it.address - MEAS_BASE)
                        for it in self.items}

    def update(self, values: dict[str, Any]) -> None:
        buf = self.buf
        for name, v in values.items():
            s, off = self._struct[name]
            s.pack_into(buf, off, v)

    def read(self, name: str) -> Any:
        s, off = self._struct[name]
        return s.unpack_from(self.buf, off)[0]
