"""``hil-run busload``: bus load of the message set on a 500 kbit/s classic CAN bus."""

from __future__ import annotations

import argparse

from dbc import load_database
from dbc.busload import bus_load

from .files import file_in


def busload_main(args: argparse.Namespace) -> int:
    text = bus_load(load_database()).summary()
    if not args.quiet:
        print(text)
    if args.out is not None:
        file_in(args.out, "busload.txt").write_text(text + "\n", encoding="utf-8")
    return 0
