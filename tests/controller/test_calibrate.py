"""Build step: quantized tables vs the float maps they come from, within the stated error."""

from __future__ import annotations

import numpy as np
import pytest

from controller.calibration import Calibration
from hil_runner.calibrate import FloatModels, design_axis, even_step, report_from_models

# Worst-case |quantized - float| the docs state (docs/controller.md), per table, measured on a
# grid 4x finer than each table's over the region the controller uses.
STATED_PLANT = {
    "engine_fuel_rate": 0.001,     # g/s
    "engine_max_torque": 0.01,     # Nm
    "mg_elec_power": 250.0,        # W (at the inverter kink near zero torque, see docs)
    "mg_max_torque": 0.01,         # Nm
    "batt_voc": 0.01,              # V
    "batt_r_dis": 2e-5,            # ohm
    "batt_r_chg": 2e-5,            # ohm
}
STATED_PLANT_MEAN = {"mg_elec_power": 10.0}


def test_synthetic_models_quantize_within_half_a_count_at_breakpoints(
        cal: Calibration, models: FloatModels) -> None:
    t = cal.tables
    n, q = np.meshgrid(t.engine_fuel_rate.x.breakpoints(), t.engine_fuel_rate.y.breakpoints(),
                       indexing="ij")
    err = np.abs(t.engine_fuel_rate.values() - models.engine_fuel_rate_gps(n, q))
    assert err.max() <= t.engine_fuel_rate.scale / 2 + 1e-12


def test_report_recomputes_the_metadata(cal: Calibration, models: FloatModels) -> None:
    assert report_from_models(cal, models) == dict(cal.metadata)["quantization"]


def test_axis_design_aligns_with_evenly_spaced_sources() -> None:
    assert even_step((0.0, 25.0, 50.0)) == 25.0
    assert even_step((0.0, 25.0, 60.0)) is None
    ax = design_axis("s", "rpm", 1000.0, 6000.0, breaks=tuple(range(500, 6001, 500)), refine=0,
                     shift=8, fallback_step=256.0)
    assert ax.breakpoints()[0] == 1000.0 and ax.breakpoints()[-1] == 6000.0
    assert ax.spacing_raw == 256 and ax.scale * 256 == 500.0
    sym = design_axis("t", "Nm", 0.0, 166.0, breaks=(0.0, 10.0, 20.0), refine=1, shift=8,
                      fallback_step=8.0, symmetric=True)
    bp = sym.breakpoints()
    assert 0.0 in bp and bp[0] == -170.0 and bp[-1] == 170.0 and np.allclose(np.diff(bp), 5.0)
    fb = design_axis("x", "u", 0.0, 10.0, breaks=(0.0, 1.0, 3.0), refine=0, shift=4,
                     fallback_step=4.0)
    assert fb.scale == 0.25 and fb.breakpoints()[-1] >= 10.0


@pytest.fixture(scope="module")
def plant_cal() -> tuple[Calibration, dict]:
    pytest.importorskip("plant.components")
    from hil_runner.calibrate import build_calibration, quantization_report
    from plant.config import PlantConfig
    cfg = PlantConfig.default()
    cal = build_calibration(cfg)
    return cal, quantization_report(cal, cfg)


def test_plant_maps_quantize_within_the_stated_error(plant_cal: tuple[Calibration, dict]) -> None:
    cal, rep = plant_cal
    assert rep == dict(cal.metadata)["quantization"]
    for name, worst in STATED_PLANT.items():
        assert rep[name]["worst_abs"] <= worst, (name, rep[name])
    for name, mean in STATED_PLANT_MEAN.items():
        assert rep[name]["mean_abs"] <= mean, (name, rep[name])


def test_plant_tables_reproduce_the_source_breakpoints(plant_cal: tuple[Calibration, dict]) -> None:
    """Breakpoints are aligned with the source maps: there only 16-bit rounding is left."""
    pytest.importorskip("plant.components")
    from plant.components import load_components
    from plant.config import PlantConfig
    cal, _ = plant_cal
    eng = load_components(PlantConfig.default()).engine
    t = cal.tables.engine_fuel_rate
    keep_n = eng.speed_axis_rpm[eng.speed_axis_rpm >= t.x.x_min]
    keep_t = eng.torque_axis_nm[eng.torque_axis_nm <= t.y.x_max]
    n, q = np.meshgrid(keep_n, keep_t, indexing="ij")
    err = np.abs(t.lookup_array(n, q) - eng.fuel_rate_gps(n, q))
    assert err.max() <= t.scale / 2 + 1e-9
