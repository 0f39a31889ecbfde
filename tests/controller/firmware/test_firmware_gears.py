"""C core vs Python with the fixed gears on: the same decision and memory on every step.

The library is built for a gears-on calibration (``make lib BUILD=<tmp> CALIBRATION=<file>``)
and shadows the Python controller on a plant with ``[transmission] fixed_gears = true``. The
runs must really use the gears (modes 3-6 commanded, the steering step before them), or the
comparison would prove nothing about the gear code.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from pathlib import Path

import pytest
from firmware_build import make, need_toolchain
from firmware_loop import LoopResult, run_loop

from controller import ccore
from controller.calibration import Calibration
from controller.strategy import decide
from hil_runner.calibrate import build_calibration
from plant.config import PlantConfig

pytestmark = pytest.mark.slow
CASES = [("hwfet", "ecms", 400.0), ("hwfet", "aecms", 400.0), ("hwfet", "rb", 400.0),
         ("udds", "ecms", 300.0), ("udds", "rb", 300.0), ("hwfet", "ecms-free", 400.0),
         ("udds", "ecms-free", 300.0), ("us06", "ecms-free", 300.0)]


@pytest.fixture(scope="module")
def gears_config() -> PlantConfig:
    cfg = PlantConfig.default()
    return dataclasses.replace(
        cfg, transmission=dataclasses.replace(cfg.transmission, fixed_gears=True))


@pytest.fixture(scope="module")
def gears_cal(gears_config: PlantConfig) -> Calibration:
    cal = build_calibration(gears_config)
    assert cal.fixed_gears.enabled
    return cal


@pytest.fixture(scope="module")
def gears_core(gears_cal: Calibration, tmp_path_factory: pytest.TempPathFactory) -> ccore.CCore:
    need_toolchain()
    tmp = tmp_path_factory.mktemp("gears-core")
    cal_file = tmp / "calibration.toml"
    gears_cal.save(cal_file)
    build = tmp / "build"
    error = make("lib", f"BUILD={build}", f"CALIBRATION={cal_file}")
    if error is not None:
        pytest.fail(error)
    core = ccore.load(Path(build) / "libahs2core.so")
    core.check_calibration(gears_cal)
    return core


@pytest.fixture(scope="module")
def runs(gears_core: ccore.CCore, gears_cal: Calibration,
         gears_config: PlantConfig) -> dict[tuple[str, str], LoopResult]:
    return {(c, s): run_loop(gears_cal, s, c, decide, shadow=gears_core.decide,
                             duration_s=d, config=gears_config, record_inputs=True)
            for c, s, d in CASES}


@pytest.mark.parametrize(("cycle", "strategy", "duration"), CASES)
def test_c_core_follows_python_with_fixed_gears(
        runs: dict[tuple[str, str], LoopResult], cycle: str, strategy: str,
        duration: float) -> None:
    r = runs[(cycle, strategy)]
    assert r.compared == r.steps > 0.9 * duration / 0.1
    first = [f"step {d.step} {d.what}: python {d.driver!r} c {d.shadow!r}"
             for d in r.differences[:10]]
    assert not r.differences, "\n".join(first)
    modes = Counter(m.mode for _, m in r.inputs)  # the memory each step started from
    if cycle == "hwfet":
        assert sum(n for m, n in modes.items() if m >= 3) > 100, modes
