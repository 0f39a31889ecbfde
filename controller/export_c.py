"""Write a calibration as a C header an integer-only ECU can compile.

Every table becomes a ``static const int16_t`` / ``uint16_t`` array with ``#define``s for its
scale, offset and each axis' x0 / shift / n / unit scale, plus a ``static inline`` lookup
function per table that does exactly the integer arithmetic of
:meth:`controller.tables.Table1D.lookup_int` / :meth:`~controller.tables.Table2D.lookup_int`
(the header's reference interpolation; a test compiles it with gcc and compares). The
constants (gear ratios, limits, switch thresholds, Table 2, ECMS factors and grid, ecms-free
gains) follow as
``#define``s and arrays with their units.
"""

from __future__ import annotations

import dataclasses
import re
from typing import Any

from .calibration import Calibration
from .tables import Axis, Table1D, Table2D
from .xcp.memory import CAL_BASE, CalibrationPage, _value

PREFIX = "AHS2"

_REFERENCE = """\
/* ---- reference integer interpolation (same arithmetic as controller/tables.py) ----
 * Axis: breakpoint i is at x0 + i * 2^shift counts. Locate clamps below the first and
 * above the last breakpoint; f is the upper point's weight in 0 .. 2^shift.
 * lerp biases int16 operands by 32768 so that every operand is unsigned and the right
 * shift is an unsigned (well-defined) shift; with shift <= 15 all fits in 32 bits.
 */
static inline void ahs2_locate(int32_t x, int32_t x0, uint32_t shift, uint32_t n,
                               uint32_t *i, uint32_t *f)
{
    uint32_t top = (n - 1u) << shift;
    uint32_t d = 0u;
    if (x > x0) {
        d = (uint32_t)x - (uint32_t)x0;   /* exact: 0 < x - x0 < 2^32 */
        if (d > top) {
            d = top;
        }
    }
    *i = d >> shift;
    if (*i > n - 2u) {
        *i = n - 2u;
    }
    *f = d - (*i << shift);
}

static inline int32_t ahs2_lerp(int32_t a, int32_t b, uint32_t f, uint32_t shift, int32_t bias)
{
    uint32_t w = (uint32_t)(a + bias) * ((1u << shift) - f)
               + (uint32_t)(b + bias) * f + ((1u << shift) >> 1);
    return (int32_t)(w >> shift) - bias;
}
"""


def _c_float(v: float) -> str:
    r = repr(float(v))
    if "e" not in r and "." not in r and "inf" not in r and "nan" not in r:
        r += ".0"
    return f"({r})"


def _ident(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9]", "_", name).upper()


def c_name(table: str) -> str:
    """C identifier of a table's array; its lookup function is ``<c_name>_lookup``."""
    return "ahs2_" + re.sub(r"[^A-Za-z0-9]", "_", table).lower()


def _ctype(dtype: str) -> str:
    return {"int16": "int16_t", "uint16": "uint16_t"}[dtype]


def _axis_defines(tag: str, ax: Axis) -> list[str]:
    return [
        f"/* {tag}: {ax.quantity}, one count = {ax.scale!r} {ax.unit}, breakpoints "
        f"{ax.x_min:g} .. {ax.x_max:g} {ax.unit} every {ax.spacing_raw * ax.scale:g} {ax.unit} */",
        f"#define {tag}_SCALE {_c_float(ax.scale)}",
        f"#define {tag}_X0 ({ax.x0})",
        f"#define {tag}_SHIFT ({ax.shift}u)",
        f"#define {tag}_N ({ax.n}u)",
    ]


def _rows(values: list[int], per_line: int = 12, indent: str = "    ") -> list[str]:
    return [indent + ", ".join(str(v) for v in values[k:k + per_line]) + ","
            for k in range(0, len(values), per_line)]


def _table_1d(name: str, t: Table1D) -> list[str]:
    tag = f"{PREFIX}_{_ident(name)}"
    ct = _ctype(t.dtype)
    arr = c_name(name)
    out = [f"/* ---- {arr}: {t.unit} = raw * {t.scale!r} + {t.offset!r} */",
           f"#define {tag}_SCALE {_c_float(t.scale)}",
           f"#define {tag}_OFFSET {_c_float(t.offset)}",
           f"#define {tag}_BIAS ({t.bias})"]
    out += _axis_defines(f"{tag}_X", t.x)
    out.append(f"static const {ct} {arr}[{tag}_X_N] = {{")
    out += _rows(list(t.raw))
    out.append("};")
    out += [f"static inline int32_t {arr}_lookup(int32_t x)",
            "{",
            "    uint32_t i, f;",
            f"    ahs2_locate(x, {tag}_X_X0, {tag}_X_SHIFT, {tag}_X_N, &i, &f);",
            f"    return ahs2_lerp({arr}[i], {arr}[i + 1u], f, {tag}_X_SHIFT, {tag}_BIAS);",
            "}", ""]
    return out


def _table_2d(name: str, t: Table2D) -> list[str]:
    tag = f"{PREFIX}_{_ident(name)}"
    ct = _ctype(t.dtype)
    arr = c_name(name)
    out = [f"/* ---- {arr}: {t.unit} = raw * {t.scale!r} + {t.offset!r}; {arr}[ix][iy] */",
           f"#define {tag}_SCALE {_c_float(t.scale)}",
           f"#define {tag}_OFFSET {_c_float(t.offset)}",
           f"#define {tag}_BIAS ({t.bias})"]
    out += _axis_defines(f"{tag}_X", t.x)
    out += _axis_defines(f"{tag}_Y", t.y)
    out.append(f"static const {ct} {arr}[{tag}_X_N][{tag}_Y_N] = {{")
    for row in t.raw:
        out.append("    {")
        out += _rows(list(row), indent="        ")
        out.append("    },")
    out.append("};")
    out += [f"static inline int32_t {arr}_lookup(int32_t x, int32_t y)",
            "{",
            "    uint32_t i, fx, j, fy;",
            "    int32_t z0, z1;",
            f"    ahs2_locate(x, {tag}_X_X0, {tag}_X_SHIFT, {tag}_X_N, &i, &fx);",
            f"    ahs2_locate(y, {tag}_Y_X0, {tag}_Y_SHIFT, {tag}_Y_N, &j, &fy);",
            f"    z0 = ahs2_lerp({arr}[i][j], {arr}[i + 1u][j], fx, {tag}_X_SHIFT, {tag}_BIAS);",
            f"    z1 = ahs2_lerp({arr}[i][j + 1u], {arr}[i + 1u][j + 1u], fx, {tag}_X_SHIFT,"
            f" {tag}_BIAS);",
            f"    return ahs2_lerp(z0, z1, fy, {tag}_Y_SHIFT, {tag}_BIAS);",
            "}", ""]
    return out


def _constants(cal: Calibration) -> list[str]:
    out = ["/* ---- constants (units in the names; see docs/controller.md) */",
           f"#define {PREFIX}_CONTROL_PERIOD_S {_c_float(cal.control_period_s)}"]
    for sec in ("powertrain", "limits", "switch", "mode", "ecms", "aecms", "ecms_free"):
        obj = getattr(cal, sec)
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            name = f"{PREFIX}_{sec.upper()}_{_ident(f.name)}"
            if isinstance(v, bool):
                out.append(f"#define {name} ({int(v)})")
            elif isinstance(v, int):
                out.append(f"#define {name} ({v})")
            else:
                out.append(f"#define {name} {_c_float(v)}")
    out.append(f"#define {PREFIX}_POWERTRAIN_SYNC_RATIO {_c_float(cal.powertrain.sync_ratio)}")
    out.append(f"#define {PREFIX}_ECMS_CANDIDATE_COUNT ({cal.ecms.candidate_count})")
    fg = cal.fixed_gears
    out += ["", "/* fixed gears FG1..FG4 (modes 3..6); arrays indexed 0..3 */",
            f"#define {PREFIX}_FIXED_GEARS_ENABLED ({int(fg.enabled)})"]
    for f in dataclasses.fields(fg):
        v = getattr(fg, f.name)
        name = f"{PREFIX}_FIXED_GEARS_{_ident(f.name)}"
        if isinstance(v, tuple):
            if isinstance(v[0], int):
                out.append(f"static const int32_t ahs2_fixed_gears_{f.name}[4] = {{"
                           + ", ".join(str(x) for x in v) + "};")
            else:
                out.append(f"static const double ahs2_fixed_gears_{f.name}[4] = {{"
                           + ", ".join(_c_float(x) for x in v) + "};")
        elif not isinstance(v, bool):
            out.append(f"#define {name} {_c_float(v)}")
    rb = cal.rb
    rows, cols = len(rb.torque_edges_nm) + 1, len(rb.soc_edges) + 1
    # Table 2 as double, the type the Python controller compares in: a float 0.4f edge is
    # 6e-9 above 0.4, so a CAN SOC of exactly 0.4 would fall into the other band.
    out += ["", "/* Table 2 (rule-based): bands include the lower edge, exclude the upper one */",
            f"#define {PREFIX}_RB_ROWS ({rows})", f"#define {PREFIX}_RB_COLS ({cols})",
            f"/* rb.band_reading = {rb.band_reading}: band torque = scale * out_torque_req */",
            f"#define {PREFIX}_RB_BAND_TORQUE_SCALE {_c_float(cal.rb_band_scale)}",
            f"static const double ahs2_rb_torque_edges_nm[{rows - 1}] = {{"
            + ", ".join(_c_float(v) for v in rb.torque_edges_nm) + "};",
            f"static const double ahs2_rb_soc_edges[{cols - 1}] = {{"
            + ", ".join(_c_float(v) for v in rb.soc_edges) + "};"]
    for name, tab in (("engine_torque_nm", rb.engine_torque_nm),
                      ("engine_speed_rpm", rb.engine_speed_rpm)):
        out.append(f"static const double ahs2_rb_{name}[{rows}][{cols}] = {{")
        out += ["    {" + ", ".join(_c_float(v) for v in row) + "}," for row in tab]
        out.append("};")
    return out


def export_c_header(cal: Calibration) -> str:
    """The calibration as one self-contained C99 header (string)."""
    guard = f"{PREFIX}_CALIBRATION_H"
    lines = [
        "/* AHS-II ECU calibration, generated by controller/export_c.py. Do not edit. */",
        f"/* content hash {cal.content_hash} */",
        f"#ifndef {guard}",
        f"#define {guard}",
        "",
        "#include <stdint.h>",
        "",
        f"#define {PREFIX}_CAL_VERSION ({cal.version})",
        f"#define {PREFIX}_CAL_CRC32 (0x{cal.hash:08x}u)",
        "",
        _REFERENCE,
    ]
    for name, t in cal.tables.items():
        lines += _table_2d(name, t) if isinstance(t, Table2D) else _table_1d(name, t)
    lines += _constants(cal)
    lines += ["", f"#endif /* {guard} */", ""]
    return "\n".join(lines)


# ---------------------------------------------------------------- the calibration page (XCP)
_C_TYPES = {"f64": "double", "i32": "int32_t", "u8": "uint8_t", "i16": "int16_t",
            "u16": "uint16_t"}
#: page fields the C core sizes its arrays by: on the page (same layout as Python), read
#: from the compiled header, so the XCP slave refuses a change to them
STRUCTURAL = frozenset({"ecms.speed_count", "ecms.torque_count"})


def page_field(name: str) -> str:
    """The ``ahs2_cal_t`` member of a page item (``ecms.s_dis`` -> ``ecms_s_dis``)."""
    return re.sub(r"[^A-Za-z0-9]", "_", name).lower()


def _page_value(it: Any, v: Any) -> str:
    if it.enum:
        return str(it.enum.index(v))
    if isinstance(v, tuple):
        return "{" + ", ".join(_page_value(it, x) for x in v) + "}"
    if it.dtype == "f64":
        return _c_float(v)
    return str(int(v))


def _page_macro(name: str, cal: Calibration) -> str | None:
    """The header's name for a page item's value (a macro or an array), None if it has none."""
    if name.startswith("tables."):
        return c_name(name.split(".", 1)[1])
    if name in STRUCTURAL or name == "rb.band_reading":
        return None
    if "." not in name:
        return f"{PREFIX}_{_ident(name)}"
    sec, field = name.split(".", 1)
    v = getattr(getattr(cal, sec), field)
    if isinstance(v, tuple):
        return f"ahs2_{sec}_{field}"
    return f"{PREFIX}_{sec.upper()}_{_ident(field)}"


def _page_lookups(cal: Calibration) -> list[str]:
    """Each table's lookup again, on the page's array (the macro names it)."""
    out: list[str] = []
    for name, t in cal.tables.items():
        body = _table_2d(name, t) if isinstance(t, Table2D) else _table_1d(name, t)
        start = next(k for k, ln in enumerate(body) if ln.startswith("static inline"))
        fn = body[start:]
        fn[0] = fn[0].replace(f"{c_name(name)}_lookup", f"ahs2_page_{name}_lookup")
        out += fn
        out.append(f"#define {c_name(name)}_lookup ahs2_page_{name}_lookup")
    return out


def export_c_page_header(cal: Calibration) -> str:
    """``ahs2_cal_page.h``: the calibration as one struct laid out as the XCP page.

    Every member sits at the offset :mod:`controller.xcp.memory` gives it (the compiler
    checks each), so the XCP slave serves the struct's bytes as the page of docs/xcp.md.
    ``AHS2_CAL_REFERENCE_INIT`` initialises the reference page. A file that defines
    ``AHS2_CAL`` (an lvalue of type ``ahs2_cal_t``) before including this one reads every
    calibration value, array and table lookup of ``ahs2_cal.h`` from it instead of the
    compiled constants; only the axes and the array sizes stay compiled in.
    """
    page = CalibrationPage(cal)
    guard = f"{PREFIX}_CAL_PAGE_H"
    members, asserts, init, redefs = [], [], [], []
    at = 0
    for it in page.items:
        off = it.address - CAL_BASE
        if off > at:
            members.append(f"    uint8_t pad_{at:04x}[{off - at}];")
        dims = "".join(f"[{n}]" for n in it.shape)
        field = page_field(it.name)
        members.append(f"    {_C_TYPES[it.dtype]} {field}{dims}; /* {it.name} */")
        asserts.append(f"_Static_assert(offsetof(ahs2_cal_t, {field}) == 0x{off:x}u, "
                       f"\"{it.name}\");")
        init.append(f"    .{field} = {_page_value(it, _value(cal, it.name))}, \\")
        at = off + it.size
        macro = _page_macro(it.name, cal)
        if macro is not None:
            redefs += [f"#undef {macro}", f"#define {macro} (AHS2_CAL.{field})"]
    if page.size > at:
        members.append(f"    uint8_t pad_{at:04x}[{page.size - at}];")
    lines = [
        "/* AHS-II calibration page, generated by controller/export_c.py. Do not edit. */",
        f"#ifndef {guard}", f"#define {guard}", "", "#include <stddef.h>", "#include <stdint.h>",
        "", '#include "ahs2_cal.h"', "",
        f"#define {PREFIX}_CAL_PAGE_SIZE ({page.size}u)",
        "typedef struct ahs2_cal {", *members, "} ahs2_cal_t;",
        f"_Static_assert(sizeof(ahs2_cal_t) == {page.size}u, \"page size\");", *asserts, "",
        f"#define {PREFIX}_CAL_REFERENCE_INIT {{ \\", *init, "}", "",
        "#ifdef AHS2_CAL",
        "/* derived values, computed as controller/calibration.py does */",
        f"#undef {PREFIX}_POWERTRAIN_SYNC_RATIO",
        f"#define {PREFIX}_POWERTRAIN_SYNC_RATIO ((1.0 - AHS2_CAL.powertrain_i1) "
        "* (1.0 + AHS2_CAL.powertrain_i2) / AHS2_CAL.powertrain_i2)",
        f"#undef {PREFIX}_RB_BAND_TORQUE_SCALE",
        f"#define {PREFIX}_RB_BAND_TORQUE_SCALE ((AHS2_CAL.rb_band_reading == 1u) "
        "? AHS2_CAL.powertrain_final_drive : 1.0)",
        *redefs, *_page_lookups(cal), "#endif /* AHS2_CAL */", "",
        f"#endif /* {guard} */", "",
    ]
    return "\n".join(lines)
