"""The ECU binary's exit line with --xcp is JSON with the C slave's change record (CI stage 2
reads it with scripts/xcp_record_check.py): platform_linux.c's printer, compiled into a
harness, after two DOWNLOADs (one accepted, one refused)."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path

from firmware_build import FIRMWARE, build_firmware, need_toolchain

from controller.calibration import Calibration
from controller.xcp.memory import CalibrationPage

ROOT = FIRMWARE.parents[1]


def _downloads(value: float, at: int) -> list[bytes]:
    data = struct.pack("<d", value)
    return [bytes([0xF6, 0, 0, 0, *struct.pack("<I", at)]),
            bytes([0xF0, 6, *data[:6]]), bytes([0xF0, 2, *data[6:], 0, 0, 0, 0])]


def test_the_exit_line_is_json_with_the_change_record(tmp_path: Path) -> None:
    need_toolchain()
    build_firmware("lib")  # the generated headers and codec
    addr = {it.name: it.address for it in CalibrationPage(Calibration.load_default()).items}
    first = [bytes([0xFF, 0])] + _downloads(1.4, addr["ecms.s_dis"])
    second = _downloads(float("nan"), addr["ecms.s_chg"])

    def c_frames(frames: list[bytes]) -> str:
        return "\n".join("    { static const uint8_t c[8] = {" + ", ".join(map(str, f.ljust(
            8, b"\0"))) + "}; uint8_t r[8]; (void)ahs2_xcp_on_command(&g_xcp, c, 8u, r); }"
            for f in frames)

    harness = tmp_path / "exit_line.c"
    harness.write_text(f"""#define main ecu_main
#include "platform_linux.c"
#undef main
int main(void)
{{
    ahs2_node_t n;
    ahs2_node_init(&n, AHS2_STRATEGY_ECMS, 0u, 0u, 1000000u, NULL, NULL);
    ahs2_xcp_init(&g_xcp, "exit line test");
    ahs2_node_attach_xcp(&n, &g_xcp);
{c_frames(first)}
    (void)ahs2_xcp_commit(&g_xcp, 7);
{c_frames(second)}
    (void)ahs2_xcp_commit(&g_xcp, 9);
    print_counters(&n, "ecms");
    return 0;
}}
""")
    exe = tmp_path / "exit_line"
    src = FIRMWARE / "src"
    gen = FIRMWARE / "build" / "gen"
    cc = subprocess.run(["gcc", "-std=c11", "-O1", "-Wall", "-Wextra", "-Werror", f"-I{src}",
                         f"-I{gen}", "-o", str(exe), str(harness),
                         *(str(src / f) for f in ("ahs2_core.c", "ahs2_e2e.c", "ahs2_node.c",
                                                  "ahs2_xcp.c")),
                         str(gen / "ahs2_bench.c"), "-lm"], capture_output=True, text=True)
    assert cc.returncode == 0, cc.stderr[-3000:]
    err = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stderr
    line = next(ln for ln in err.splitlines() if ln.startswith("controller: counters "))
    xcp = json.loads(line[len("controller: counters "):])["xcp"]
    cal = Calibration.load_default()
    (ok, bad) = xcp["calibration_changes"]
    assert ok == {"step": 7, "characteristic": "ecms.s_dis", "old": cal.ecms.s_dis, "new": 1.4}
    assert bad["step"] == 9 and bad["characteristic"] == "ecms.s_chg" and "rejected" in bad
    assert bad["new"] != bad["new"]  # NaN, written so that json reads it back
    assert xcp["commands"] == 7 and xcp["calibration_hash"] != f"{cal.hash:08x}"
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "xcp_record_check.py"),
                          str(_log(tmp_path, err)), "ecms.s_dis=1.4"], capture_output=True,
                         text=True)
    assert res.returncode == 0, res.stdout


def _log(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "ecu.log"
    p.write_text(text)
    return p
