from pathlib import Path

import pandas as pd
import pytest

from controller.calibration import Calibration
from hil_runner.loop import session
from hil_runner.loop.session import RunSpec, run_cycle
from hil_runner.loop.tsstream import TimeseriesStream, format_rows
from plant.config import PlantConfig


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


def _table_lines(rows: list[list[object]], columns: list[str]) -> str:
    """What the complete table writes for these rows: pandas, as ``write_csv_atomic`` does."""
    text = pd.DataFrame(rows, columns=columns).to_csv(index=False, float_format="%.6g")
    return text.split("\n", 1)[1]


def test_rows_are_written_as_the_finished_table_writes_them() -> None:
    nan, inf = float("nan"), float("inf")
    columns = ["step", "x", "y", "z", "on", "events"]
    rows: list[list[object]] = [
        [0, nan, nan, nan, False, ""],  # a run of NaNs, shared separators
        [1, 0.1 + 0.2, -0.0, 1e-300, True, "mode_shift"],
        [2, nan, 123456789.0, nan, False, "eng_cranking"],
        [3, inf, -inf, 2.5e17, True, "a,b"],  # text the csv module must quote
        [4, 1 / 3, nan, 7.0, False, 'say "hi"'],
        [5, nan, 1.5, nan, True, "nan"],  # text "nan" is not a NaN
        [6, 2.0, nan, nan, False, "two\nlines"],
    ]
    assert format_rows(rows) == _table_lines(rows, columns)
    # each text again, after plain ones were remembered: still quoted or written as before
    again = rows + [[7 + k, *r[1:]] for k, r in enumerate(rows[::-1])]
    assert format_rows(again) == _table_lines(again, columns)
    # the first field NaN too, and a single column
    assert format_rows([[nan], [1.0], [nan], [nan]]) == _table_lines(
        [[nan], [1.0], [nan], [nan]], ["a"])


def test_a_row_whose_kinds_change_still_matches_the_table() -> None:
    # one format per combination of kinds: an int where a float was, None where text was
    rows: list[list[object]] = [[0, 1.25, "x"], [1, 2, "y"], [2, 0.5, None], [3, 3.75, "z"]]
    text = format_rows(rows)
    assert text.splitlines() == ["0,1.25,x", "1,2,y", "2,0.5,", "3,3.75,z"]


def test_streamed_lines_equal_the_final_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, plant_config: PlantConfig,
    cal_file: tuple[Calibration, Path],
) -> None:
    """A runner killed before its end leaves the lines its finished table would have had."""

    streamed: list[str] = []
    write = session.write_csv_atomic

    def keep_stream(path: Path, *args: object, **kw: object) -> None:
        if path.name == "timeseries.csv":
            streamed.append(path.read_text())  # the stream, closed, before it is replaced
        write(path, *args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(session, "write_csv_atomic", keep_stream)
    cal, cal_path = cal_file
    res = run_cycle(RunSpec(cycle="ftp75", strategy="ecms", duration_s=120.0), None,
                    plant_config=plant_config, calibration=cal, calibration_path=cal_path,
                    out_dir=tmp_path / "run")
    assert res.complete, res.error
    final = (tmp_path / "run" / "timeseries.csv").read_text()
    assert len(streamed) == 1 and len(final.splitlines()) == 1201
    assert streamed[0] == final
