"""The DP tests' plant (start SOC 0.5) and the calibration built for it."""

from __future__ import annotations

import pytest

from controller.calibration import Calibration
from hil_runner.calibrate import build_calibration
from plant.config import PlantConfig

#: the DP tests' start (and, charge-sustaining, end) SOC
DP_SOC0 = 0.5


@pytest.fixture(scope="module")
def cfg() -> PlantConfig:
    return PlantConfig.default().with_soc_init(DP_SOC0)


@pytest.fixture(scope="module")
def cal(cfg: PlantConfig) -> Calibration:
    return build_calibration(cfg)
