"""Batched CAN log output: the bytes python-can's BLF and candump writers give, per batch.

python-can's writers spend several microseconds of Python per frame (channel lookup,
flag tests, three struct packs, an f-string). For plain classic data frames (no channel
of their own, not remote/error/FD, DLC = data length) those steps are constants, so a
batch is formatted here with one precompiled struct per BLF object and one join per
candump batch, reproducing the writers' code path for exactly those frames (start and
stop timestamps, container flushes at the same object, candump's timestamp rule).
A writer without the internals used here gets the frames one by one, as before.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import can
from can.io import blf

#: (timestamp, arbitration id, extended, rx, data) of one plain frame (its DLC is the data's
#: length): the rows :class:`~hil_runner.results.mdf.Frames` keeps
Row = tuple[float, int, bool, bool, bytes]

_HEADER_SIZE = blf.OBJ_HEADER_BASE_STRUCT.size + blf.OBJ_HEADER_V1_STRUCT.size
#: base header + v1 header + CAN_MESSAGE body, as BLFWriter packs them one after another
_OBJECT = struct.Struct("<" + "".join(
    st.format.lstrip("<")
    for st in (blf.OBJ_HEADER_BASE_STRUCT, blf.OBJ_HEADER_V1_STRUCT, blf.CAN_MSG_STRUCT)
))
_BLF_INTERNALS = ("_buffer", "_buffer_size", "_flush", "max_container_size", "start_timestamp",
                  "stop_timestamp", "object_count", "channel")


def _as_message(row: Row) -> can.Message:
    ts, fid, ext, rx, data = row
    return can.Message(timestamp=ts, arbitration_id=fid, is_extended_id=ext, is_rx=rx,
                       data=data, dlc=len(data))


def write_blf_rows(writer: can.BLFWriter, rows: Sequence[Row]) -> None:
    """``writer.on_message_received`` for each row, with the per-frame work precomputed."""
    if not all(hasattr(writer, a) for a in _BLF_INTERNALS):
        for row in rows:
            writer.on_message_received(_as_message(row))
        return
    w: object = writer
    pack = _OBJECT.pack
    channel = writer.channel
    max_size = writer.max_container_size
    obj_size = _HEADER_SIZE + blf.CAN_MSG_STRUCT.size
    ext_flag, dir_flag = blf.CAN_MSG_EXT, blf.DIR
    kind, one_ns = blf.CAN_MESSAGE, blf.TIME_ONE_NANS
    # the writer's state in locals, written back before each container flush and at the end
    buf = w._buffer  # type: ignore[attr-defined]
    size = w._buffer_size  # type: ignore[attr-defined]
    start = w.start_timestamp  # type: ignore[attr-defined]
    count = w.object_count  # type: ignore[attr-defined]
    for ts, fid, ext, rx, data in rows:
        if start is None:
            start = w.start_timestamp = int(ts * 1000) / 1000  # type: ignore[attr-defined]
        t = int((ts - start) * 1e9)
        buf.append(pack(b"LOBJ", _HEADER_SIZE, 1, obj_size, kind, one_ns, 0, 0, max(t, 0),
                        channel, 0 if rx else dir_flag, len(data), fid | ext_flag if ext else fid,
                        data))
        size += obj_size
        count += 1
        if size >= max_size:
            w._buffer_size, w.object_count, w.stop_timestamp = size, count, ts  # type: ignore[attr-defined]
            w._flush()  # type: ignore[attr-defined]
            buf, size = w._buffer, w._buffer_size  # type: ignore[attr-defined]
    w._buffer_size, w.object_count = size, count  # type: ignore[attr-defined]
    if rows:
        w.stop_timestamp = rows[-1][0]  # type: ignore[attr-defined]


def write_candump_rows(writer: can.CanutilsLogWriter, rows: Sequence[Row]) -> None:
    """``writer.on_message_received`` for each row, as one write."""
    channel = writer.channel
    if isinstance(channel, int) or (isinstance(channel, str) and channel.isdigit()):
        channel = f"can{channel}"
    if writer.last_timestamp is None:
        writer.last_timestamp = rows[0][0] or 0.0
    first = writer.last_timestamp  # python-can keeps the first frame's time only
    out: list[str] = []
    add = out.append
    # each (id, extended, direction)'s text around the data, made once per batch: a run
    # sends a handful of ids
    parts: dict[tuple[int, bool, bool], tuple[str, str]] = {}
    for ts, fid, ext, rx, data in rows:
        around = parts.get((fid, ext, rx))
        if around is None:
            ident = f"{fid:08X}" if ext else f"{fid:03X}"
            around = parts[(fid, ext, rx)] = (f") {channel} {ident}#", " R\n" if rx else " T\n")
        add(f"({first if ts < first else ts:f}{around[0]}{data.hex().upper()}{around[1]}")
    writer.file.write("".join(out))
