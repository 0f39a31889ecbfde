"""``hil-run busload``: bus load of the message set on a 500 kbit/s classic CAN bus."""

from __future__ import annotations

from dbc import load_database
from dbc.busload import bus_load


def busload_main() -> int:
    print(bus_load(load_database()).summary())
    return 0
