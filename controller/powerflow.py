"""Electrical side of an operating point, from the quantized tables, and its feasibility.

For a set of points (mode, engine speed/torque, output speed/torque) this computes the MG
speeds and torques (eqs 5-12), each machine's electrical power from ``mg_elec_power``, the
battery power ``P_batt = P_MG1 + P_MG2`` (eq 20, positive = discharge), the battery's
internal ("chemical") power ``Voc * I`` with the physical root of eq (22), and a
non-negative *violation* that is 0 exactly when every limit holds:

* MG speed ``|n_MG| <= mg_speed_max_rpm``; MG torque ``|T_MG| <= mg_max_torque(|n_MG|)``;
  MG mechanical power ``|T_MG w_MG| <= mg_power_max_w`` (eq 30)
* battery ``batt_power_min_w <= P_batt <= min(batt_power_max_w, Voc^2 / (4 R_dis))`` (eq 28)
* SOC window (eq 27): at ``soc <= soc_min`` no discharge (``P_batt > 0``), at
  ``soc >= soc_max`` no charge (``P_batt < 0``)
* engine terms (speed window, ``T_e <= engine_max_torque(n_e)``, power <= eng_power_max_w,
  eq 29) are passed in by the caller (ECMS precomputes them per candidate)

Each term is normalised by its limit, so the violation also ranks infeasible points (the
ECMS fallback picks the least-violating one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from .calibration import Calibration
from .frozen import fast_init
from .kinematics import (
    RPM_PER_RADPS,
    mg_speeds,
    mg_torques,
    mode_speeds,
    mode_torques,
    speeds_by_mode,
    torques_by_mode,
)
from .tables import AxisBatch

FloatArray = npt.NDArray[np.float64]
_EV_MODES = np.array([1, 2])
_sqrt = math.sqrt
_copysign = math.copysign


@fast_init
@dataclass(frozen=True)
class BatteryState:
    soc: float
    voc_v: float
    r_dis_ohm: float
    r_chg_ohm: float
    p_max_w: float      # discharge limit: min(batt_power_max_w, Voc^2 / (4 R_dis))
    p_min_w: float      # charge limit (negative)


def _same(a: Any, b: Any) -> bool:
    """``a`` and ``b`` are the same float to the bit, for the one-entry caches below (``==``
    alone takes -0.0 for 0.0, and an int or numpy scalar for a float)."""
    return (type(a) is float and type(b) is float and a == b
            and (a != 0.0 or _copysign(1.0, a) == _copysign(1.0, b)))


#: the last call's (calibration, soc, state): the SOC comes off CAN in steps of 2e-5, so
#: about two steps in five of a city cycle ask for the state just computed
_LAST_BATT: tuple[Any, float, Any] = (None, math.nan, None)


def battery_state(cal: Calibration, soc: float) -> BatteryState:
    """The battery's state at ``soc``; a call like the last returns the last one's result
    (a frozen value: the same numbers, computed once)."""
    global _LAST_BATT
    last_cal, last_soc, last = _LAST_BATT
    if last_cal is cal and _same(soc, last_soc):
        return last
    batt = _battery_state(cal, soc)
    _LAST_BATT = (cal, soc, batt)  # one rebind: another thread sees the old entry or this
    return batt


def _battery_state(cal: Calibration, soc: float) -> BatteryState:
    t = cal.tables
    voc = t.batt_voc.lookup(soc)
    r_dis = max(t.batt_r_dis.lookup(soc), 1e-6)
    r_chg = max(t.batt_r_chg.lookup(soc), 1e-6)
    p_max = min(cal.limits.batt_power_max_w, voc * voc / (4.0 * r_dis))
    return BatteryState(soc, voc, r_dis, r_chg, p_max, cal.limits.batt_power_min_w)


def chemical_power(batt: BatteryState, p_batt_w: Any) -> Any:
    """``Voc * I`` with ``I = 2P / (Voc + sqrt(Voc^2 - 4 R P))`` (the root that -> 0 with P).

    R is R_dis for P > 0 and R_chg for P < 0; beyond Voc^2/(4 R_dis) the root is clamped at
    the maximum-power point (such points are infeasible anyway).
    """
    p = np.asarray(p_batt_w, dtype=np.float64)
    # 4 R chosen per point (4.0 * R is exact, so this is (4.0 * R) * P as written)
    disc = batt.voc_v * batt.voc_v - np.where(p > 0.0, 4.0 * batt.r_dis_ohm,
                                              4.0 * batt.r_chg_ohm) * p
    current = 2.0 * p / (batt.voc_v + np.sqrt(np.maximum(disc, 0.0)))
    return batt.voc_v * current


@dataclass(frozen=True)
class PowerFlow:
    mode: Any
    w_mg1_radps: FloatArray
    w_mg2_radps: FloatArray
    t_mg1_nm: FloatArray
    t_mg2_nm: FloatArray
    p_mg1_w: FloatArray
    p_mg2_w: FloatArray
    p_batt_w: FloatArray
    p_chem_w: FloatArray
    violation: FloatArray

    @property
    def feasible(self) -> npt.NDArray[np.bool_]:
        return self.violation <= 0.0


def evaluate(cal: Calibration, batt: BatteryState, mode: Any, w_e_radps: Any, t_e_nm: Any,
             w_out_radps: float, t_out_nm: float, engine_violation: Any = 0.0) -> PowerFlow:
    pt, lim, tab = cal.powertrain, cal.limits, cal.tables
    w1, w2 = mg_speeds(mode, w_e_radps, w_out_radps, pt.i1, pt.i2)
    t1, t2 = mg_torques(mode, t_e_nm, t_out_nm, pt.i1, pt.i2)
    w1, w2, t1, t2 = (np.atleast_1d(np.asarray(a, dtype=np.float64))
                      for a in np.broadcast_arrays(w1, w2, t1, t2))
    k = w1.size
    # both machines in one pass over the tables
    w12 = np.concatenate([w1, w2])
    t12 = np.concatenate([t1, t2])
    n12 = w12 * RPM_PER_RADPS
    p12 = tab.mg_elec_power.lookup_array(n12, t12)
    an = np.abs(n12)
    v12 = np.maximum(an - lim.mg_speed_max_rpm, 0.0) * (1.0 / lim.mg_speed_max_rpm)
    v12 += np.maximum(np.abs(t12) - tab.mg_max_torque.lookup_array(an), 0.0) * (1.0 / _t_ref(cal))
    v12 += np.maximum(np.abs(t12 * w12) - lim.mg_power_max_w, 0.0) * (1.0 / lim.mg_power_max_w)
    p1, p2 = p12[:k], p12[k:]
    p_batt = p1 + p2
    viol = v12[:k] + v12[k:]
    viol += engine_violation
    _add_battery_violation(cal, batt, p_batt, viol)
    return PowerFlow(mode, w1, w2, t1, t2, p1, p2, p_batt, chemical_power(batt, p_batt), viol)


def ev_points(cal: Calibration, batt: BatteryState, w_out_radps: float,
              t_out_nm: float) -> tuple[float, ...]:
    """:func:`evaluate_ev`'s numbers as floats, for a caller that needs no arrays:
    ``(w1_m1, w1_m2, w2_m1, w2_m2, t1_m1, t1_m2, t2, p1_m1, p1_m2, p2_m1, p2_m2,
    p_batt_m1, p_batt_m2, viol_m1, viol_m2)``.

    Each float operation is the one numpy makes element-wise in :func:`evaluate` (IEEE
    doubles, the same order); ``max(x, 0.0)`` (written out) stands for ``np.maximum`` (the
    same value, NaN included). The machines' part depends on the output point alone: a call
    at the last call's point (standing, coasting: about a step in four of a city cycle)
    reuses it."""
    global _LAST_EV
    last_cal, last_w, last_t, m = _LAST_EV
    if not (last_cal is cal and _same(w_out_radps, last_w) and _same(t_out_nm, last_t)):
        m = _ev_machines(cal, w_out_radps, t_out_nm)
        _LAST_EV = (cal, w_out_radps, t_out_nm, m)
    pb1, pb2 = m[7] + m[9], m[8] + m[10]
    v1, v2 = _battery_violation_pair(cal, batt, pb1, pb2, m[11], m[12])
    return (*m[:11], pb1, pb2, v1, v2)


#: the last call's (calibration, w_out, t_out, machine figures) for :func:`ev_points`
_LAST_EV: tuple[Any, float, float, Any] = (None, math.nan, math.nan, None)


def _ev_machines(cal: Calibration, w_out_radps: float, t_out_nm: float) -> tuple[float, ...]:
    """:func:`ev_points` without the battery: ``(w1_m1, w1_m2, w2_m1, w2_m2, t1_m1, t1_m2,
    t2, p1_m1, p1_m2, p2_m1, p2_m2, viol_m1, viol_m2)``, the violations the machines'."""
    pt, lim, tab = cal.powertrain, cal.limits, cal.tables
    w1_m1, w2_m1, w1_m2, w2_m2 = speeds_by_mode(0.0, w_out_radps, pt.i1, pt.i2)
    t1_m1, t1_m2, t2 = torques_by_mode(0.0, t_out_nm, pt.i1, pt.i2)
    t2 = t2 + 0.0  # as mg_torques
    n_max, p_max = lim.mg_speed_max_rpm, lim.mg_power_max_w
    inv_n, inv_t, inv_p = 1.0 / n_max, 1.0 / _t_ref(cal), 1.0 / p_max
    elec, t_lim = tab.mg_elec_power.lookup, tab.mg_max_torque.lookup
    p: list[float] = []
    v: list[float] = []
    # ``0.0 if x < 0.0 else x`` is ``max(x, 0.0)`` written out (max keeps its first
    # argument unless the second is greater: NaN and -0.0 stay), without 12 calls a step
    for w, t in ((w1_m1, t1_m1), (w1_m2, t1_m2), (w2_m1, t2), (w2_m2, t2)):  # MG1 x2, MG2 x2
        n = w * RPM_PER_RADPS
        an = abs(n)
        p.append(elec(n, t))
        x = an - n_max
        viol = (0.0 if x < 0.0 else x) * inv_n
        x = abs(t) - t_lim(an)
        viol += (0.0 if x < 0.0 else x) * inv_t
        x = abs(t * w) - p_max
        viol += (0.0 if x < 0.0 else x) * inv_p
        v.append(viol)
    v1 = v[0] + v[2] + 0.0  # + evaluate's engine_violation
    v2 = v[1] + v[3] + 0.0
    return (w1_m1, w1_m2, w2_m1, w2_m2, t1_m1, t1_m2, t2, p[0], p[1], p[2], p[3], v1, v2)


def _battery_violation_pair(cal: Calibration, batt: BatteryState, pb1: float, pb2: float,
                            v1: float, v2: float) -> tuple[float, float]:
    """:func:`_add_battery_violation` on two floats, term by term."""
    lim = cal.limits
    p_max, p_min = batt.p_max_w, batt.p_min_w
    d_max, d_min = max(p_max, 1.0), max(-p_min, 1.0)
    # max(x, 0.0) written out, as in _ev_machines
    x = pb1 - p_max
    v1 += (0.0 if x < 0.0 else x) / d_max
    x = pb2 - p_max
    v2 += (0.0 if x < 0.0 else x) / d_max
    x = p_min - pb1
    v1 += (0.0 if x < 0.0 else x) / d_min
    x = p_min - pb2
    v2 += (0.0 if x < 0.0 else x) / d_min
    if batt.soc <= lim.soc_min:   # no further discharge
        v1 += 1e-6 + pb1 / d_max if pb1 > 0.0 else 0.0
        v2 += 1e-6 + pb2 / d_max if pb2 > 0.0 else 0.0
    if batt.soc >= lim.soc_max:   # no further charge
        v1 += 1e-6 - pb1 / d_min if pb1 < 0.0 else 0.0
        v2 += 1e-6 - pb2 / d_min if pb2 < 0.0 else 0.0
    return v1, v2


def chemical_power_scalar(batt: BatteryState, p: float) -> float:
    """:func:`chemical_power` of one float, operation for operation."""
    voc = batt.voc_v
    r = batt.r_dis_ohm if p > 0.0 else batt.r_chg_ohm
    return voc * (2.0 * p / (voc + _sqrt(max(voc * voc - 4.0 * r * p, 0.0))))


def evaluate_ev(cal: Calibration, batt: BatteryState, w_out_radps: float,
                t_out_nm: float) -> PowerFlow:
    """:func:`evaluate` of the engine at rest in modes 1 and 2 (``evaluate(cal, batt,
    np.array([1, 2]), 0.0, 0.0, w_out, t_out)``), bit for bit: every strategy asks it each
    step, and its four machine points cost less as floats than as numpy arrays of two
    (:func:`ev_points`)."""
    return ev_flow(batt, ev_points(cal, batt, w_out_radps, t_out_nm))


def ev_flow(batt: BatteryState, points: tuple[float, ...]) -> PowerFlow:
    """The :class:`PowerFlow` of :func:`ev_points`' floats."""
    w1_m1, w1_m2, w2_m1, w2_m2, t1_m1, t1_m2, t2, p1_m1, p1_m2, p2_m1, p2_m2, pb1, pb2, v1, v2 \
        = points
    return PowerFlow(_EV_MODES, np.array([w1_m1, w1_m2]), np.array([w2_m1, w2_m2]),
                     np.array([t1_m1, t1_m2]), np.array([t2, t2]), np.array([p1_m1, p1_m2]),
                     np.array([p2_m1, p2_m2]), np.array([pb1, pb2]),
                     np.array([chemical_power_scalar(batt, pb1), chemical_power_scalar(batt, pb2)]),
                     np.array([v1, v2]))


def _add_battery_violation(cal: Calibration, batt: BatteryState, p_batt: FloatArray,
                           viol: FloatArray) -> None:
    """Eq (28) power window and eq (27) SOC window, added to ``viol`` in place."""
    lim = cal.limits
    viol += np.maximum(p_batt - batt.p_max_w, 0.0) / max(batt.p_max_w, 1.0)
    viol += np.maximum(batt.p_min_w - p_batt, 0.0) / max(-batt.p_min_w, 1.0)
    if batt.soc <= lim.soc_min:   # no further discharge
        viol += np.where(p_batt > 0.0, 1e-6 + p_batt / max(batt.p_max_w, 1.0), 0.0)
    if batt.soc >= lim.soc_max:   # no further charge
        viol += np.where(p_batt < 0.0, 1e-6 - p_batt / max(-batt.p_min_w, 1.0), 0.0)


@dataclass(frozen=True)
class GridFlow:
    """:func:`evaluate_grid`'s result, flattened row-major over (engine speed, torque)."""

    p_batt_w: FloatArray
    p_chem_w: FloatArray
    violation: FloatArray


def evaluate_grid(cal: Calibration, batt: BatteryState, mode: int, w_e_radps: FloatArray,
                  t_e_nm: FloatArray, w_out_radps: float, t_out_nm: float,
                  engine_violation: FloatArray) -> GridFlow:
    """:func:`evaluate` for every (engine speed, engine torque) pair of two 1-D axes in one mode.

    The MG speeds depend on the engine speed only and the MG torques on the engine torque
    only, so speed terms are computed per speed, torque terms per torque and the MG table
    is read as an outer product per machine (:meth:`Table2D.lookup_outer`, stacked: axis 0
    is the machine): the same numbers as :func:`evaluate` on the flattened pairs, with a
    fraction of the work. ``engine_violation`` has shape ``(len(w_e), len(t_e))``.
    """
    pt, lim, tab = cal.powertrain, cal.limits, cal.tables
    n_s, n_t = np.size(w_e_radps), np.size(t_e_nm)
    w = np.empty((2, n_s))
    t = np.empty((2, n_t))
    w[0], w[1] = mode_speeds(mode, w_e_radps, w_out_radps, pt.i1, pt.i2)
    t[0], t[1] = mode_torques(mode, t_e_nm, t_out_nm, pt.i1, pt.i2)
    n = w * RPM_PER_RADPS
    an = np.abs(n)
    (i, fx), (j, fy), (k, fk) = _mg_axes(cal).locate(n, t, an)
    p = tab.mg_elec_power.lookup_located(i, fx, j, fy)
    p_grid = p[0] + p[1]
    v_speed = np.maximum(an - lim.mg_speed_max_rpm, 0.0) * (1.0 / lim.mg_speed_max_rpm)
    excess = np.abs(t)[:, None, :] - tab.mg_max_torque.lookup_located(k, fk)[:, :, None]
    np.maximum(excess, 0.0, out=excess)
    excess *= 1.0 / _t_ref(cal)
    excess += v_speed[:, :, None]
    over = w[:, :, None] * t[:, None, :]
    np.abs(over, out=over)
    over -= lim.mg_power_max_w
    np.maximum(over, 0.0, out=over)
    over *= 1.0 / lim.mg_power_max_w
    excess += over
    v_grid = excess[0] + excess[1]
    v_grid += engine_violation
    p_batt = p_grid.ravel()
    viol = v_grid.ravel()
    _add_battery_violation(cal, batt, p_batt, viol)
    return GridFlow(p_batt, chemical_power(batt, p_batt), viol)


_MG_AXES: dict[int, tuple[Calibration, AxisBatch]] = {}


def _mg_axes(cal: Calibration) -> AxisBatch:
    """The MG tables' axes :func:`evaluate_grid` locates: electrical power's speed and
    torque, the torque limit's speed."""
    hit = _MG_AXES.get(id(cal))
    if hit is None or hit[0] is not cal:
        if len(_MG_AXES) >= 8:
            _MG_AXES.clear()
        tab = cal.tables
        hit = (cal, AxisBatch((tab.mg_elec_power.x, tab.mg_elec_power.y, tab.mg_max_torque.x)))
        _MG_AXES[id(cal)] = hit
    return hit[1]


_T_REF: dict[int, tuple[Calibration, float]] = {}


def _t_ref(cal: Calibration) -> float:
    """Normaliser of MG torque violations: the peak of the MG torque table."""
    hit = _T_REF.get(id(cal))
    if hit is None or hit[0] is not cal:
        if len(_T_REF) >= 8:
            _T_REF.clear()
        hit = (cal, max(float(cal.tables.mg_max_torque.values().max()), 1e-9))
        _T_REF[id(cal)] = hit
    return hit[1]
