"""A run's CAN log replays against a fresh controller: same commands, or a named difference."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil_runner.calibrate import build_calibration
from hil_runner.loop.replay import replay_log
from hil_runner.loop.session import RunSpec, run_cycle
from plant.config import PlantConfig


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cfg = PlantConfig.default()
    cal = build_calibration(cfg)
    root = tmp_path_factory.mktemp("replay")
    cal.save(root / "calibration.toml")
    out = root / "ftp75_ecms"
    res = run_cycle(RunSpec(cycle="ftp75", strategy="ecms", duration_s=40.0), None,
                    plant_config=cfg, calibration=cal, calibration_path=root / "calibration.toml",
                    out_dir=out)
    assert res.complete
    return out


@pytest.mark.parametrize("log_name", ["can.blf", "can.log"])
def test_replay_gives_the_same_commands(recorded_run: Path, log_name: str) -> None:
    cal = build_calibration(PlantConfig.default())
    res = replay_log(recorded_run / log_name, "ecms", cal)
    assert res.commands_logged == 400
    assert res.identical, res.first_mismatch


def test_replay_with_another_strategy_names_the_first_difference(recorded_run: Path) -> None:
    cal = build_calibration(PlantConfig.default())
    res = replay_log(recorded_run / "can.blf", "rb", cal)
    assert not res.identical
    assert res.mismatches > 0 and res.first_mismatch is not None
    assert res.first_mismatch.startswith("step ")
