"""``hil-run a2l --out ahs2.a2l``: the A2L of the Python controller node's XCP memory.

Written from the calibration file (default: the one shipped with the controller) and the
DBC's XCP ids, by the same code that lays out the node's memory (controller/xcp), so the
addresses are the node's own. See docs/xcp.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from controller.calibration import Calibration
from controller.xcp.a2l import write_a2l
from controller.xcp.endpoint import CMD_MESSAGE, RES_MESSAGE
from dbc import load_database

from ..results.atomic import write_text_atomic
from .inputs import InputError


def add_a2l_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``a2l`` to ``hil-run``'s subparsers (its ``func`` is :func:`a2l_main`)."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "a2l", help="write the A2L (ASAM MCD-2 MC) of the Python controller's XCP memory"
    )
    p.add_argument("--out", type=Path, required=True, metavar="FILE.a2l",
                   help="where to write the A2L (written atomically; an existing file is "
                        "replaced)")
    p.add_argument("--calibration", type=Path, default=None,
                   help="calibration TOML (default: the one shipped with the controller)")
    p.add_argument("--dbc", type=Path, default=None, help="DBC with XCP_CMD / XCP_RES "
                   "(default: the packaged one)")
    p.add_argument("--quiet", action="store_true", help="print errors only")
    p.set_defaults(func=a2l_main)
    return p


def a2l_main(args: argparse.Namespace) -> int:
    if args.out.suffix.lower() != ".a2l":
        raise InputError(f"--out {args.out}: an A2L file name ends in .a2l")
    if args.out.is_dir():
        raise InputError(f"--out {args.out}: is a folder, not a file name")
    cal = Calibration.load(args.calibration) if args.calibration else Calibration.load_default()
    db = load_database(args.dbc)
    names = {m.name: m.frame_id for m in db.messages}
    missing = [n for n in (CMD_MESSAGE, RES_MESSAGE) if n not in names]
    if missing:
        raise InputError(f"DBC {args.dbc or 'dbc/ahs2_bench.dbc'}: no message "
                         f"{', '.join(missing)} (the XCP ids)")
    write_text_atomic(args.out, write_a2l(cal, names[CMD_MESSAGE], names[RES_MESSAGE]))
    if not args.quiet:
        print(f"wrote {args.out}")
    return 0
