"""Charge-balanced runs for the results harnesses (attribution.py, engine_time.py).

A variant is a plant change, a calibration change and optionally the pre-issue-15 cost-based
ECMS mode choice (re-created in-process, see :func:`cost_based_mode`) or the pre-issue-19
signed shift booking (:func:`signed_shift_booking`). Each run is balanced by
SOC iteration (``hil_runner.optimum.balance.find_balance``, offline bus), then run once more
from the balanced SOC when its time series is needed.
"""

from __future__ import annotations

import contextlib
import dataclasses as dc
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from controller import strategy as _strategy
from controller.ecms import ecms_factors, ecms_point
from controller.mode import is_synchronous
from controller.powerflow import battery_state
from hil_runner.calibrate import build_calibration
from hil_runner.loop.session import RunResult, RunSpec, run_cycle
from hil_runner.optimum.balance import Balance, find_balance
from plant import model as _model
from plant.config import PlantConfig

Mods = dict[str, dict[str, Any]]

#: the pre-issue-15 calibration's margin (calibration v1, [mode] shift_margin_gps)
SHIFT_MARGIN_GPS = 0.05


@dc.dataclass(frozen=True)
class Variant:
    name: str
    plant: Mods = dc.field(default_factory=dict)
    cal: Mods = dc.field(default_factory=dict)
    cost_mode: bool = False
    signed_shift: bool = False
    band_reading: str = "output_shaft"


def _cost_mode_plan(cal: Any, inputs: Any, memory: Any, may_shift: bool,
                    rule_speed_rpm: float) -> tuple[int, bool]:
    """The pre-issue-15 ECMS mode choice (git show e344bce^:controller/ecms.py): when
    synchronous, the cheaper of both modes' best points at the reachable speeds; otherwise
    steer towards synchronous when the other mode's best point at *any* speed is cheaper by
    the margin than this mode's (priced as for a stopped engine, where ecms_point takes
    every grid speed). Today's ecms_point and factors do the pricing."""
    cur = memory.mode
    running = inputs.engine_on and inputs.eng_speed_rpm >= cal.limits.eng_speed_min_rpm
    shift_now = may_shift and is_synchronous(cal, inputs, cur)
    if not (shift_now or (running and may_shift)):
        return cur, False
    batt = battery_state(cal, inputs.soc)
    factors = ecms_factors(cal, inputs.soc)
    priced = inputs if shift_now else dc.replace(inputs, engine_on=False)
    here = ecms_point(cal, batt, priced, cur, False, factors)
    there = ecms_point(cal, batt, priced, 3 - cur, False, factors)
    margin = 0.0 if shift_now else SHIFT_MARGIN_GPS
    better = not there.fallback and (here.fallback
                                     or there.cost_gps < here.cost_gps - margin)
    if shift_now:
        return (3 - cur if better else cur), False
    return cur, better


@contextlib.contextmanager
def cost_based_mode() -> Iterator[None]:
    """ECMS (only ECMS runs may be made inside) picks its mode by cost, as before issue 15."""
    saved = _strategy.mode_plan
    _strategy.mode_plan = _cost_mode_plan
    try:
        yield
    finally:
        _strategy.mode_plan = saved


def _signed_shift(self: Any, mode: int, w_e: float, w_out: float,
                  events: list[str]) -> tuple[float, float]:
    """The pre-issue-19 booking (git show 36abeb7:plant/model.py): the jump in rotating
    kinetic energy, old minus new, signed, as the shift's "loss"; nothing supplied."""
    (a1, b1), _ = self._kin[self._mode]
    slip = a1 * w_e + b1 * w_out
    events.append("mode_shift" if abs(slip) <= self._sync_tol else "mode_shift_off_sync")
    return self._ke_rot(self._mode, w_e, w_out) - self._ke_rot(mode, w_e, w_out), 0.0


@contextlib.contextmanager
def signed_shift_booking() -> Iterator[None]:
    """Shifts booked as before issue 19: an off-sync shift could create energy."""
    saved = _model.Plant._shift_energy
    _model.Plant._shift_energy = _signed_shift  # type: ignore[method-assign]
    try:
        yield
    finally:
        _model.Plant._shift_energy = saved  # type: ignore[method-assign]


def make(v: Variant) -> tuple[PlantConfig, Any, Path]:
    cfg = PlantConfig.default()
    for sec, kv in v.plant.items():
        cfg = dc.replace(cfg, **{sec: dc.replace(getattr(cfg, sec), **kv)})
    c = build_calibration(cfg, band_reading=v.band_reading)
    for sec, kv in v.cal.items():
        c = dc.replace(c, **{sec: dc.replace(getattr(c, sec), **kv)})
    path = Path(tempfile.mkdtemp(prefix="ahs2-bench-")) / "cal.toml"
    c.save(path)
    return cfg, c, path


def balanced(v: Variant, cycle: str, strategy: str, rerun: bool = False,
             core: str = "python") -> tuple[Balance, RunResult | None]:
    """The balance of one run; with ``rerun`` also the run from the balanced start SOC.

    The cost-based mode choice was ECMS's only: RB (and A-ECMS, which came later) keep the
    mode rule in every variant."""
    cfg, c, path = make(v)
    cost = v.cost_mode and strategy == "ecms"
    with contextlib.ExitStack() as stack:
        if cost:
            stack.enter_context(cost_based_mode())
        if v.signed_shift:
            stack.enter_context(signed_shift_booking())
        b = find_balance(RunSpec(cycle, strategy, core=core), cfg, c, path)
        if not rerun:
            return b, None
        r = run_cycle(RunSpec(cycle, strategy, soc_init=b.soc_start, core=core), None,
                      plant_config=cfg,
                      calibration=c, calibration_path=path, out_dir=None)
    return b, r
