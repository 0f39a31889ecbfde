"""Every run's CAN traffic, written with python-can's own writers.

Two files per run: ``can.blf`` (Vector BLF, opens in CANalyzer/CANoe and replays
with python-can) and ``can.log`` (candump format, for can-utils' canplayer). The frames
are also kept in memory (``kept``) for the bus logging of ``run.mf4``, written at the end.
The candump file is flushed at least every ``flush_s`` seconds (and on close), so
a run that dies -- controller crash, Ctrl-C, SIGTERM, a bug -- keeps its traffic so
far; the BLF writer is closed in the runner's ``finally``.

Plain classic data frames are formatted in batches at each flush (:mod:`.canlog_batch`:
the same bytes python-can's writers give, without their per-frame Python overhead);
any other frame first drains the batch and then goes through python-can's writers.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from pathlib import Path

import can

from ..results.mdf import Frames
from .canlog_batch import write_blf_rows, write_candump_rows

FLUSH_S = 0.5
#: zlib level of can.blf's containers: python-can's default (6) spends 0.21 s compressing an
#: FTP-75 run's 112 440 frames into 1.01 MB, level 1 0.15 s into 1.05 MB (the same frames)
BLF_COMPRESSION_LEVEL = 1
#: on a bus the pending frames are formatted at a step boundary once this many wait
#: (about 40 steps: a fraction of a millisecond, never inside a step's exchange)
DRAIN_FRAMES = 256


class CanLog:
    def __init__(
        self, directory: Path | None, *, flush_s: float = FLUSH_S, channel: str = "vcan0",
        batched: bool = True, flush_in_write: bool = True,
    ) -> None:
        """``channel``: the interface name candump shows (vcan0, loopback, offline, can0).
        ``batched`` False: every frame through python-can's writers at once (the reference).
        ``flush_in_write`` False (bus runs): batches are formatted and files flushed only
        in :meth:`between_steps`, so a step's exchange never waits for them."""
        self._writers: list[can.Listener] = []
        self._text: can.CanutilsLogWriter | None = None
        self.kept: Frames | None = None
        if directory is not None:
            self.kept = Frames()
            directory.mkdir(parents=True, exist_ok=True)
            self._text = can.CanutilsLogWriter(directory / "can.log", channel=channel)
            self._writers = [can.BLFWriter(directory / "can.blf",
                                           compression_level=BLF_COMPRESSION_LEVEL), self._text]
        self.frames = 0
        self._flush_s = flush_s
        self._last_flush = time.monotonic()
        self._on_flush: list[Callable[[], None]] = []
        self._blf: can.BLFWriter | None = None
        if self._writers:
            self._blf = self._writers[0]  # type: ignore[assignment]
        #: ``kept.rows[_start:]``: plain frames not yet handed to the writers (at the next
        #: flush); any other frame is written at once, so these are always the newest rows
        self._start = 0
        self.batched = batched
        self._flush_in_write = flush_in_write

    @property
    def pending(self) -> int:
        """Frames kept but not yet handed to the writers."""
        return 0 if self.kept is None else len(self.kept.rows) - self._start

    def on_flush(self, fn: Callable[[], None]) -> None:
        """Also call ``fn`` whenever the candump file is flushed (e.g. the time series)."""
        self._on_flush.append(fn)

    def write(self, msg: can.Message) -> None:
        self.frames += 1
        if self.kept is None:
            return  # no folder: nothing is written (and no writers to feed)
        data = bytes(msg.data)
        ts = msg.timestamp
        rows = self.kept.rows
        row = (ts, msg.arbitration_id, msg.is_extended_id, msg.is_rx, data)
        if (self.batched and msg.channel is None and msg.dlc == len(data) <= 8
                and type(ts) is float and not (
                    msg.is_remote_frame or msg.is_error_frame or msg.is_fd)):
            rows.append(row)
        else:
            self._drain()
            rows.append(row)
            self._start = len(rows)
            for w in self._writers:
                w.on_message_received(msg)
        if self._flush_in_write:
            self.flush_if_due()

    def write_plain(self, msg: can.Message) -> None:
        """:meth:`write` of a frame the caller has checked: no channel, not remote, error or
        FD, DLC = data length, a float timestamp. The same rows, without those tests and
        without the flush check: the caller calls :meth:`flush_if_due` (once a step)."""
        if self.kept is None or not self.batched:
            self.write(msg)
            return
        self.frames += 1
        self.kept.rows.append((msg.timestamp, msg.arbitration_id, msg.is_extended_id, msg.is_rx,
                               bytes(msg.data)))

    def between_steps(self) -> None:
        """A step boundary on a bus: format a batch once enough frames wait, flush on time."""
        if self.pending >= DRAIN_FRAMES:
            self._drain()
        self.flush_if_due()

    def flush_if_due(self) -> None:
        """Flush when the last flush is ``flush_s`` ago or more."""
        if self._text is not None:
            now = time.monotonic()
            if now - self._last_flush >= self._flush_s:
                self.flush()
                self._last_flush = now

    def _drain(self) -> None:
        """Hand the pending plain frames to the writers, in order."""
        if self._text is None or self._blf is None or self.kept is None:
            return
        rows = self.kept.rows
        if self._start == len(rows):
            return
        batch = rows[self._start:]
        self._start = len(rows)
        write_blf_rows(self._blf, batch)
        write_candump_rows(self._text, batch)

    def flush(self) -> None:
        self._drain()
        for fn in self._on_flush:
            fn()
        if self._text is not None:
            fh = getattr(self._text, "file", None)
            if fh is not None and not fh.closed:
                fh.flush()

    def close(self) -> None:
        with contextlib.suppress(Exception):  # the writers are stopped below in any case
            self._drain()
        for w in self._writers:
            with contextlib.suppress(Exception):  # one writer failing must not lose the other
                w.stop()
        self._writers = []
        self._text = None
