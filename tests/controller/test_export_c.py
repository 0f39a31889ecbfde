"""The C header compiles (strict flags) and its lookups equal the Python integer lookups."""

from __future__ import annotations

import dataclasses
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from controller.calibration import Calibration
from controller.export_c import c_name, export_c_header
from controller.tables import Table2D

GCC = shutil.which("gcc")


def test_header_text_has_every_table_and_constant(cal: Calibration) -> None:
    h = export_c_header(cal)
    for name, t in cal.tables.items():
        ctype = "int16_t" if t.dtype == "int16" else "uint16_t"
        assert f"static const {ctype} {c_name(name)}[" in h
        assert f"{c_name(name)}_lookup(" in h
    assert "#define AHS2_ECMS_S_DIS" in h and "#define AHS2_POWERTRAIN_I1 (0.4)" in h
    assert f"#define AHS2_CAL_CRC32 (0x{cal.hash:08x}u)" in h
    assert "ahs2_rb_engine_torque_nm[11][3]" in h
    assert "#define AHS2_RB_BAND_TORQUE_SCALE (1.0)" in h
    for f in dataclasses.fields(cal.ecms_free):  # every ecms-free value, at its value
        v = float(getattr(cal.ecms_free, f.name))
        assert f"#define AHS2_ECMS_FREE_{f.name.upper()} ({v!r})" in h


def test_wheel_band_reading_scales_the_band_torque_by_the_final_drive(cal: Calibration) -> None:
    wheel = dataclasses.replace(cal, rb=dataclasses.replace(cal.rb, band_reading="wheel"))
    h = export_c_header(wheel)
    assert f"#define AHS2_RB_BAND_TORQUE_SCALE ({cal.powertrain.final_drive!r})" in h
    assert "rb.band_reading = wheel" in h


@pytest.mark.skipif(GCC is None, reason="gcc not installed")
def test_header_compiles_and_matches_python(cal: Calibration, tmp_path: Path) -> None:
    (tmp_path / "ahs2_cal.h").write_text(export_c_header(cal), encoding="utf-8")
    rng = np.random.default_rng(5)
    cases: list[tuple[str, list[int]]] = []
    for name, t in cal.tables.items():
        axes = [t.x, t.y] if isinstance(t, Table2D) else [t.x]
        for _ in range(200):
            args = [int(rng.integers(a.x0 - 2 * a.spacing_raw, a.x_last_raw + 2 * a.spacing_raw))
                    for a in axes]
            cases.append((name, args))
        # exact breakpoints and the extremes of int32
        cases.append((name, [a.x0 for a in axes]))
        cases.append((name, [a.x_last_raw for a in axes]))
        cases.append((name, [-(2**31) for _ in axes]))
        cases.append((name, [2**31 - 1 for _ in axes]))
    def c_int(v: int) -> str:
        return "(-2147483647 - 1)" if v == -(2**31) else str(v)

    lines = [f'    printf("%ld\\n", (long){c_name(n)}_lookup({", ".join(map(c_int, a))}));'
             for n, a in cases]
    (tmp_path / "main.c").write_text(
        "#include <stdio.h>\n#include \"ahs2_cal.h\"\nint main(void)\n{\n" + "\n".join(lines)
        + "\n    return 0;\n}\n", encoding="utf-8")
    exe = tmp_path / "lookup"
    cc = subprocess.run([GCC, "-std=c99", "-O2", "-Wall", "-Wextra", "-Wconversion",
                         "-Wsign-conversion", "-pedantic", "-Werror", "-o", str(exe),
                         str(tmp_path / "main.c")], capture_output=True, text=True)
    assert cc.returncode == 0, cc.stderr
    out = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout.split()
    tables = dict(cal.tables.items())
    expect = [tables[n].lookup_int(*a) for n, a in cases]
    assert [int(v) for v in out] == expect
