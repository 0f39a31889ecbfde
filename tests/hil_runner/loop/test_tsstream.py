from pathlib import Path

import pandas as pd
import pytest

from hil_runner.loop.tsstream import TimeseriesStream


def test_rows_are_readable_after_each_flush(tmp_path: Path) -> None:
    s = TimeseriesStream(tmp_path, ["step", "soc", "held", "exec_us"])
    s.write([0, 0.5, False, 120.0])
    s.write([1, 0.51, True, float("nan")])
    s.flush()  # not closed: as a runner killed with SIGKILL leaves it
    ts = pd.read_csv(tmp_path / "timeseries.csv")
    assert list(ts["step"]) == [0, 1] and ts["exec_us"].isna().tolist() == [False, True]
    assert ts["held"].tolist() == [False, True]
    s.close()


def test_no_folder_writes_nothing_and_a_bad_row_is_refused(tmp_path: Path) -> None:
    TimeseriesStream(None, ["a"]).write([1])
    s = TimeseriesStream(tmp_path, ["a", "b"])
    with pytest.raises(ValueError, match="2"):
        s.write([1])
    s.close()
