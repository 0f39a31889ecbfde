"""hil_runner.results.csvfast: pandas' to_csv bytes, column by column."""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pandas as pd

from hil_runner.results.atomic import write_csv_atomic
from hil_runner.results.csvfast import frame_csv_text


def _pandas(frame: pd.DataFrame, tmp_path: Path) -> bytes:
    p = tmp_path / "pandas.csv"
    frame.to_csv(p, index=False, float_format="%.6g")
    return p.read_bytes()


def test_every_kind_of_cell_as_pandas_writes_it(tmp_path: Path) -> None:
    rng = random.Random(5)
    n = 3000
    floats = [rng.choice([0.0, -0.0, 1.0, 0.1, 172.0, float("nan"), float("inf"), -float("inf"),
                          1e-7, 123456789.123, 5e-324, 1e22])
              if rng.random() < 0.2 else rng.uniform(-1e4, 1e4) * 10 ** rng.randint(-12, 12)
              for _ in range(n)]
    frame = pd.DataFrame({
        "x": floats,
        "step": np.arange(n, dtype=np.int64),
        "mode": np.array([rng.choice([1, 2]) for _ in range(n)], dtype=np.int8),
        "on": [rng.random() < 0.5 for _ in range(n)],
        "events": [rng.choice(["", "engine_start", "a,b", 'say "hi"', "two\nlines", " sp "])
                   for _ in range(n)],
        "f32": np.array(floats, dtype=np.float32),
    })
    text = frame_csv_text(frame)
    assert text is not None and text.encode() == _pandas(frame, tmp_path)
    write_csv_atomic(tmp_path / "fast.csv", frame)
    assert (tmp_path / "fast.csv").read_bytes() == _pandas(frame, tmp_path)


def test_one_empty_text_column_is_quoted_as_pandas_does(tmp_path: Path) -> None:
    frame = pd.DataFrame({"events": ["", "x", ""]})
    assert frame_csv_text(frame).encode() == _pandas(frame, tmp_path)  # type: ignore[union-attr]


def test_other_column_kinds_are_left_to_pandas(tmp_path: Path) -> None:
    mixed = pd.DataFrame({"a": [1.5, None, "x"]})  # object column that is not all text
    when = pd.DataFrame({"t": pd.to_datetime(["2026-12-17"])})
    assert frame_csv_text(mixed) is None and frame_csv_text(when) is None
    write_csv_atomic(tmp_path / "m.csv", mixed)
    assert (tmp_path / "m.csv").read_bytes() == _pandas(mixed, tmp_path)
