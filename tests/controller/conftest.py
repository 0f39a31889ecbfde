"""Shared fixtures: a calibration built from simple analytic models (no plant needed)."""

from __future__ import annotations

import sys
from pathlib import Path

# Make ``import controller`` mean the project package even when pytest has put ``tests/`` on
# sys.path (then ``tests/controller`` would be a namespace stand-in); see tests/dbc/conftest.py.
ROOT = str(Path(__file__).resolve().parents[2])
if ROOT not in sys.path:
    sys.path.append(ROOT)
_pkg = sys.modules.get("controller")
if _pkg is not None and getattr(_pkg, "__file__", None) is None:
    for _name in [n for n in sys.modules if n == "controller" or n.startswith("controller.")]:
        del sys.modules[_name]

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from controller.calibration import Calibration, Limits, Powertrain  # noqa: E402
from hil_runner.calibrate import FloatModels, build_from_models  # noqa: E402

LHV_J_PER_G = 42.6e3


def engine_fuel_rate_gps(n_rpm, t_nm):
    """Willans line: fuel power = P_brake / 0.40 + friction 20 Nm * w, zero below 0 Nm."""
    w = np.asarray(n_rpm) * np.pi / 30.0
    return (np.maximum(t_nm, 0.0) * w / 0.40 + 20.0 * w) / LHV_J_PER_G


def engine_max_torque_nm(n_rpm):
    n = np.asarray(n_rpm, dtype=float)
    return 250.0 - 6e-6 * (n - 3500.0) ** 2


def mg_elec_power_w(n_rpm, t_nm):
    """Mechanical power + copper (0.15 W/Nm^2) + iron (1 W per rad/s) losses."""
    w = np.asarray(n_rpm) * np.pi / 30.0
    t = np.asarray(t_nm)
    return t * w + 0.15 * t * t + 1.0 * np.abs(w)


def mg_max_torque_nm(n_abs_rpm):
    w = np.maximum(np.asarray(n_abs_rpm, dtype=float) * np.pi / 30.0, 1e-9)
    return np.minimum(170.0, 60e3 / w)


def synthetic_models() -> FloatModels:
    return FloatModels(
        engine_fuel_rate_gps=engine_fuel_rate_gps,
        engine_max_torque_nm=engine_max_torque_nm,
        engine_speed_min_rpm=1000.0, engine_speed_max_rpm=6000.0, engine_torque_peak_nm=250.0,
        mg_elec_power_w=mg_elec_power_w, mg_max_torque_nm=mg_max_torque_nm,
        mg_speed_max_rpm=10000.0, mg_torque_peak_nm=170.0,
        batt_voc_v=lambda s: 300.0 + 20.0 * np.asarray(s),
        batt_r_dis_ohm=lambda s: 0.55 + 0.0 * np.asarray(s),
        batt_r_chg_ohm=lambda s: 0.40 + 0.0 * np.asarray(s),
        sources={"engine": "synthetic Willans line", "motor": "synthetic loss model",
                 "battery": "synthetic Rint"},
    )


@pytest.fixture(scope="session")
def models() -> FloatModels:
    return synthetic_models()


@pytest.fixture(scope="session")
def cal(models: FloatModels) -> Calibration:
    return build_from_models(models, powertrain=Powertrain(), limits=Limits())
