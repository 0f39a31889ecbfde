"""The time series written while the run goes, so a runner killed outright leaves it.

Rows are appended to ``timeseries.csv`` as steps complete and flushed whenever the
candump log is (``CanLog.on_flush``); at the end of the run the complete table
(with the columns only known then) replaces the file atomically. A folder whose
runner died with SIGKILL therefore has every step up to the last flush. Rows wait in
memory and are written together (one ``writerows``, not one call each): offline at that
flush, on a bus in small batches between steps (:meth:`TimeseriesStream.between_steps`),
so no step's exchange waits for them.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

FILE = "timeseries.csv"
#: rows written at once between steps on a bus (a fraction of a millisecond)
DRAIN_ROWS = 40


class TimeseriesStream:
    """Append rows of ``columns`` to ``directory/timeseries.csv`` (nothing when None)."""

    def __init__(
        self, directory: Path | None, columns: Sequence[str], *, batched: bool = True
    ) -> None:
        """``batched`` False: each row is written as it comes (the reference path)."""
        self._batched = batched
        self.rows = 0
        self._fh: IO[str] | None = None
        self._writer: Any = None
        self._n = len(columns)
        self._pending: list[Sequence[Any]] = []
        if directory is None:
            return
        directory.mkdir(parents=True, exist_ok=True)
        self._fh = open(directory / FILE, "w", encoding="utf-8", newline="")  # noqa: SIM115
        self._writer = csv.writer(self._fh, lineterminator="\n")
        self._writer.writerow(columns)
        self._fh.flush()

    def write(self, row: Sequence[Any]) -> None:
        if self._writer is None:
            return
        if len(row) != self._n:
            raise ValueError(f"time-series row has {len(row)} values, header {self._n}")
        self._pending.append(row)
        self.rows += 1
        if not self._batched:
            self._write_pending()

    def between_steps(self) -> None:
        """A step boundary on a bus: write the waiting rows once a small batch is there."""
        if len(self._pending) >= DRAIN_ROWS:
            self._write_pending()

    def _write_pending(self) -> None:
        rows, self._pending = self._pending, []
        if rows and self._fh is not None and not self._fh.closed:
            # v != v only for NaN: the isinstance test runs for those alone
            self._writer.writerows(
                ["" if v != v and isinstance(v, float) and math.isnan(v) else v for v in row]
                for row in rows
            )

    def flush(self) -> None:
        self._write_pending()
        if self._fh is not None and not self._fh.closed:
            self._fh.flush()

    def close(self) -> None:
        if self._fh is not None and not self._fh.closed:
            self._write_pending()
            self._fh.close()
