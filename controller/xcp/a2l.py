"""Write the A2L (ASAM MCD-2 MC 1.71) of the Python controller node's XCP memory.

From the same sources as the C header (:mod:`controller.export_c`): the calibration's
sections and tables. One CHARACTERISTIC per calibration scalar (VALUE), array (VAL_BLK)
and table (CURVE / MAP on fixed axes ``x0 + i * 2^shift`` counts, raw counts with the
table's LINEAR conversion ``physical = raw * scale + offset``), one MEASUREMENT per
decoded input and strategy internal (:mod:`controller.xcp.memory`). The XCP-on-CAN ids
come from the DBC (IF_DATA XCP, and the module's description).
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping, Sequence

from ..calibration import Calibration
from .memory import (
    CAL_BASE,
    DTYPES,
    MEAS_BASE,
    CalibrationPage,
    Item,
    MeasurementArea,
)
from .slave import EVENT_NAME, MAX_CTO, MAX_DTO

_FMT = '"%12.6"'


def _q(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _cm_name(name: str) -> str:
    return "CM." + re.sub(r"[^A-Za-z0-9_.]", "_", name)


def _num(v: float) -> str:
    return repr(float(v)) if not float(v).is_integer() else str(int(v)) if abs(v) < 1e15 \
        else repr(float(v))


def _compu(it: Item, name: str | None = None) -> tuple[str, list[str]]:
    """(conversion name, its COMPU_METHOD / COMPU_VTAB lines)."""
    if it.enum:
        cm = _cm_name(name or it.name)
        vt = cm.replace("CM.", "VT.", 1)
        pairs = " ".join(f"{k} {_q(v)}" for k, v in enumerate(it.enum))
        return cm, [f'/begin COMPU_METHOD {cm} "" TAB_VERB "%d" "" COMPU_TAB_REF {vt} '
                    "/end COMPU_METHOD",
                    f'/begin COMPU_VTAB {vt} "" TAB_VERB {len(it.enum)} {pairs} /end COMPU_VTAB']
    if it.scale == 1.0 and it.offset == 0.0:
        return "NO_COMPU_METHOD", []
    cm = _cm_name(name or it.name)
    return cm, [f"/begin COMPU_METHOD {cm} \"\" LINEAR {_FMT} {_q(it.unit)} "
                f"COEFFS_LINEAR {_num(it.scale)} {_num(it.offset)} /end COMPU_METHOD"]


def _record_layouts() -> list[str]:
    out = []
    for dt, (_, a2l, _) in DTYPES.items():
        out += [f"/begin RECORD_LAYOUT RL.{dt} FNC_VALUES 1 {a2l} ROW_DIR DIRECT "
                "/end RECORD_LAYOUT",
                f"/begin RECORD_LAYOUT RL.{dt}.COL FNC_VALUES 1 {a2l} COLUMN_DIR DIRECT "
                "/end RECORD_LAYOUT"]
    return out


def _axis(it: Item, k: int) -> tuple[str, list[str]]:
    ax = it.axes[k]
    tag = "x" if k == 0 else "y"
    axis_item = Item(f"{it.name}.{tag}", 0, "i32", unit=ax.unit, scale=ax.scale)
    cm, lines = _compu(axis_item)
    lo, hi = ax.x0 * ax.scale, ax.x_last_raw * ax.scale
    text = (f"/begin AXIS_DESCR FIX_AXIS NO_INPUT_QUANTITY {cm} {ax.n} {_num(lo)} {_num(hi)} "
            f"FIX_AXIS_PAR_DIST {ax.x0} {ax.spacing_raw} {ax.n} "
            f"PHYS_UNIT {_q(ax.unit)} /end AXIS_DESCR")
    return text, lines


def _characteristic(it: Item) -> list[str]:
    cm, out = _compu(it)
    layout = f"RL.{it.dtype}"
    extra: list[str] = []
    if it.axes:
        kind = "CURVE" if len(it.axes) == 1 else "MAP"
        layout += ".COL" if kind == "MAP" else ""
        for k in range(len(it.axes)):
            text, lines = _axis(it, k)
            out += lines
            extra.append(text)
    elif it.shape:
        kind = "VAL_BLK"
        extra.append(f"NUMBER {it.shape[0]}" if len(it.shape) == 1
                     else f"MATRIX_DIM {it.shape[1]} {it.shape[0]}")
    else:
        kind = "VALUE"
    if it.unit and not it.axes and cm == "NO_COMPU_METHOD":
        extra.append(f"PHYS_UNIT {_q(it.unit)}")
    if not it.writable:
        extra.append("READ_ONLY")
    desc = f"calibration {it.name}" + (f" ({it.unit})" if it.unit else "")
    out.append(f"/begin CHARACTERISTIC {it.name} {_q(desc)} {kind} 0x{it.address:08X} "
               f"{layout} 0 {cm} {_num(it.lower)} {_num(it.upper)} "
               + " ".join(extra) + " /end CHARACTERISTIC")
    return out


def _measurement(it: Item) -> list[str]:
    a2l = DTYPES[it.dtype][1]
    unit = f" PHYS_UNIT {_q(it.unit)}" if it.unit else ""
    return [f"/begin MEASUREMENT {it.name} {_q(it.comment)} {a2l} NO_COMPU_METHOD 0 0 "
            f"{_num(it.lower)} {_num(it.upper)} ECU_ADDRESS 0x{it.address:08X}{unit} "
            "/end MEASUREMENT"]


def write_a2l(cal: Calibration, cmd_id: int, res_id: int, *,
              addresses: Mapping[str, int] | None = None,
              node: str = "python controller node", notes: Sequence[str] = ()) -> str:
    """The A2L text for a node running calibrations shaped like ``cal``.

    ``addresses``: a characteristic's address as the build of another node (the C
    firmware) has it, instead of the layout's; ``notes`` go into the header comment.
    """
    page, meas = CalibrationPage(cal), MeasurementArea()
    body: list[str] = []
    body += _record_layouts()
    for it in page.items:
        if addresses is not None:
            it = dataclasses.replace(it, address=addresses[it.name])
        body += _characteristic(it)
    for it in meas.items:
        body += _measurement(it)
    ids = (f"XCP on CAN: master CMD 0x{cmd_id:03X}, slave RES/DTO 0x{res_id:03X} "
           "(DBC XCP_CMD/XCP_RES)")
    segments = [
        f"/begin MEMORY_SEGMENT CalPage \"calibration working page (ext 0), reference page "
        f"ext 1\" DATA RAM INTERN 0x{CAL_BASE:08X} 0x{page.size:X} -1 -1 -1 -1 -1 "
        "/end MEMORY_SEGMENT",
        f"/begin MEMORY_SEGMENT Measurements \"last control step\" VARIABLES RAM INTERN "
        f"0x{MEAS_BASE:08X} 0x{meas.size:X} -1 -1 -1 -1 -1 /end MEMORY_SEGMENT",
    ]
    lines = [
        "/* AHS-II controller node, generated by controller/xcp/a2l.py (hil-run a2l). "
        "Do not edit. */",
        f"/* calibration {cal.content_hash}; {ids} */",
        *(f"/* {n} */" for n in notes),
        "ASAP2_VERSION 1 71",
        '/begin PROJECT AHS2 "AHS-II two-mode hybrid energy-management ECU"',
        '/begin HEADER "" VERSION "1" PROJECT_NO AHS2 /end HEADER',
        f'/begin MODULE CTRL {_q(node + "; " + ids)}',
        '/begin MOD_PAR "" ' + " ".join(segments) + " /end MOD_PAR",
        '/begin MOD_COMMON "" BYTE_ORDER MSB_LAST ALIGNMENT_BYTE 1 ALIGNMENT_WORD 1 '
        "ALIGNMENT_LONG 1 ALIGNMENT_FLOAT32_IEEE 1 ALIGNMENT_FLOAT64_IEEE 1 /end MOD_COMMON",
        *_if_data(cmd_id, res_id),
        *body,
        "/end MODULE",
        "/end PROJECT",
        "",
    ]
    return "\n".join(lines)


def _if_data(cmd_id: int, res_id: int) -> list[str]:
    """XCP-on-CAN parameters as a comment block a tool's A2ML-aware reader maps easily.

    A real IF_DATA XCP needs the ASAM A2ML declaration in the file; the parameters are
    given here as a comment so that the file parses without it.
    """
    return [f"/* IF_DATA XCP: PROTOCOL_LAYER 0x0101 MAX_CTO {MAX_CTO} MAX_DTO {MAX_DTO} "
            "BYTE_ORDER_MSB_LAST ADDRESS_GRANULARITY_BYTE; DAQ DYNAMIC, identification "
            f"ABSOLUTE, no timestamps; EVENT 0 {EVENT_NAME.decode()} cycle 100 ms; "
            f"XCP_ON_CAN CAN_ID_MASTER 0x{cmd_id:X} CAN_ID_SLAVE 0x{res_id:X} "
            "MAX_DLC_REQUIRED */"]
