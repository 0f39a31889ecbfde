"""No mode shift creates energy: every step of every packaged cycle and strategy, offline."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from controller.calibration import Calibration
from hil_runner.calibrate import build_calibration
from hil_runner.loop.session import RunSpec, run_cycle
from plant.config import PlantConfig
from plant.cycles import BUILTIN_CYCLES


@pytest.mark.parametrize("strategy", ["rb", "ecms", "aecms"])
@pytest.mark.parametrize("cycle", BUILTIN_CYCLES)
def test_no_step_of_any_cycle_or_strategy_has_a_negative_shift_loss(
    cycle: str, strategy: str, plant_config: PlantConfig, cal_file: tuple[Calibration, Path]
) -> None:
    cal, path = cal_file
    spec = RunSpec(cycle=cycle, strategy=strategy, deadline_ms=50.0)
    res = run_cycle(spec, None, plant_config=plant_config, calibration=cal,
                    calibration_path=path, out_dir=None)
    assert res.complete, res.error
    ts = res.timeseries
    assert (ts["shift_loss_j"] >= 0.0).all()
    audit = res.summary["audit"]
    assert audit["shift_loss_j"] >= 0.0 and audit["shift_supply_j"] >= 0.0
    assert audit["shift_loss_j"] == pytest.approx(ts["shift_loss_j"].sum())
    assert audit["shift_supply_due_j"] == 0.0  # every shift paid by the cycle's end
    assert abs(audit["closure_error"]) < 1e-5
    # the shifts the controller asked for were made, at most a few steps late
    assert ts["events"].str.contains("mode_shift_pending").sum() <= 0.01 * len(ts)


def test_with_the_fixed_gears_no_step_has_a_negative_shift_loss(
    plant_config: PlantConfig, tmp_path: Path
) -> None:
    """Gear entries and exits are priced by the same rule (docs/model.md): HWFET under ECMS,
    which takes the gears for part of its engine-on time."""
    cfg = dataclasses.replace(
        plant_config, transmission=dataclasses.replace(plant_config.transmission, fixed_gears=True)
    )
    cal = build_calibration(cfg)
    cal.save(tmp_path / "cal.toml")
    spec = RunSpec(cycle="hwfet", strategy="ecms", deadline_ms=50.0)
    res = run_cycle(spec, None, plant_config=cfg, calibration=cal,
                    calibration_path=tmp_path / "cal.toml", out_dir=None)
    assert res.complete, res.error
    ts = res.timeseries
    gear = ts["mode"] >= 3
    assert gear.any() and (ts["mode"] <= 2).any()  # gears entered and left
    entries = gear & ~gear.shift(1, fill_value=False)
    assert entries.sum() >= 1
    assert (ts["shift_loss_j"] >= 0.0).all()
    audit = res.summary["audit"]
    assert audit["shift_loss_j"] >= 0.0 and audit["shift_supply_j"] >= 0.0
    assert audit["shift_loss_j"] == pytest.approx(ts["shift_loss_j"].sum())
    assert audit["shift_supply_due_j"] == 0.0
    assert abs(audit["closure_error"]) < 1e-5
