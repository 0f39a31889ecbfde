"""The time series written while the run goes, so a runner killed outright leaves it.

Rows are appended to ``timeseries.csv`` as steps complete and flushed whenever the
candump log is (``CanLog.on_flush``); at the end of the run the complete table
(with the columns only known then) replaces the file atomically. A folder whose
runner died with SIGKILL therefore has every step up to the last flush. Rows wait in
memory and are written together: offline at that flush, on a bus in small batches
between steps (:meth:`TimeseriesStream.between_steps`), so no step's exchange waits for
them.

A row is written as the complete table writes it (``DataFrame.to_csv(float_format=
"%.6g")``, :mod:`..results.csvfast`): floats with 6 significant digits, NaN empty,
integers and booleans as ``str`` gives them, text quoted only when it must be. So the
lines a killed run leaves are the lines its finished table would have had, and one
``%`` format per row (a row's column kinds rarely change) costs about a third of the csv
module's ``repr`` of every float.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

from ..results.csvfast import FLOAT_FORMAT

FILE = "timeseries.csv"
#: rows written at once between steps on a bus (a fraction of a millisecond)
DRAIN_ROWS = 40
#: a whole field "nan" in formatted lines (only a float gives one: a text field that reads
#: "nan" takes the csv path) and what the table writes instead, an empty field; each twice,
#: since neighbouring fields share the separator that one replacement consumes
_NAN_FIELDS = tuple((a, b) for a, b in ((",nan,", ",,"), (",nan\n", ",\n"), ("\nnan,", "\n,"))
                    for _ in range(2))
#: text the csv module would quote
_QUOTE_CHARS = frozenset(',"\r\n')
#: at most this many distinct texts remembered as plain (a bound for odd event texts)
_PLAIN_TEXTS_MAX = 4096


def _cell(v: Any) -> Any:
    """One value as the table writes it, for the csv module (which quotes text itself)."""
    if isinstance(v, float):
        return "" if v != v else FLOAT_FORMAT % v
    if v is None:
        return ""  # as pandas writes a missing object
    return v if isinstance(v, str) else str(v)


#: a row's format, and the text columns to look at before using it (None: the csv path)
_Format = tuple[str, "tuple[int, ...]"] | None


class _RowFormats:
    """One ``%`` format per combination of column types."""

    def __init__(self) -> None:
        self._by_types: dict[tuple[type, ...], _Format] = {}
        #: text values seen that the fast path may write as they are (a run's event texts
        #: repeat: each is tested once)
        self.plain_texts: set[str] = set()

    def format_of(self, row: Sequence[Any]) -> _Format:
        types = tuple(map(type, row))
        try:
            return self._by_types[types]
        except KeyError:
            pass
        got: _Format = None
        # (a one-field row takes the csv path: the csv module writes an empty one as "")
        if len(types) > 1 and all(issubclass(t, (float, int, str)) for t in types):
            specs = [FLOAT_FORMAT if issubclass(t, float) else "%s" for t in types]
            texts = tuple(i for i, t in enumerate(types) if issubclass(t, str))
            got = (",".join(specs) + "\n", texts)
        self._by_types[types] = got
        return got


def _blank_nan(lines: str) -> str:
    if "nan" not in lines:
        return lines
    text = "\n" + lines  # the first field of the first line, like any line's (a line here
    # has two fields or more: a NaN field always touches a comma)
    for nan, blank in _NAN_FIELDS:
        text = text.replace(nan, blank)
    return text[1:]


def format_rows(rows: Sequence[Sequence[Any]], formats: _RowFormats | None = None) -> str:
    """The CSV lines of ``rows`` as the complete table writes them."""
    formats = formats or _RowFormats()
    format_of, plain = formats.format_of, formats.plain_texts
    done: list[str] = []
    fast: list[str] = []  # formatted lines whose float NaNs still read "nan"
    for row in rows:
        got = format_of(row)
        if got is not None:
            for i in got[1]:
                v = row[i]
                if v not in plain:
                    if v == "nan" or not _QUOTE_CHARS.isdisjoint(v):
                        break  # the csv path quotes it (or writes "nan" as the table does)
                    if len(plain) < _PLAIN_TEXTS_MAX:
                        plain.add(v)
            else:
                fast.append(got[0] % tuple(row))
                continue
        done.append(_blank_nan("".join(fast)))
        fast = []
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow([_cell(v) for v in row])
        done.append(buf.getvalue())
    done.append(_blank_nan("".join(fast)))
    return "".join(done)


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
        self._formats = _RowFormats()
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
            self._fh.write(format_rows(rows, self._formats))

    def flush(self) -> None:
        self._write_pending()
        if self._fh is not None and not self._fh.closed:
            self._fh.flush()

    def close(self) -> None:
        if self._fh is not None and not self._fh.closed:
            self._write_pending()
            self._fh.close()
