"""Atomic file writes: a reader (or a crash) never sees half a file.

Each write goes to a temporary file in the same directory, is flushed and
fsynced, then renamed over the target (``os.replace`` is atomic on POSIX).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .csvfast import frame_csv_text


def _write_via_temp(path: Path, writer: Callable[[Path], object], suffix: str = ".tmp") -> None:
    """``suffix``: of the temporary file, for writers that insist on their extension."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        writer(tmp)
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; results are for everyone who reads the run
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def json_safe(obj: Any) -> Any:
    """JSON has no NaN/inf: make them null (recursively; numpy scalars become Python ones)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item) and getattr(obj, "shape", None) == ():
        return json_safe(obj.item())
    return obj


def write_text_atomic(path: Path, text: str) -> None:
    _write_via_temp(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def write_json_atomic(path: Path, data: Any) -> None:
    write_text_atomic(path, json.dumps(data, indent=2, sort_keys=False, allow_nan=False) + "\n")


def write_csv_atomic(path: Path, frame: Any, *, pandas: bool = False) -> None:
    """Write a pandas DataFrame as CSV atomically (floats as ``%.6g``).

    The text is formatted column-wise (:mod:`.csvfast`, pandas' bytes); ``pandas`` True, or
    a column kind that module does not handle, writes with ``DataFrame.to_csv``."""
    text = None if pandas else frame_csv_text(frame)
    if text is None:
        _write_via_temp(path, lambda tmp: frame.to_csv(tmp, index=False, float_format="%.6g"))
        return
    _write_via_temp(path, lambda tmp: tmp.write_text(text, encoding="utf-8", newline=""))
