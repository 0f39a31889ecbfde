"""Runs end to end: offline and loopback give identical numbers; failures keep results."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest

from controller.calibration import Calibration
from hil_runner.loop.buses import bus_endpoint
from hil_runner.loop.session import RunResult, RunSpec, run_cycle
from plant.config import PlantConfig

COMMAND_COLS = ["engine_on", "mode", "engine_speed_rpm", "engine_torque_nm"]
RESULT_COLS = ["fuel_g", "soc", "batt_power_w", "mg1_torque_nm", "mg2_torque_nm"]


def _run(
    spec: RunSpec, bus: str, cfg: PlantConfig, cal_file: tuple[Calibration, Path], out: Path
) -> RunResult:
    cal, path = cal_file
    with bus_endpoint(bus) as ep:
        return run_cycle(
            spec, ep, plant_config=cfg, calibration=cal, calibration_path=path, out_dir=out
        )


@pytest.mark.parametrize("strategy", ["rb", "ecms", "aecms"])
def test_loopback_and_offline_give_identical_runs(
    strategy: str, tmp_path: Path, plant_config: PlantConfig, cal_file: tuple[Calibration, Path]
) -> None:
    spec = RunSpec(cycle="ftp75", strategy=strategy, duration_s=60.0, deadline_ms=50.0)
    off = _run(spec, "offline", plant_config, cal_file, tmp_path / "off")
    bus = _run(spec, "loopback", plant_config, cal_file, tmp_path / "bus")
    assert off.complete and bus.complete, (off.error, bus.error)
    assert len(off.timeseries) == len(bus.timeseries) == 600
    assert off.timeseries[COMMAND_COLS].equals(bus.timeseries[COMMAND_COLS])
    assert off.timeseries[RESULT_COLS].equals(bus.timeseries[RESULT_COLS])
    assert off.summary["fuel_kg"] == bus.summary["fuel_kg"]
    # CTRL_DIAG names the strategy (DBC StrategyId); A-ECMS's integrator lives in the
    # controller process's memory and still gives the offline run bit for bit
    sid = {"rb": 1, "ecms": 2, "aecms": 4}[strategy]
    assert (off.timeseries["strategy_id"] == sid).all()
    # on the bus a step decided on late plant data reports the safe strategy (3) instead,
    # which a loaded machine produces now and then: the strategy's own id must dominate
    assert int(bus.timeseries["strategy_id"].mode()[0]) == sid
    assert bus.summary["bus"].startswith("loopback")
    assert bus.summary["timing"]["rtt_p50_ms"] is not None
    assert off.summary["timing"]["rtt_p50_ms"] is None
    for d in ("off", "bus"):
        assert (tmp_path / d / "can.blf").stat().st_size > 0
        assert (tmp_path / d / "timeseries.csv").exists()
        assert json.loads((tmp_path / d / "run.json").read_text())["complete"] is True


def test_killed_controller_stops_the_run_within_a_few_deadlines(
    tmp_path: Path, plant_config: PlantConfig, cal_file: tuple[Calibration, Path]
) -> None:
    spec = RunSpec(
        cycle="ftp75", strategy="rb", duration_s=60.0, deadline_ms=10.0, kill_controller_at_step=100
    )
    t0 = time.perf_counter()
    res = _run(spec, "loopback", plant_config, cal_file, tmp_path)
    assert time.perf_counter() - t0 < 60
    assert not res.complete
    assert res.error is not None and "\n" not in res.error
    assert "step 100" in res.error and "exited" in res.error
    assert len(res.timeseries) == 100  # the steps before the kill are kept
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["complete"] is False and run["steps_run"] == 100
    assert (tmp_path / "timeseries.csv").read_text().count("\n") == 101


needs_vcan0 = pytest.mark.skipif(
    os.environ.get("TEST_SOCKETCAN") != "1", reason="needs a real vcan0: set TEST_SOCKETCAN=1"
)


@pytest.mark.socketcan
@needs_vcan0
@pytest.mark.parametrize("strategy", ["rb", "ecms"])
def test_vcan0_and_offline_give_identical_runs(
    strategy: str, tmp_path: Path, plant_config: PlantConfig, cal_file: tuple[Calibration, Path]
) -> None:
    # Controller and plant as separate processes on vcan0; a generous deadline because this
    # may run inside a software-emulated VM, where timing means nothing.
    spec = RunSpec(cycle="ftp75", strategy=strategy, duration_s=30.0, deadline_ms=500.0)
    off = _run(spec, "offline", plant_config, cal_file, tmp_path / "off")
    bus = _run(spec, "vcan0", plant_config, cal_file, tmp_path / "bus")
    assert off.complete and bus.complete, (off.error, bus.error)
    assert bus.summary["bus"] == "socketcan:vcan0"
    assert off.timeseries[COMMAND_COLS].equals(bus.timeseries[COMMAND_COLS])
    assert off.timeseries[RESULT_COLS].equals(bus.timeseries[RESULT_COLS])
    assert off.summary["fuel_kg"] == bus.summary["fuel_kg"]


def test_core_c_without_the_library_is_one_line_before_any_run(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    from controller import ccore
    from hil_runner.cli import main

    monkeypatch.setenv(ccore.LIB_ENV, str(tmp_path / "missing.so"))
    code = main(["cycle", "ftp75", "--strategy", "rb", "--bus", "offline", "--quiet",
                 "--no-balance", "--core", "c", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err and "not built" in err
    assert not (tmp_path / "o").exists()  # checked with the other inputs, nothing written


def test_a_run_gives_the_collector_back_on_and_nothing_frozen(
    plant_config: PlantConfig, cal_file: tuple[Calibration, Path]
) -> None:
    """The loop runs with the cyclic collector off and the objects before it frozen; after
    it the collector is on again and nothing stays frozen."""
    import gc

    cal, path = cal_file
    res = run_cycle(RunSpec(cycle="ftp75", strategy="rb", duration_s=60.0), None,
                    plant_config=plant_config, calibration=cal, calibration_path=path,
                    out_dir=None)
    assert res.complete, res.error
    assert gc.isenabled() and gc.get_freeze_count() == 0
