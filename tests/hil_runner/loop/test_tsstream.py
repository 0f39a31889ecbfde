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


@pytest.mark.parametrize("batched", [True, False])
def test_rows_wait_for_the_flush_only_when_batched(tmp_path: Path, batched: bool) -> None:
    s = TimeseriesStream(tmp_path, ["step", "soc"], batched=batched)
    s.write([0, 0.5])
    s._fh.flush()  # type: ignore[union-attr]  # the file object only, not the stream's flush
    lines = (tmp_path / "timeseries.csv").read_text().splitlines()
    assert lines == (["step,soc"] if batched else ["step,soc", "0,0.5"])
    s.flush()
    assert (tmp_path / "timeseries.csv").read_text().splitlines() == ["step,soc", "0,0.5"]
    s.close()


def test_between_steps_writes_small_batches(tmp_path: Path) -> None:
    from hil_runner.loop.tsstream import DRAIN_ROWS

    s = TimeseriesStream(tmp_path, ["step", "soc"], batched=True)
    for k in range(DRAIN_ROWS - 1):
        s.write([k, 0.5])
        s.between_steps()
    s._fh.flush()  # type: ignore[union-attr]
    assert len((tmp_path / "timeseries.csv").read_text().splitlines()) == 1  # header only
    s.write([DRAIN_ROWS - 1, 0.5])
    s.between_steps()
    s._fh.flush()  # type: ignore[union-attr]
    lines = (tmp_path / "timeseries.csv").read_text().splitlines()
    assert len(lines) == 1 + DRAIN_ROWS and lines[-1] == f"{DRAIN_ROWS - 1},0.5"
    s.close()
