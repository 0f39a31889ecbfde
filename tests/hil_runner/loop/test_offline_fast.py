"""The offline fast path gives the reference path's bytes: CAN logs, time series, MPG, SOC.

Each case runs the same short cycle twice in this process, once with
``session.FAST_PATH = False`` (generic codec loops, python-can's writers frame by frame,
the heap-and-fault-layer offline transport) and once with the fast path, and compares
the files byte for byte. The controller's execution time is the one timing value that
reaches a frame (CTRL_DIAG.ExecTime) and the time series (exec_us, deadline_miss), so
both runs get the same deterministic clock instead of the wall clock.

On the C core the fast path runs the C firmware's whole node (``FirmwareNode`` without its
XCP slave) where the reference runs the Python node deciding on the C core: the same bytes
again, down to every receive counter in run.json.
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from controller.calibration import Calibration
from controller.firmware.host import FirmwareNode
from controller.node import ControllerNode
from hil_runner.errors import RunnerError
from hil_runner.loop import session
from hil_runner.loop.offline_fast import FastOfflineTransport
from hil_runner.loop.session import CycleRun, OfflineTransport, RunSpec
from plant.config import PlantConfig

#: files that must be identical (run.mf4 carries its creation time; its frames are the
#: CAN log's and its signals the time series')
STREAM_COPY = "streamed.csv"
SAME_FILES = ("can.log", "can.blf", "timeseries.csv", STREAM_COPY)
#: run.json entries that are timing of this process, not results
TIMING_KEYS = ("wall_s", "timing", "files")


def _fake_clock() -> Callable[[], int]:
    """A nanosecond clock that advances 37 us per reading: ExecTime is then a function of
    the code path alone (how often the node reads the clock), the same in both runs."""
    ticks = itertools.count(0, 37_000)
    return lambda: next(ticks)


class _Node(ControllerNode):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs["clock_ns"] = _fake_clock()
        super().__init__(*args, **kwargs)


class _CNode(FirmwareNode):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs["clock_ns"] = _fake_clock()
        super().__init__(*args, **kwargs)


def _run(spec: RunSpec, fast: bool, out: Path, cfg: PlantConfig,
         cal: tuple[Calibration, Path], monkeypatch: pytest.MonkeyPatch) -> type:
    monkeypatch.setattr(session, "FAST_PATH", fast)
    monkeypatch.setattr(session, "ControllerNode", _Node)
    monkeypatch.setattr(session, "FirmwareNode", _CNode)
    run = CycleRun(spec, None, plant_config=cfg, calibration=cal[0], calibration_path=cal[1],
                   out_dir=out)
    run.drive()
    # the streamed time series (a killed runner's file) before finish() replaces it
    (out / STREAM_COPY).write_bytes((out / "timeseries.csv").read_bytes())
    res = run.finish()
    assert res.complete, res.error
    return type(run.transport)


def _results(out: Path) -> dict[str, Any]:
    """run.json less timing; ``firmware_node`` (which node answered) in ``c_node``."""
    summary = json.loads((out / "run.json").read_text())
    res = {k: v for k, v in summary.items() if k not in TIMING_KEYS}
    res["c_node"] = res["faults"]["controller"].pop("firmware_node", False)
    return res


def _compare(spec: RunSpec, tmp_path: Path, cfg: PlantConfig, cal: tuple[Calibration, Path],
             monkeypatch: pytest.MonkeyPatch) -> tuple[type, type]:
    ref, fast = tmp_path / "reference", tmp_path / "fast"
    t_ref = _run(spec, False, ref, cfg, cal, monkeypatch)
    t_fast = _run(spec, True, fast, cfg, cal, monkeypatch)
    for name in SAME_FILES:
        assert (fast / name).read_bytes() == (ref / name).read_bytes(), name
    a, b = _results(ref), _results(fast)
    assert not a.pop("c_node")  # the reference: always the Python node
    assert b.pop("c_node") == (spec.core == "c")
    assert a["steps_run"] == int(spec.duration_s / spec.control_period_s)  # type: ignore[operator]
    assert (b["mpg"], b["soc_end"], b["fuel_kg"]) == (a["mpg"], a["soc_end"], a["fuel_kg"])
    assert b == a  # every counter of the receive checks too
    return t_ref, t_fast


@pytest.mark.parametrize("strategy", ["rb", "ecms"])
def test_python_core_fast_path_equals_reference(
    strategy: str, plant_config: PlantConfig, cal_file: tuple[Calibration, Path],
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
) -> None:
    spec = RunSpec(cycle="ftp75", strategy=strategy, duration_s=120.0, core="python")
    t_ref, t_fast = _compare(spec, tmp_path, plant_config, cal_file, monkeypatch)
    assert (t_ref, t_fast) == (OfflineTransport, FastOfflineTransport)


@pytest.mark.parametrize("strategy", ["rb", "ecms", "aecms", "ecms-free"])
def test_c_core_fast_path_equals_reference(
    strategy: str, plant_config: PlantConfig, cal_file: tuple[Calibration, Path],
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
) -> None:
    try:
        session.decide_fn("c", cal_file[0])
    except RunnerError as exc:  # no compiler here: the Python core cases still ran
        pytest.skip(f"C core not available: {exc}")
    spec = RunSpec(cycle="ftp75", strategy=strategy, duration_s=120.0, core="c")
    _compare(spec, tmp_path, plant_config, cal_file, monkeypatch)


def test_faulty_run_with_compiled_codec_and_batched_log_equals_reference(
    plant_config: PlantConfig, cal_file: tuple[Calibration, Path], tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """With faults the offline transport is the same; the codec's refusals (bad CRC, DLC,
    counters) and the log's frames of other lengths must still match the reference."""
    spec = RunSpec(cycle="ftp75", strategy="rb", duration_s=40.0, seed=7,
                   faults=("drop=3%", "corrupt=3%", "dlc=3%", "dup=3%", "replay=3%"))
    t_ref, t_fast = _compare(spec, tmp_path, plant_config, cal_file, monkeypatch)
    assert t_ref is t_fast is OfflineTransport
    text = (tmp_path / "fast" / "can.log").read_text()
    assert any(len(line.split("#")[1].split()[0]) < 16 for line in text.splitlines())
