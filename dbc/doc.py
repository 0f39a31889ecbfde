"""Markdown tables for docs/can.md, generated from the DBC (a test keeps the page in sync).

``python -m dbc.doc`` prints them.
"""

from __future__ import annotations

from .busload import bus_load
from .codec import Codec

__all__ = ["bus_load_table", "data_id_table", "message_table", "signal_table"]


def _num(x: float | None) -> str:
    return "" if x is None else f"{x:.12g}"


def message_table(codec: Codec) -> str:
    rows = [
        "| id | message | sender | cycle | receivers | comment |",
        "|---|---|---|---|---|---|",
    ]
    for name in sorted(codec.message_names, key=codec.frame_id):
        m = codec.db.get_message_by_name(name)
        ct = codec.cycle_time_s(name)
        cycle = "event" if ct is None else f"{ct * 1000:g} ms"
        receivers = sorted({r for s in m.signals for r in s.receivers})
        rows.append(
            f"| 0x{m.frame_id:03X} | {name} | {', '.join(m.senders)} | {cycle} | "
            f"{', '.join(receivers)} | {m.comment or ''} |"
        )
    return "\n".join(rows)


def signal_table(codec: Codec) -> str:
    rows = [
        "| message | signal | bits | factor | offset | min | max | unit | comment |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name in sorted(codec.message_names, key=codec.frame_id):
        m = codec.db.get_message_by_name(name)
        for s in m.signals:
            sign = "-" if s.is_signed else "+"
            rows.append(
                f"| {name} | {s.name} | {s.start}\\|{s.length}@1{sign} | {_num(s.scale)} | "
                f"{_num(s.offset)} | {_num(s.minimum)} | {_num(s.maximum)} | {s.unit or ''} | "
                f"{s.comment or ''} |"
            )
    return "\n".join(rows)


def data_id_table(codec: Codec) -> str:
    rows = [
        "| id | message | DataIDList[0..15] (hex) |",
        "|---|---|---|",
    ]
    for name in sorted(codec.message_names, key=codec.frame_id):
        ids = codec.data_id_list(name)
        rows.append(f"| 0x{codec.frame_id(name):03X} | {name} | `{ids.hex(' ')}` |")
    return "\n".join(rows)


def bus_load_table(codec: Codec, bitrate: int = 500_000) -> str:
    load = bus_load(codec.db, None, bitrate)
    rows = [
        "| id | message | data bytes | bits worst case | bits no stuffing | period | bit/s |",
        "|---|---|---|---|---|---|---|",
    ]
    for f in load.frames:
        per = "event" if f.period_s is None else f"{f.period_s * 1000:g} ms"
        rows.append(
            f"| 0x{f.frame_id:03X} | {f.name} | {f.data_len} | {f.bits} | {f.bits_no_stuffing} "
            f"| {per} | {f.bits_per_s:g} |"
        )
    rows.append(
        f"| | **cyclic total** | | {load.burst_bits} | | | {load.bits_per_s:g} |"
    )
    return "\n".join(rows) + "\n\n" + load.summary() + "."


def main() -> None:
    codec = Codec()
    for block in (message_table, signal_table, data_id_table, bus_load_table):
        print(block(codec), end="\n\n")


if __name__ == "__main__":
    main()
