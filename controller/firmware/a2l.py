"""The firmware build's A2L, its addresses read from the built ECU (``make -C
controller/firmware a2l``; ``python -m controller.firmware.a2l --elf build/ahs2_ecu --out
build/ahs2_ecu.a2l [--calibration FILE] [--dbc FILE]``).

From the ELF's symbol table (``nm``) and its bytes: the C slave's item table
``ahs2_xcp_items`` (each characteristic's offset on the page as the compiler laid out
``ahs2_cal_t``) gives every CHARACTERISTIC's address, and the reference page
``ahs2_cal_reference`` must hold exactly the calibration file's page (so the A2L and the
binary belong together). The link addresses of the page, the item table and the slave's
RAM go into the A2L's header comment. The measurement area is the slave's byte array laid
out by the generated map, so its addresses are the map's. A mismatch is one line, exit 2.
"""

from __future__ import annotations

import argparse
import struct
import subprocess
import sys
from pathlib import Path

from controller.calibration import Calibration, CalibrationError
from controller.xcp.a2l import write_a2l
from controller.xcp.endpoint import CMD_MESSAGE, RES_MESSAGE
from controller.xcp.memory import CAL_BASE, CalibrationPage

#: ahs2_xcp_item_t: const char *name, then offset (u32): the offset is 8 bytes in
ITEM_SIZE, ITEM_OFFSET_AT = 48, 8
SYMBOLS = ("ahs2_cal_reference", "ahs2_xcp_items", "g_xcp")


class A2lBuildError(RuntimeError):
    """The ELF does not fit the calibration or lacks a symbol; the message names which."""


def symbols(elf: Path) -> dict[str, tuple[int, int]]:
    """name -> (address, size) of the symbols the A2L needs, from ``nm -S``."""
    res = subprocess.run(["nm", "-S", "--defined-only", str(elf)], capture_output=True,
                         text=True)
    if res.returncode != 0:
        raise A2lBuildError(f"nm {elf}: {res.stderr.strip()}")
    out = {}
    for line in res.stdout.splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[3] in SYMBOLS:
            out[parts[3]] = (int(parts[0], 16), int(parts[1], 16))
    missing = [s for s in SYMBOLS if s not in out]
    if missing:
        raise A2lBuildError(f"{elf}: no symbol {', '.join(missing)} (built with --xcp "
                            "support? make -C controller/firmware ecu)")
    return out


def read_at(elf: Path, address: int, size: int) -> bytes:
    """``size`` bytes at a link address, from the ELF64 section that holds them."""
    data = elf.read_bytes()
    if data[:5] != b"\x7fELF\x02":
        raise A2lBuildError(f"{elf}: not an ELF64 file")
    shoff, = struct.unpack_from("<Q", data, 0x28)
    shentsize, shnum = struct.unpack_from("<HH", data, 0x3A)
    for k in range(shnum):
        sh_type, _, sh_addr, sh_offset, sh_size = struct.unpack_from(
            "<IQQQQ", data, shoff + k * shentsize + 4)
        if sh_type != 8 and sh_addr <= address and address + size <= sh_addr + sh_size:
            start = sh_offset + address - sh_addr  # 8: NOBITS (.bss) has no bytes in the file
            return data[start:start + size]
    raise A2lBuildError(f"{elf}: no section with file bytes at 0x{address:x}")


def firmware_a2l(elf: Path, cal: Calibration, cmd_id: int, res_id: int) -> str:
    sym = symbols(elf)
    page = CalibrationPage(cal)
    ref_addr, ref_size = sym["ahs2_cal_reference"]
    if ref_size != page.size:
        raise A2lBuildError(f"{elf}: ahs2_cal_reference is {ref_size} bytes, the page of "
                            f"{len(page.items)} items {page.size}")
    if read_at(elf, ref_addr, ref_size) != bytes(page.encode(cal)):
        raise A2lBuildError(f"{elf}: its reference page is not calibration {cal.content_hash} "
                            "(rebuild with CALIBRATION=that file)")
    items_addr, items_size = sym["ahs2_xcp_items"]
    if items_size != ITEM_SIZE * len(page.items):
        raise A2lBuildError(f"{elf}: ahs2_xcp_items has {items_size // ITEM_SIZE} rows, the "
                            f"page {len(page.items)} items")
    table = read_at(elf, items_addr, items_size)
    addresses = {it.name: CAL_BASE + struct.unpack_from("<I", table, k * ITEM_SIZE
                                                        + ITEM_OFFSET_AT)[0]
                 for k, it in enumerate(page.items)}
    notes = [f"addresses from the ELF {elf.name}: {name} at 0x{a:x}, {n} bytes (link address)"
             for name, (a, n) in sorted(sym.items())]
    return write_a2l(cal, cmd_id, res_id, addresses=addresses,
                     node="C firmware ECU (controller/firmware)", notes=notes)


def main(argv: list[str] | None = None) -> int:
    from dbc import load_database

    p = argparse.ArgumentParser(prog="python -m controller.firmware.a2l",
                                description="Write the firmware ECU's A2L from its ELF.")
    p.add_argument("--elf", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--calibration", type=Path, default=None)
    p.add_argument("--dbc", type=Path, default=None)
    a = p.parse_args(argv)
    try:
        cal = Calibration.load(a.calibration) if a.calibration else Calibration.load_default()
        ids = {m.name: m.frame_id for m in load_database(a.dbc).messages}
        text = firmware_a2l(a.elf, cal, ids[CMD_MESSAGE], ids[RES_MESSAGE])
    except (A2lBuildError, CalibrationError, OSError, KeyError) as exc:
        print(f"firmware a2l: {exc}", file=sys.stderr)
        return 2
    tmp = a.out.with_suffix(a.out.suffix + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(a.out)
    print(f"firmware a2l: wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
