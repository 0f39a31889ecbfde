"""Calibrate: build the controller's calibration file from the plant's component data.

The one place in the bench that reads both the plant's float models and the controller's
table formats (``build.py``). ``hil_runner.calibrate`` stays the documented import path.
"""

from .build import (
    FloatModels,
    build_calibration,
    build_from_models,
    design_axis,
    even_step,
    quantization_report,
    report_from_models,
)

__all__ = [
    "FloatModels",
    "build_calibration",
    "build_from_models",
    "design_axis",
    "even_step",
    "quantization_report",
    "report_from_models",
]
