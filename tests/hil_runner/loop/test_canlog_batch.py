"""Batched CAN log output gives the bytes of python-can's writers, frame by frame."""

from __future__ import annotations

import random
from pathlib import Path

import can
import pytest

from hil_runner.loop.canlog import CanLog
from hil_runner.loop.canlog_batch import write_blf_rows, write_candump_rows


def _frames(rng: random.Random, n: int) -> list[can.Message]:
    out = []
    t = 5.0
    for _ in range(n):
        t += rng.choice([0.0, 0.0, 0.1, 0.0004, -0.3])  # equal, later, and a step back
        dlc = 8 if rng.random() < 0.8 else rng.randrange(9)
        ext = rng.random() < 0.1
        out.append(can.Message(
            timestamp=t, arbitration_id=rng.randrange(1 << 29 if ext else 1 << 11),
            is_extended_id=ext, is_rx=rng.random() < 0.8, dlc=dlc,
            data=bytes(rng.randrange(256) for _ in range(dlc)),
        ))
    return out


@pytest.mark.parametrize("container", [None, 700])  # default, and a container every ~14 frames
def test_rows_give_the_writers_bytes(tmp_path: Path, container: int | None) -> None:
    frames = _frames(random.Random(container or 1), 300)
    kw = {} if container is None else {"max_container_size": container}
    ref_blf = can.BLFWriter(tmp_path / "ref.blf", **kw)
    ref_log = can.CanutilsLogWriter(tmp_path / "ref.log", channel="offline")
    for m in frames:
        ref_blf.on_message_received(m)
        ref_log.on_message_received(m)
    blf = can.BLFWriter(tmp_path / "b.blf", **kw)
    log = can.CanutilsLogWriter(tmp_path / "b.log", channel="offline")
    rows = [(m.timestamp, m.arbitration_id, m.is_extended_id, m.is_rx, bytes(m.data))
            for m in frames]
    for i in range(0, len(rows), 37):  # in batches, as the flushes give them
        write_blf_rows(blf, rows[i:i + 37])
        write_candump_rows(log, rows[i:i + 37])
    for w in (ref_blf, ref_log, blf, log):
        w.stop()
    assert (tmp_path / "b.log").read_bytes() == (tmp_path / "ref.log").read_bytes()
    assert (tmp_path / "b.blf").read_bytes() == (tmp_path / "ref.blf").read_bytes()


def test_a_writer_without_the_internals_gets_frames_one_by_one() -> None:
    class Plain:
        def __init__(self) -> None:
            self.got: list[can.Message] = []

        def on_message_received(self, msg: can.Message) -> None:
            self.got.append(msg)

    w = Plain()
    write_blf_rows(w, [(1.5, 0x123, False, True, b"\x01\x02")])  # type: ignore[arg-type]
    assert [(m.timestamp, m.arbitration_id, bytes(m.data), m.dlc) for m in w.got] == [
        (1.5, 0x123, b"\x01\x02", 2)]


def test_mixed_frames_keep_their_order(tmp_path: Path) -> None:
    """Remote frames and frames with a channel of their own go through python-can's writers;
    the plain ones before them are written first."""
    frames = _frames(random.Random(3), 60)
    frames[10] = can.Message(timestamp=6.0, arbitration_id=0x10, is_remote_frame=True, dlc=2,
                             is_extended_id=False)
    frames[30].channel = "can1"
    for name, batched in (("ref", False), ("batched", True)):
        log = CanLog(tmp_path / name, channel="offline", batched=batched, flush_s=3600.0)
        for m in frames:
            log.write(m)
        log.close()
        assert len(log.kept.rows) == len(frames)  # type: ignore[union-attr]
    for f in ("can.log", "can.blf"):
        assert (tmp_path / "batched" / f).read_bytes() == (tmp_path / "ref" / f).read_bytes(), f
