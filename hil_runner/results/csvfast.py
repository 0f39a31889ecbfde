"""``DataFrame.to_csv(index=False, float_format="%.6g")``'s bytes, formatted column-wise.

pandas formats a float cell through several Python calls (about 2 us each here: 1.1 s for
an FTP-75 time series); the same text comes from one ``"%.6g" % v`` per cell and the
same ``csv`` writer settings pandas uses (comma, ``"`` quoting when needed, ``\\n``). Only
the column kinds the bench's tables have are handled (float, integer, bool, text); any
other frame returns ``None`` and is left to pandas. ``tests/hil_runner/results/
test_csvfast.py`` and the offline fast-path test compare the bytes with pandas'.
"""

from __future__ import annotations

import csv
import io
from typing import Any

FLOAT_FORMAT = "%.6g"


def _column(values: Any, kind: str) -> list[str] | None:
    if kind == "f":
        fmt = FLOAT_FORMAT
        return [fmt % v if v == v else "" for v in values.tolist()]  # NaN: pandas' na_rep ""
    if kind in "iub":
        return [str(v) for v in values.tolist()]
    if kind == "O":
        vals = values.tolist()
        if all(type(v) is str for v in vals):
            return vals
    return None


def frame_csv_text(frame: Any) -> str | None:
    """The CSV text of ``frame`` as pandas writes it, or ``None`` for a column kind not
    handled here (then use pandas)."""
    names = list(frame.columns)
    if not all(type(n) is str for n in names) or len(set(names)) != len(names):
        return None
    cols = []
    for name in names:
        arr = frame[name].to_numpy()
        col = _column(arr, arr.dtype.kind)
        if col is None:
            return None
        cols.append(col)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n", delimiter=",", quotechar='"',
                   quoting=csv.QUOTE_MINIMAL, doublequote=True, escapechar=None)
    w.writerow(names)
    w.writerows(zip(*cols, strict=True))
    return buf.getvalue()
