"""Component models from map files: engine fuel map, motor/generator efficiency map, battery pack.

All maps are read from CSV (same shape as the packaged ADVISOR files, see
``plant/data/README.md``), validated (errors name file, line and problem), scaled
as ADVISOR scales them (torque and speed axes; a pack by modules in series and
strings in parallel) and exposed as public float arrays (axes + grids) so the
calibration build can quantize them:

- :class:`EngineMap`: ``speed_axis_rpm``, ``torque_axis_nm``, ``fuel_rate_gps_grid``
  (shape ``(speed, torque)``), ``max_torque_speed_rpm`` / ``max_torque_curve_nm``.
- :class:`MotorMap`: ``speed_axis_rpm``, ``torque_axis_nm``, ``efficiency_grid``
  (motoring quadrant, shape ``(speed, torque)``), ``max_torque_speed_rpm`` /
  ``max_torque_curve_nm``.
- :class:`BatteryPack`: ``soc_axis``, ``voc_v``, ``r_dis_ohm``, ``r_chg_ohm`` (pack level).

Every lookup clamps at and beyond the map edges (no extrapolation). The array
methods accept numpy arrays (broadcasting); the ``*_at`` / ``*_scalar`` methods are
the allocation-free scalar paths the plant's step loop uses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from .config import (
    RPM_TO_RADPS,
    BatteryParams,
    EngineParams,
    MotorParams,
    PlantConfig,
    packaged_component,
)
from .csvio import (
    CsvTable,
    parse_numeric_csv,
    read_text,
    require_finite,
    require_increasing,
    require_range,
)
from .errors import ComponentFileError
from .lookup import FloatArray, Grid2D, Table1D

RADPS_TO_RPM = 30.0 / math.pi
J_PER_KWH = 3.6e6


def _ro(a: ArrayLike) -> FloatArray:
    out = np.array(a, dtype=float)
    out.setflags(write=False)
    return out


def _read(
    path: Path | None,
    section: str,
    name: str,
    required: tuple[str, ...],
    optional: tuple[str, ...] = (),
) -> CsvTable:
    text, source = read_text(
        path, None if path is not None else packaged_component(section, name), ComponentFileError
    )
    return parse_numeric_csv(text, source, required, optional, error=ComponentFileError)


def _grid_from_long(
    table: CsvTable, xcol: str, ycol: str, zcol: str
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Rectangular grid from long-form rows (x, y, z): every (x, y) pair exactly once."""
    err = ComponentFileError
    for c in (xcol, ycol, zcol):
        require_finite(table, c, err)
    x, y, z = table.columns[xcol], table.columns[ycol], table.columns[zcol]
    xs = np.unique(x)
    ys = np.unique(y)
    if xs.size < 2 or ys.size < 2:
        raise err(
            f"{table.source}, line {table.line_of(0)}: a map needs at least 2 {xcol} "
            f"and 2 {ycol} breakpoints, got {xs.size} x {ys.size}"
        )
    grid = np.full((xs.size, ys.size), np.nan)
    ix = np.searchsorted(xs, x)
    iy = np.searchsorted(ys, y)
    for row in range(len(table)):
        if not math.isnan(grid[ix[row], iy[row]]):
            raise err(
                f"{table.source}, line {table.line_of(row)}: duplicate point "
                f"{xcol}={x[row]:g}, {ycol}={y[row]:g}"
            )
        grid[ix[row], iy[row]] = z[row]
    holes = np.argwhere(np.isnan(grid))
    if holes.size:
        i, j = holes[0]
        raise err(
            f"{table.source}: map is not a full grid, no row for {xcol}={xs[i]:g}, "
            f"{ycol}={ys[j]:g} ({len(holes)} missing of {grid.size})"
        )
    return _ro(xs), _ro(ys), _ro(grid)


def _curve(table: CsvTable, xcol: str, ycol: str) -> tuple[FloatArray, FloatArray]:
    err = ComponentFileError
    require_finite(table, xcol, err)
    require_finite(table, ycol, err)
    require_increasing(table, xcol, err)
    require_range(table, xcol, err, low=0.0)
    require_range(table, ycol, err, low=0.0)
    if len(table) < 2:
        raise err(f"{table.source}, line {table.line_of(0)}: a curve needs at least 2 rows")
    return _ro(table.columns[xcol]), _ro(table.columns[ycol])


# ----------------------------------------------------------------------------- engine


class EngineMap:
    """Engine fuel map (g/s over speed x brake torque) and wide-open-throttle torque curve.

    The published BSFC map (g/kWh at 11 torque rows) is turned into a fuel-rate grid
    ``fuel_rate_gps = bsfc * T * w / 3.6e6`` on the scaled axes, and a zero-torque row
    is added by extending the fuel-rate line through the first two torque rows back to
    T = 0 (a Willans line; this is the unloaded, idling fuel rate, clamped >= 0).
    ADVISOR's torque scaling keeps BSFC as a function of *relative* torque, so the
    fuel rate scales with the torque scale.
    """

    def __init__(
        self,
        params: EngineParams,
        *,
        speed_axis_rpm: FloatArray,
        torque_axis_nm: FloatArray,
        fuel_rate_gps_grid: FloatArray,
        max_torque_speed_rpm: FloatArray,
        max_torque_curve_nm: FloatArray,
        sources: dict[str, str],
    ) -> None:
        self.params = params
        self.sources = dict(sources)
        self.speed_axis_rpm = _ro(speed_axis_rpm)
        self.torque_axis_nm = _ro(torque_axis_nm)
        self.fuel_rate_gps_grid = _ro(fuel_rate_gps_grid)
        self.max_torque_speed_rpm = _ro(max_torque_speed_rpm)
        self.max_torque_curve_nm = _ro(max_torque_curve_nm)
        self.min_running_speed_rpm = float(params.min_running_speed_rpm)
        self.max_speed_rpm = float(params.max_speed_rpm)
        self.lhv_j_per_kg = float(params.fuel_lhv_j_per_kg)
        self.torque_scale = float(params.torque_scale)
        self.speed_scale = float(params.speed_scale)
        #: scalar lookups on rad/s axes (the plant's hot path)
        self.fuel_lookup = Grid2D(
            self.speed_axis_rpm * RPM_TO_RADPS,
            self.torque_axis_nm,
            self.fuel_rate_gps_grid,
            "engine fuel map",
        )
        self.max_torque_lookup = Table1D(
            self.max_torque_speed_rpm * RPM_TO_RADPS, self.max_torque_curve_nm, "engine max torque"
        )

    # vectorised, rpm in (public API)
    def max_torque_nm(self, speed_rpm: ArrayLike) -> FloatArray:
        """Wide-open-throttle torque; clamped to the end values outside the curve's speeds."""
        return self.max_torque_lookup(np.asarray(speed_rpm, dtype=float) * RPM_TO_RADPS)

    def fuel_rate_gps(self, speed_rpm: ArrayLike, torque_nm: ArrayLike) -> FloatArray:
        """Fuel mass flow (g/s) at a running point; torque below 0 reads as 0; edges clamp."""
        t = np.maximum(np.asarray(torque_nm, dtype=float), 0.0)
        return self.fuel_lookup(np.asarray(speed_rpm, dtype=float) * RPM_TO_RADPS, t)

    def bsfc_g_per_kwh(self, speed_rpm: ArrayLike, torque_nm: ArrayLike) -> FloatArray:
        """Brake specific fuel consumption; NaN where the brake power is not positive."""
        w = np.asarray(speed_rpm, dtype=float) * RPM_TO_RADPS
        t = np.asarray(torque_nm, dtype=float)
        p = w * t
        fuel = self.fuel_rate_gps(speed_rpm, torque_nm)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(p > 0, fuel * J_PER_KWH / np.where(p > 0, p, 1.0), np.nan)

    def brake_efficiency(self, speed_rpm: ArrayLike, torque_nm: ArrayLike) -> FloatArray:
        """Brake power / fuel power (LHV); 0 where nothing useful comes out."""
        w = np.asarray(speed_rpm, dtype=float) * RPM_TO_RADPS
        p = w * np.asarray(torque_nm, dtype=float)
        fuel_w = self.fuel_rate_gps(speed_rpm, torque_nm) * 1e-3 * self.lhv_j_per_kg
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where((p > 0) & (fuel_w > 0), p / np.where(fuel_w > 0, fuel_w, 1.0), 0.0)

    @property
    def peak_power_w(self) -> float:
        """Peak of max_torque * speed over a fine sweep of the (clamped) curve."""
        w = (
            np.linspace(
                self.max_torque_speed_rpm[0],
                min(self.max_torque_speed_rpm[-1], self.max_speed_rpm),
                4001,
            )
            * RPM_TO_RADPS
        )
        return float(np.max(self.max_torque_lookup(w) * w))


def load_engine(params: EngineParams) -> EngineMap:
    """Read, validate and scale the engine maps named by ``params`` (packaged data if None)."""
    err = ComponentFileError
    fm = _read(
        params.fuel_map_file,
        "engine",
        "fuel_map_file",
        ("speed_rpm", "torque_nm"),
        ("bsfc_g_per_kwh", "bsfc_ug_per_ws"),
    )
    if "bsfc_g_per_kwh" in fm.columns:
        zcol = "bsfc_g_per_kwh"
    elif "bsfc_ug_per_ws" in fm.columns:
        zcol = "bsfc_ug_per_ws"
    else:
        raise err(f"{fm.source}, line 1: missing column 'bsfc_g_per_kwh' (or 'bsfc_ug_per_ws')")
    require_range(fm, "speed_rpm", err, low=0.0, low_inclusive=False)
    require_range(fm, "torque_nm", err, low=0.0, low_inclusive=False)
    require_finite(fm, zcol, err)
    require_range(fm, zcol, err, low=0.0, low_inclusive=False)
    speeds, torques, bsfc = _grid_from_long(fm, "speed_rpm", "torque_nm", zcol)
    if zcol == "bsfc_ug_per_ws":
        bsfc = _ro(bsfc * 3.6)
    tq = _read(params.max_torque_file, "engine", "max_torque_file", ("speed_rpm", "max_torque_nm"))
    tq_speed, tq_curve = _curve(tq, "speed_rpm", "max_torque_nm")

    speed_axis = speeds * params.speed_scale
    torque_rows = torques * params.torque_scale
    w = speed_axis[:, None] * RPM_TO_RADPS
    fuel = bsfc * torque_rows[None, :] * w / J_PER_KWH
    t1, t2 = torque_rows[0], torque_rows[1]
    f0 = fuel[:, 0] - (fuel[:, 1] - fuel[:, 0]) * t1 / (t2 - t1)
    fuel_grid = np.column_stack([np.maximum(f0, 0.0), fuel])
    torque_axis = np.concatenate([[0.0], torque_rows])
    return EngineMap(
        params,
        speed_axis_rpm=speed_axis,
        torque_axis_nm=torque_axis,
        fuel_rate_gps_grid=fuel_grid,
        max_torque_speed_rpm=tq_speed * params.speed_scale,
        max_torque_curve_nm=tq_curve * params.torque_scale,
        sources={"fuel_map": fm.source, "max_torque": tq.source},
    )


# ----------------------------------------------------------------------------- motor


class MotorMap:
    """One motor/generator with its inverter (MG1 and MG2 share the spec, section 2.7).

    ``efficiency_grid`` is the file's motoring-quadrant efficiency (speed >= 0,
    torque >= 0) on the scaled axes, as published. Two power conventions
    (``params.power_model``):

    **"eq18"** (default): the paper's eq (18) as it means it, ``P_ac = T w eta^-K``
    with K = +1 motoring and K = -1 generating, i.e. ``T w / eta`` when ``T w > 0``
    and ``T w eta`` when ``T w < 0`` (the printed ``eta^K`` has the sign of the
    exponent the wrong way round: with it a motor would draw *less* than its shaft
    power). Zero torque (or zero speed) draws zero. ``eta`` is interpolated from
    ``eta_grid``: the published grid with its placeholder rows/column (0.3 at zero
    speed, zero torque and PM58's 4000 rpm row) replaced by the nearest data row /
    column, so the placeholders never leak into interpolation.

    **"advisor_loss_grid"**: as ADVISOR does (its ``MC_*.m`` files), the efficiency
    is converted into a **loss-power grid** ``loss_grid_w`` and that is interpolated:

    - where speed > 0 and torque > 0: ``L = T w (1/eta - 1)``;
    - the zero-torque column takes the losses of the lowest positive torque, and the
      zero-speed row those of the lowest positive speed (ADVISOR's assumptions; the
      file's 0.3 entries there are placeholders, not data);
    - a row at a speed where the max-torque curve is 0 (PM58's 4000 rpm row, all 0.3:
      nothing can run there) takes the losses of the row below; this plant's own
      rule, so the placeholder does not leak into the 9375-10000 rpm band.

    Losses are symmetric in torque and speed: generating uses the *same loss power*
    as motoring at -T (SPEC 3, ADVISOR). The machine's AC power is
    ``P_ac = T w + L(|w|, |T|)`` in every quadrant (motoring equals eq 18 only where
    the loss grid is the file's; generating gives ``-|T w|(2 - 1/eta)``, below eq
    18's ``-|T w| eta``; a spinning machine pays the no-load loss). The one node at
    zero speed *and* zero torque is 0 (a machine at rest and unloaded draws
    nothing), so losses fade continuously towards rest.

    In both, ``machine_loss_w`` is ``P_ac - T w`` (>= 0). The inverter (eq 20's
    eta_con) gives the DC power ``P_dc = P_ac / eta_con`` when ``P_ac > 0`` and
    ``P_ac * eta_con`` otherwise.
    """

    def __init__(
        self,
        params: MotorParams,
        *,
        speed_axis_rpm: FloatArray,
        torque_axis_nm: FloatArray,
        efficiency_grid: FloatArray,
        max_torque_speed_rpm: FloatArray,
        max_torque_curve_nm: FloatArray,
        torque_scale: float,
        sources: dict[str, str],
    ) -> None:
        self.params = params
        self.sources = dict(sources)
        self.speed_axis_rpm = _ro(speed_axis_rpm)
        self.torque_axis_nm = _ro(torque_axis_nm)
        self.efficiency_grid = _ro(efficiency_grid)
        self.max_torque_speed_rpm = _ro(max_torque_speed_rpm)
        self.max_torque_curve_nm = _ro(max_torque_curve_nm)
        self.torque_scale = float(torque_scale)
        self.speed_scale = float(params.speed_scale)
        self.max_speed_rpm = float(params.max_speed_rpm)
        self.max_speed_radps = self.max_speed_rpm * RPM_TO_RADPS
        self.inverter_efficiency = float(params.inverter_efficiency)
        grid_args = (
            self.speed_axis_rpm,
            self.torque_axis_nm,
            self.efficiency_grid,
            np.interp(self.speed_axis_rpm, self.max_torque_speed_rpm, self.max_torque_curve_nm),
        )
        w_axis = self.speed_axis_rpm * RPM_TO_RADPS
        self.loss_grid_w = _ro(loss_grid_from_efficiency(*grid_args))
        self.loss_lookup = Grid2D(w_axis, self.torque_axis_nm, self.loss_grid_w, "motor loss map")
        self.eta_grid = _ro(efficiency_placeholders_filled(*grid_args))
        self.eta_lookup = Grid2D(w_axis, self.torque_axis_nm, self.eta_grid, "motor eta map")
        self.eq18 = params.power_model == "eq18"
        self.max_torque_lookup = Table1D(
            self.max_torque_speed_rpm * RPM_TO_RADPS, self.max_torque_curve_nm, "motor max torque"
        )
        # bound once: power_at runs 2-4 times a step
        self._eta_at = self.eta_lookup.at
        self._loss_at = self.loss_lookup.at

    @property
    def peak_torque_nm(self) -> float:
        return float(np.max(self.max_torque_curve_nm))

    @property
    def peak_power_w(self) -> float:
        return _curve_peak_power(self.max_torque_speed_rpm, self.max_torque_curve_nm, 1.0, 1.0)

    def max_torque_nm(self, speed_rpm: ArrayLike) -> FloatArray:
        """Torque limit (same magnitude motoring and generating); 0 beyond ``max_speed_rpm``."""
        s = np.abs(np.asarray(speed_rpm, dtype=float))
        t = self.max_torque_lookup(s * RPM_TO_RADPS)
        return np.where(s > self.max_speed_rpm, 0.0, t)

    def machine_loss_w(self, speed_rpm: ArrayLike, torque_nm: ArrayLike) -> FloatArray:
        """Machine loss power ``P_ac - T w`` (>= 0) at (speed, torque); edges clamp."""
        w = np.asarray(speed_rpm, dtype=float) * RPM_TO_RADPS
        t = np.asarray(torque_nm, dtype=float)
        if not self.eq18:
            return self.loss_lookup(np.abs(w), np.abs(t))
        pm = t * w
        eta = self.eta_lookup(np.abs(w), np.abs(t))
        return np.where(pm > 0, pm * (1.0 / eta - 1.0), -pm * (1.0 - eta))

    def efficiency(self, speed_rpm: ArrayLike, torque_nm: ArrayLike) -> FloatArray:
        """Efficiency at the point, ``|T w| / (|T w| + L)`` ("eq18": eta in both
        quadrants); NaN without mechanical power."""
        w = np.asarray(speed_rpm, dtype=float) * RPM_TO_RADPS
        t = np.asarray(torque_nm, dtype=float)
        pm = np.abs(w * t)
        if self.eq18:
            return np.where(pm > 0, self.eta_lookup(np.abs(w), np.abs(t)), np.nan)
        loss = self.machine_loss_w(speed_rpm, torque_nm)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(pm > 0, pm / (pm + loss), np.nan)

    def elec_power_w(self, speed_rpm: ArrayLike, torque_nm: ArrayLike) -> FloatArray:
        """DC-side electrical power (inverter included); positive = drawn from the battery."""
        w = np.asarray(speed_rpm, dtype=float) * RPM_TO_RADPS
        p_ac = np.asarray(torque_nm, dtype=float) * w + self.machine_loss_w(speed_rpm, torque_nm)
        e = self.inverter_efficiency
        return np.where(p_ac > 0, p_ac / e, p_ac * e)

    def power_at(self, speed_radps: float, torque_nm: float) -> tuple[float, float, float]:
        """Scalar path: (DC power, machine loss, inverter loss) in W at (rad/s, N m)."""
        if torque_nm == 0.0 and speed_radps == 0.0:
            return 0.0, 0.0, 0.0
        pm = torque_nm * speed_radps
        if self.eq18:
            eta = self._eta_at(abs(speed_radps), abs(torque_nm))
            p_ac = pm / eta if pm > 0.0 else pm * eta
            loss = p_ac - pm
        else:
            loss = self._loss_at(abs(speed_radps), abs(torque_nm))
            p_ac = pm + loss
        e = self.inverter_efficiency
        p_dc = p_ac / e if p_ac > 0.0 else p_ac * e
        return p_dc, loss, p_dc - p_ac

    def max_torque_at(self, speed_radps: float) -> float:
        """Scalar torque limit at |speed| (rad/s); 0 beyond the speed limit."""
        s = abs(speed_radps)
        if s > self.max_speed_radps:
            return 0.0
        return self.max_torque_lookup.at(s)


def _fill_placeholder_cells(
    grid: np.ndarray,
    speed_axis_rpm: np.ndarray,
    torque_axis_nm: np.ndarray,
    max_torque_at_speeds_nm: np.ndarray,
) -> tuple[np.ndarray, int, int]:
    """Copy the nearest data column / row into ADVISOR's placeholder cells (in place).

    The zero-torque column takes the lowest positive torque's, the zero-speed row the
    lowest positive speed's, and a row at a speed where the torque limit is 0 (PM58's
    4000 rpm row, all 0.3: nothing can run there) the row below, so the placeholder does
    not leak into the band below it. Returns the grid and the first data column / row.
    """
    pos_t = np.flatnonzero(torque_axis_nm > 0)
    pos_w = np.flatnonzero(speed_axis_rpm > 0)
    if pos_t.size == 0 or pos_w.size == 0:
        raise ValueError("efficiency map needs positive speeds and torques")
    jt, iw = int(pos_t[0]), int(pos_w[0])
    grid[:, :jt] = grid[:, [jt]]
    grid[:iw, :] = grid[[iw], :]
    for i in range(1, grid.shape[0]):
        if max_torque_at_speeds_nm[i] <= 0.0 and i > iw:
            grid[i, :] = grid[i - 1, :]
    return grid, jt, iw


def loss_grid_from_efficiency(
    speed_axis_rpm: np.ndarray,
    torque_axis_nm: np.ndarray,
    efficiency: np.ndarray,
    max_torque_at_speeds_nm: np.ndarray,
) -> FloatArray:
    """ADVISOR's efficiency -> loss-power conversion (see :class:`MotorMap`)."""
    w = speed_axis_rpm * RPM_TO_RADPS
    t = torque_axis_nm
    loss = np.abs(t[None, :] * w[:, None]) * (1.0 / efficiency - 1.0)
    loss, jt, iw = _fill_placeholder_cells(loss, speed_axis_rpm, t, max_torque_at_speeds_nm)
    loss[:iw, :jt] = 0.0  # at rest and unloaded: nothing drawn (inverter off)
    return _ro(loss)


def efficiency_placeholders_filled(
    speed_axis_rpm: np.ndarray,
    torque_axis_nm: np.ndarray,
    efficiency: np.ndarray,
    max_torque_at_speeds_nm: np.ndarray,
) -> FloatArray:
    """The published efficiency grid with its placeholder cells replaced, for eq (18).

    There eq (18)'s power is 0 (zero torque or speed) or unreachable, but a bilinear
    lookup next to them would mix the 0.3 placeholder in (see :func:`_fill_placeholder_cells`).
    """
    eta = np.array(efficiency, dtype=float)
    eta, _, _ = _fill_placeholder_cells(
        eta, speed_axis_rpm, torque_axis_nm, max_torque_at_speeds_nm
    )
    return _ro(eta)


def _curve_peak_power(
    speed_rpm: np.ndarray, torque_nm: np.ndarray, speed_scale: float, torque_scale: float
) -> float:
    w = np.linspace(speed_rpm[0], speed_rpm[-1], 8001)
    w = np.union1d(w, speed_rpm)
    t = np.interp(w, speed_rpm, torque_nm)
    return float(np.max(t * w) * RPM_TO_RADPS * speed_scale * torque_scale)


def load_motor(params: MotorParams) -> MotorMap:
    """Read, validate and scale the motor maps named by ``params`` (packaged data if None)."""
    err = ComponentFileError
    em = _read(
        params.efficiency_file, "motor", "efficiency_file", ("speed_rpm", "torque_nm", "efficiency")
    )
    require_finite(em, "speed_rpm", err)
    require_finite(em, "torque_nm", err)
    require_range(em, "speed_rpm", err, low=0.0, what="motoring quadrant only")
    require_range(em, "torque_nm", err, low=0.0, what="motoring quadrant only")
    require_finite(em, "efficiency", err)
    require_range(em, "efficiency", err, low=0.0, high=1.0, low_inclusive=False)
    speeds, torques, eff = _grid_from_long(em, "speed_rpm", "torque_nm", "efficiency")
    tq = _read(params.max_torque_file, "motor", "max_torque_file", ("speed_rpm", "max_torque_nm"))
    tq_speed, tq_curve = _curve(tq, "speed_rpm", "max_torque_nm")
    raw_peak = _curve_peak_power(tq_speed, tq_curve, params.speed_scale, 1.0)
    if raw_peak <= 0:
        raise err(f"{tq.source}: max torque curve has no positive power")
    torque_scale = params.peak_power_w / raw_peak
    return MotorMap(
        params,
        speed_axis_rpm=speeds * params.speed_scale,
        torque_axis_nm=torques * torque_scale,
        efficiency_grid=eff,
        max_torque_speed_rpm=tq_speed * params.speed_scale,
        max_torque_curve_nm=tq_curve * torque_scale,
        torque_scale=torque_scale,
        sources={"efficiency": em.source, "max_torque": tq.source},
    )


# ----------------------------------------------------------------------------- battery


class BatteryPack:
    """Rint pack (eqs 19-24) from one module's Voc(SOC), R_dis(SOC), R_chg(SOC).

    Pack values: ``Voc = n_s * Voc_module``, ``R = n_s * R_module / n_p``, capacity
    ``n_p * C_module``. Power is at the terminals, positive = discharge; current is
    positive when discharging. Charge resistance applies when the power is negative.
    """

    def __init__(
        self,
        params: BatteryParams,
        *,
        soc_axis: FloatArray,
        module_voc_v: FloatArray,
        module_r_dis_ohm: FloatArray,
        module_r_chg_ohm: FloatArray,
        source: str,
    ) -> None:
        self.params = params
        self.source = source
        ns, npar = params.modules_in_series, params.strings_in_parallel
        self.modules_in_series = ns
        self.strings_in_parallel = npar
        self.soc_axis = _ro(soc_axis)
        self.module_voc_v = _ro(module_voc_v)
        self.module_r_dis_ohm = _ro(module_r_dis_ohm)
        self.module_r_chg_ohm = _ro(module_r_chg_ohm)
        self.voc_v = _ro(module_voc_v * ns)
        self.r_dis_ohm = _ro(module_r_dis_ohm * ns / npar)
        self.r_chg_ohm = _ro(module_r_chg_ohm * ns / npar)
        self.capacity_ah = float(params.module_capacity_ah * npar)
        self.capacity_c = self.capacity_ah * 3600.0
        self.coulombic_efficiency = float(params.coulombic_efficiency)
        self.soc_min = float(params.soc_min)
        self.soc_max = float(params.soc_max)
        self.max_discharge_power_w = float(params.max_discharge_power_w)
        self.max_charge_power_w = float(params.max_charge_power_w)
        self.voc_lookup = Table1D(self.soc_axis, self.voc_v, "battery Voc")
        self.r_dis_lookup = Table1D(self.soc_axis, self.r_dis_ohm, "battery R_dis")
        self.r_chg_lookup = Table1D(self.soc_axis, self.r_chg_ohm, "battery R_chg")
        # cumulative chemical energy at the breakpoints: Q * integral of Voc dSOC
        seg = 0.5 * (self.voc_v[1:] + self.voc_v[:-1]) * np.diff(self.soc_axis)
        self._energy_at_breaks = _ro(np.concatenate([[0.0], np.cumsum(seg)]) * self.capacity_c)

    @property
    def nominal_voltage_v(self) -> float:
        return self.voc_lookup.at(0.5)

    @property
    def energy_capacity_wh(self) -> float:
        return (
            float(
                self.chemical_energy_j(self.soc_axis[-1]) - self.chemical_energy_j(self.soc_axis[0])
            )
            / 3600.0
        )

    def open_circuit_voltage_v(self, soc: ArrayLike) -> FloatArray:
        return self.voc_lookup(soc)

    def resistance_ohm(self, soc: ArrayLike, power_w: ArrayLike) -> FloatArray:
        """R_dis where power >= 0 (discharge), R_chg where power < 0."""
        p = np.asarray(power_w, dtype=float)
        return np.where(p >= 0, self.r_dis_lookup(soc), self.r_chg_lookup(soc))

    def discharge_power_limit_w(self, soc: ArrayLike) -> FloatArray:
        """min(max discharge power, Voc^2 / (4 R_dis)); 0 when empty (SOC <= 0)."""
        s = np.asarray(soc, dtype=float)
        voc = self.voc_lookup(s)
        lim = np.minimum(self.max_discharge_power_w, voc * voc / (4.0 * self.r_dis_lookup(s)))
        return np.where(s <= 0.0, 0.0, lim)

    def charge_power_limit_w(self, soc: ArrayLike) -> FloatArray:
        """Magnitude of the largest charging power; 0 when full (SOC >= 1)."""
        s = np.asarray(soc, dtype=float)
        return np.where(s >= 1.0, 0.0, self.max_charge_power_w + 0.0 * s)

    def current_a(self, power_w: ArrayLike, soc: ArrayLike) -> FloatArray:
        """Terminal current for a terminal power (eq 22, the root that -> 0 as P -> 0).

        ``I = (Voc - sqrt(Voc^2 - 4 R P)) / (2 R)`` written as
        ``I = 2 P / (Voc + sqrt(Voc^2 - 4 R P))``, which has no cancellation at small P.
        A power past ``Voc^2 / (4 R)`` is clipped to it (the current at maximum power).
        """
        p = np.asarray(power_w, dtype=float)
        voc = self.voc_lookup(soc)
        r = self.resistance_ohm(soc, p)
        disc = np.maximum(voc * voc - 4.0 * r * p, 0.0)
        return 2.0 * np.minimum(p, voc * voc / (4.0 * r)) / (voc + np.sqrt(disc))

    def terminal_voltage_v(self, power_w: ArrayLike, soc: ArrayLike) -> FloatArray:
        p = np.asarray(power_w, dtype=float)
        return self.voc_lookup(soc) - self.resistance_ohm(soc, p) * self.current_a(p, soc)

    def efficiency(self, power_w: ArrayLike, soc: ArrayLike) -> FloatArray:
        """Eq (24): P / (Voc I) discharging; (Voc I) / P charging (both <= 1); 1 at P = 0."""
        p = np.asarray(power_w, dtype=float)
        i = self.current_a(p, soc)
        vi = self.voc_lookup(soc) * i
        with np.errstate(divide="ignore", invalid="ignore"):
            out = np.where(p > 0, p / vi, vi / p)
        return np.where(p == 0, 1.0, out)

    def chemical_energy_j(self, soc: ArrayLike) -> FloatArray:
        """Energy stored above SOC = soc_axis[0]: ``Q * integral Voc(s) ds`` (exact for the
        piecewise-linear Voc; clamped outside the axis like every lookup)."""
        s = np.clip(np.asarray(soc, dtype=float), self.soc_axis[0], self.soc_axis[-1])
        k = np.clip(np.searchsorted(self.soc_axis, s, side="right") - 1, 0, self.soc_axis.size - 2)
        s0 = self.soc_axis[k]
        v0 = self.voc_v[k]
        v = self.voc_lookup(s)
        return np.asarray(
            self._energy_at_breaks[k] + 0.5 * (v0 + v) * (s - s0) * self.capacity_c, dtype=float
        )

    # scalar paths for the step loop
    def current_at(self, power_w: float, soc: float) -> tuple[float, float, float]:
        """Scalar: (current A, Voc V, R ohm) for a terminal power (stable root, clipped)."""
        voc = self.voc_lookup.at(soc)
        r = self.r_dis_lookup.at(soc) if power_w >= 0.0 else self.r_chg_lookup.at(soc)
        return self.current_from(power_w, voc, r), voc, r

    @staticmethod
    def current_from(power_w: float, voc: float, r: float) -> float:
        """Scalar: the current of :meth:`current_at` from the Voc and R already looked up."""
        p = min(power_w, voc * voc / (4.0 * r))
        disc = voc * voc - 4.0 * r * p
        return 2.0 * p / (voc + math.sqrt(disc if disc > 0.0 else 0.0))

    def power_limits_at(self, soc: float) -> tuple[float, float]:
        """Scalar: (most negative = charging limit, most positive = discharging limit) in W."""
        _, _, p_lo, p_hi = self.state_at(soc)
        return p_lo, p_hi

    def state_at(self, soc: float) -> tuple[float, float, float, float]:
        """Scalar: (Voc, R_dis, charging limit, discharging limit) at ``soc``, each table
        looked up once, so the step loop can reuse Voc and R_dis for the step's current."""
        voc = self.voc_lookup.at(soc)
        r_dis = self.r_dis_lookup.at(soc)
        p_dis = 0.0 if soc <= 0.0 else min(self.max_discharge_power_w, voc * voc / (4.0 * r_dis))
        p_chg = 0.0 if soc >= 1.0 else self.max_charge_power_w
        return voc, r_dis, -p_chg, p_dis


def load_battery(params: BatteryParams) -> BatteryPack:
    """Read, validate and scale the battery module file named by ``params``."""
    err = ComponentFileError
    bt = _read(
        params.module_file,
        "battery",
        "module_file",
        ("soc", "voc_v", "r_discharge_ohm", "r_charge_ohm"),
    )
    for c in ("soc", "voc_v", "r_discharge_ohm", "r_charge_ohm"):
        require_finite(bt, c, err)
    require_increasing(bt, "soc", err)
    require_range(bt, "soc", err, low=0.0, high=1.0)
    require_range(bt, "voc_v", err, low=0.0, low_inclusive=False)
    require_range(bt, "r_discharge_ohm", err, low=0.0, low_inclusive=False)
    require_range(bt, "r_charge_ohm", err, low=0.0, low_inclusive=False)
    if len(bt) < 2:
        raise err(f"{bt.source}, line {bt.line_of(0)}: battery table needs at least 2 SOC rows")
    return BatteryPack(
        params,
        soc_axis=bt.columns["soc"],
        module_voc_v=bt.columns["voc_v"],
        module_r_dis_ohm=bt.columns["r_discharge_ohm"],
        module_r_chg_ohm=bt.columns["r_charge_ohm"],
        source=bt.source,
    )


@dataclass(frozen=True, eq=False)
class Components:
    """The loaded component models of one plant configuration."""

    engine: EngineMap
    motor: MotorMap
    battery: BatteryPack

    def files(self) -> dict[str, str]:
        """The files the maps were read from (user paths or ``plant:data/...``)."""
        return {
            "engine_fuel_map": self.engine.sources["fuel_map"],
            "engine_max_torque": self.engine.sources["max_torque"],
            "motor_efficiency": self.motor.sources["efficiency"],
            "motor_max_torque": self.motor.sources["max_torque"],
            "battery_module": self.battery.source,
        }


def load_components(config: PlantConfig) -> Components:
    """Load engine, motor (MG1 = MG2) and battery maps of ``config``."""
    return Components(
        engine=load_engine(config.engine),
        motor=load_motor(config.motor),
        battery=load_battery(config.battery),
    )
