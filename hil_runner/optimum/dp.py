"""Deterministic dynamic programming (DP): the fuel-optimal, charge-sustaining benchmark.

``hil-run dp CYCLE --out DIR`` computes the global optimum of the energy management
problem over the *same* plant model the runs use, then re-simulates it through the real
:class:`plant.model.Plant` so the reported fuel economy is the plant's own.

Problem (docs/optimum.md has the derivation and the measured figures):

- state: battery SOC on a uniform grid over the SOC window ``[soc_min, soc_max]``, the
  engaged eCVT mode (a shift costs what the plant charges for it: the clutch's slip loss and
  the shafts' kinetic energy, drawn from the battery, estimated at the stage start with the
  decision's engine speed; a fixed gear counts as its base mode, ``base_modes``), and whether
  the engine runs. A start costs what the plant charges (:class:`StartCost`): the crank's
  kinetic energy from the pack, and ``crank_steps`` steps without fuel or engine torque
  (the stage's first steps run as EV in the decision's base mode);
- stage: ``stage_s`` seconds (default 0.5 s = 5 control steps); the decision is held
  over the stage and evaluated on every control step in it;
- decision: engine off (mode 1 or 2), or engine on in mode 1 or 2 at a grid point of
  engine speed (``speed_points`` from ``min_running_speed_rpm`` to ``speed_max_rpm``)
  x torque (``torque_points`` fractions of the wide-open-throttle torque at that speed);
- limits: a decision is feasible in a stage only if on every step the demanded output
  torque is met with both machines within their torque and speed limits and the
  battery power within its charge/discharge limits (the discharge limit taken at its
  least value over the SOC window); braking with the engine off regenerates as much as
  the machines and the battery take (the plant's rule), the rest is friction. SOC must
  stay in the window;
- cost: fuel (g) + terminal cost ``terminal_weight_g * |SOC_N - SOC_target|`` (10x the
  fuel value of the charge, so ending off target never pays) inside a hard window
  ``|SOC_N - SOC_target| <= soc_end_window``; ``SOC_target`` = start SOC (charge-sustaining).

Per stage the fuel and the SOC change of every decision are computed once, vectorised
(numpy) over steps x decisions with the plant's component models and transmission
functions (the SOC change at ``soc_nodes`` SOC points, linear in SOC between them);
then the backward value iteration runs over the SOC grid with linear interpolation.

The forward re-simulation is closed loop: at each stage start the plant's *actual*
SOC picks the decision minimising stage fuel + cost-to-go, so the small differences
between the DP's quasi-static step model and the plant (engine speed rate limit and
cranking, shaft inertia at stage boundaries) cannot accumulate into a SOC drift.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from plant.components import BatteryPack, Components, MotorMap, load_components
from plant.config import RPM_TO_RADPS, PlantConfig
from plant.cycles import Cycle, load_cycle
from plant.model import Command, Plant
from plant.transmission import (
    FIXED_GEAR_MODES,
    fixed_gear,
    fixed_gear_inertia,
    lumped_inertias,
    shift_energy_j,
    speed_coefficients,
    torque_coefficients,
)
from plant.vehicle import cycle_demand

from ..results.atomic import json_safe, write_csv_atomic, write_json_atomic
from ..results.metrics import run_figures

BIG = 1e9  # "infeasible" cost (finite, so interpolation never makes NaN)
RADPS_TO_RPM = 30.0 / math.pi
_TORQUE_EPS_NM = 1e-6
_CHUNK_ELEMENTS = 1_000_000  # steps x decisions per vectorised block


@dataclass(frozen=True)
class DpGrid:
    """Grid sizes of one DP solve (the defaults are the benchmark grid)."""

    soc_points: int = 201
    speed_points: int = 15
    torque_points: int = 12
    speed_max_rpm: float = 4500.0
    stage_s: float = 0.5
    soc_nodes: int = 5
    #: terminal cost terminal_weight_g * |SOC_N - target| (10x the fuel a unit of charge
    #: costs to put back, 13.3 MJ / (42.6 MJ/kg x 0.3) ~ 1 kg, so missing the target never
    #: pays; small enough that interpolating its kink smears only ~weight*h/2 = 5 g), and
    #: a hard window |SOC_N - target| <= soc_end_window
    soc_end_window: float = 0.01
    terminal_weight_g: float = 10000.0

    def __post_init__(self) -> None:
        for k in ("soc_points", "speed_points", "torque_points", "soc_nodes"):
            if int(getattr(self, k)) < 2:
                raise ValueError(f"dp grid {k} = {getattr(self, k)!r}: must be >= 2")
        if not self.stage_s > 0:
            raise ValueError(f"dp grid stage_s = {self.stage_s!r}: must be > 0")

    def refined(self, factor: int = 2) -> DpGrid:
        """Each grid ``factor`` times finer (intervals divided by ``factor``)."""
        return DpGrid(
            soc_points=(self.soc_points - 1) * factor + 1,
            speed_points=(self.speed_points - 1) * factor + 1,
            torque_points=self.torque_points * factor,
            speed_max_rpm=self.speed_max_rpm,
            stage_s=self.stage_s,
            soc_nodes=self.soc_nodes,
            soc_end_window=self.soc_end_window,
            terminal_weight_g=self.terminal_weight_g,
        )

    def coarsened(self, factor: int = 2) -> DpGrid:
        return DpGrid(
            soc_points=(self.soc_points - 1) // factor + 1,
            speed_points=(self.speed_points - 1) // factor + 1,
            torque_points=max(2, self.torque_points // factor),
            speed_max_rpm=self.speed_max_rpm,
            stage_s=self.stage_s,
            soc_nodes=self.soc_nodes,
            soc_end_window=self.soc_end_window,
            terminal_weight_g=self.terminal_weight_g,
        )

    @property
    def decisions(self) -> int:
        return 2 + 2 * self.speed_points * self.torque_points


@dataclass
class DpTables:
    """Per-stage fuel, SOC change and feasibility of every decision."""

    fuel_g: np.ndarray  # (stages, decisions) float64, BIG where infeasible
    dsoc: np.ndarray  # (stages, decisions, soc_nodes) float32
    feasible: np.ndarray  # (stages, decisions) bool
    dec_on: np.ndarray  # (decisions,) bool
    dec_mode: np.ndarray  # (decisions,) int
    dec_speed_rpm: np.ndarray  # (decisions,)
    dec_torque_nm: np.ndarray  # (decisions,)
    soc_nodes: np.ndarray  # (soc_nodes,)
    stage_steps: np.ndarray  # (stages,) control steps in each stage
    #: (stages, engaged mode 1/2, decisions) float32: SOC drop of a shift into the
    #: decision's mode at the stage start (0 where the mode stays)
    shift_dsoc: np.ndarray
    start: StartCost


@dataclass(frozen=True)
class StartCost:
    """What an engine start costs in the plant (plant/model.py: cranked at the speed-rate limit
    from rest, unfuelled and without torque until its step-mean speed reaches the running
    speed; MG1 supplies the engine's kinetic energy from the pack)."""

    crank_steps: int     #: steps without fuel or engine torque
    dsoc: float          #: SOC drop of the crank energy (negative)
    fraction: np.ndarray  #: (stages,) share of each stage's steps spent cranking

    @staticmethod
    def of(cfg: PlantConfig, batt: BatteryPack, stage_steps: np.ndarray, dt: float,
           voc_v: float) -> StartCost:  # fmt: skip
        eng = cfg.engine
        per_step = eng.speed_rate_limit_rpm_per_s * dt
        # the step-mean speed of step k (1-based) from rest is per_step * (k - 1/2)
        n = max(0, math.ceil(eng.min_running_speed_rpm / per_step + 0.5) - 1)
        inertia = lumped_inertias(cfg.transmission, 1).engine
        w = eng.min_running_speed_rpm * RPM_TO_RADPS
        e_j = 0.5 * inertia * w * w
        frac = np.minimum(n, stage_steps) / np.maximum(stage_steps, 1)
        return StartCost(n, -e_j / (voc_v * batt.capacity_c), frac.astype(float))


@dataclass
class DpSolution:
    grid: DpGrid
    tables: DpTables
    soc_axis: np.ndarray
    value: np.ndarray  # (stages + 1, engaged mode 1/2, engine off/on, soc_points) g to go
    soc_start: float
    soc_target: float
    fuel_predicted_g: float
    solve_s: float


def engine_points(
    comps: Components, cfg: PlantConfig, grid: DpGrid
) -> tuple[np.ndarray, np.ndarray]:
    """(speed rpm, torque Nm) of every engine operating point of the grid, speed-major."""
    eng = cfg.engine
    w_hi = min(grid.speed_max_rpm, eng.max_speed_rpm)
    speeds = np.linspace(eng.min_running_speed_rpm, w_hi, grid.speed_points)
    frac = np.arange(1, grid.torque_points + 1) / grid.torque_points
    tmax = comps.engine.max_torque_nm(speeds)
    torques = tmax[:, None] * frac[None, :]  # (speeds, torques)
    return np.repeat(speeds, frac.size), torques.ravel()


def _decisions(comps: Components, cfg: PlantConfig, grid: DpGrid) -> tuple[np.ndarray, ...]:
    spd_pts, trq_pts = engine_points(comps, cfg, grid)
    k = spd_pts.size
    on = np.concatenate([[False, False], np.ones(2 * k, dtype=bool)])
    mode = np.concatenate([[1, 2], np.full(k, 1), np.full(k, 2)]).astype(np.int64)
    spd = np.concatenate([[0.0, 0.0], spd_pts, spd_pts])
    trq = np.concatenate([[0.0, 0.0], trq_pts, trq_pts])
    if cfg.transmission.fixed_gears:
        # a gear ties the engine speed to the car's: its decisions are engine torques only,
        # torque_points of them up to the engine's peak torque (each step checks its curve)
        t_top = float(np.max(comps.engine.max_torque_nm(np.unique(spd_pts))))
        g_trq = t_top * np.arange(1, grid.torque_points + 1) / grid.torque_points
        n_g = len(FIXED_GEAR_MODES) * g_trq.size
        on = np.concatenate([on, np.ones(n_g, dtype=bool)])
        mode = np.concatenate([mode, np.repeat(np.array(FIXED_GEAR_MODES), g_trq.size)])
        spd = np.concatenate([spd, np.zeros(n_g)])  # the plant uses the tied speed
        trq = np.concatenate([trq, np.tile(g_trq, len(FIXED_GEAR_MODES))])
    return on, mode, spd, trq


#: a fixed gear's base eCVT mode (plant.transmission.FixedGear.base_mode: FG1 -> 1, FG2-FG4 ->
#: 2; FG2 closes both mode clutches at the synchronous point, where a shift between the eCVT
#: modes costs nothing, and the plant opens it into mode 2). The DP's mode state is the base
#: mode: a gear shares its base mode's kinematics, so leaving it for that mode is free and
#: a change of base mode is the eCVT shift the plant charges
_BASE_MODE = {1: 1, 2: 2} | {m: fixed_gear(m, 2.0, 2.0).base_mode for m in FIXED_GEAR_MODES}


def base_modes(mode: np.ndarray) -> np.ndarray:
    """The base eCVT mode (1/2) of each decision or measured mode (1-6)."""
    return np.vectorize(_BASE_MODE.__getitem__, otypes=[np.int64])(mode)


def _gear_block(
    cfg: PlantConfig, comps: Components, m: int, st: _Stages, sl: slice, te: np.ndarray,
    bn: _BatteryNodes,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(battery power, feasible, fuel g) of fixed gear ``m``'s torques ``te`` at every step of
    the stages ``sl``, shape (stages, sub, decisions): the plant's statics (docs/model.md)."""
    tp, motor, engine = cfg.transmission, comps.motor, comps.engine
    g = fixed_gear(m, tp.i1, tp.i2)
    W = st.w_out[sl, :, None]
    n_e = g.engine_ratio * W * RADPS_TO_RPM
    x = (st.t_req[sl, :, None] + fixed_gear_inertia(tp, g) * st.dw_out[sl][:, :, None]
         - g.engine_ratio * te[None, None, :])
    ratios = (g.mg1_ratio, g.mg2_ratio)
    free = g.free - 1
    w = [r * W for r in ratios]
    lim = [motor.max_torque_nm(np.abs(wi) * RADPS_TO_RPM) for wi in w]
    t = [np.zeros_like(x), np.zeros_like(x)]
    t[free] = np.clip(x / ratios[free], -lim[free], lim[free])
    rest = x - ratios[free] * t[free]
    other = 1 - free
    ok = np.ones(x.shape, dtype=bool)
    if ratios[other] > 0.0:
        t[other] = rest / ratios[other]
        ok &= np.abs(t[other]) <= lim[other] + _TORQUE_EPS_NM
    else:
        ok &= np.abs(rest) <= _TORQUE_EPS_NM
    p = np.zeros(x.shape)
    for j in (0, 1):
        if ratios[j] > 0.0:
            ok &= np.abs(w[j]) <= motor.max_speed_radps
            p = p + motor.elec_power_w(np.broadcast_to(w[j], x.shape) * RADPS_TO_RPM, t[j])
    eng = cfg.engine
    ok &= (n_e >= eng.min_running_speed_rpm) & (n_e <= eng.max_speed_rpm)
    ok &= te[None, None, :] <= engine.max_torque_nm(n_e) + _TORQUE_EPS_NM
    ok &= (p >= bn.p_lo - 1e-6) & (p <= bn.p_hi + 1e-6)
    n_b = np.broadcast_to(n_e, x.shape)
    fuel = np.where(ok, engine.fuel_rate_gps(n_b, np.broadcast_to(te[None, None, :], x.shape)),
                    0.0) * st.dt
    return p, ok, fuel


@dataclass(frozen=True)
class _Stages:
    """The cycle's demand cut into stages of ``sub`` steps, zero-padded at the end."""

    t_req: np.ndarray  #: (stages, sub) output torque demand
    w_out: np.ndarray  #: (stages, sub) output shaft speed
    dw_out: np.ndarray  #: (stages, sub) output shaft acceleration
    valid: np.ndarray  #: (stages, sub) False on the padding
    stage_steps: np.ndarray  #: (stages,) real steps per stage
    sub: int
    dt: float

    @property
    def n_stage(self) -> int:
        return int(self.t_req.shape[0])


def _stages(cycle: Cycle, cfg: PlantConfig, grid: DpGrid) -> _Stages:
    dt = cycle.dt_s
    dem = cycle_demand(cycle, cfg)
    n = dem.out_torque_nm.size
    sub = max(1, int(round(grid.stage_s / dt)))
    n_stage = int(math.ceil(n / sub))
    pad = n_stage * sub - n

    def padded(a: np.ndarray) -> np.ndarray:
        return np.concatenate([np.asarray(a, dtype=float), np.zeros(pad)]).reshape(n_stage, sub)

    opv = cfg.transmission.final_drive / cfg.vehicle.tire_radius_m
    valid = padded(np.ones(n)) > 0.5
    return _Stages(
        t_req=padded(dem.out_torque_nm),
        w_out=padded(dem.out_speed_radps),
        dw_out=padded(np.diff(cycle.speed_mps) * opv / dt),
        valid=valid,
        stage_steps=valid.sum(axis=1),
        sub=sub,
        dt=dt,
    )


@dataclass(frozen=True)
class _BatteryNodes:
    """The battery's power window and its open-circuit voltage and resistances at the SOC nodes."""

    p_lo: float
    p_hi: float
    nodes: np.ndarray
    voc: np.ndarray
    r_dis: np.ndarray
    r_chg: np.ndarray


def _battery_nodes(batt: BatteryPack, grid: DpGrid) -> _BatteryNodes:
    soc_grid_fine = np.linspace(batt.soc_min, batt.soc_max, 201)
    nodes = np.linspace(batt.soc_min, batt.soc_max, grid.soc_nodes)
    return _BatteryNodes(
        p_lo=-float(batt.max_charge_power_w),
        p_hi=float(np.min(batt.discharge_power_limit_w(soc_grid_fine))),
        nodes=nodes,
        voc=batt.open_circuit_voltage_v(nodes),
        r_dis=batt.r_dis_lookup(nodes),
        r_chg=batt.r_chg_lookup(nodes),
    )


@dataclass(frozen=True)
class _Machines:
    """MG1/MG2 of one mode's decisions over a block of stages: speeds, torque = base + d * T_out."""

    motor: MotorMap
    w1: np.ndarray
    w2: np.ndarray
    base1: np.ndarray
    base2: np.ndarray
    m1: np.ndarray  #: MG1 torque limit at w1
    m2: np.ndarray
    d1: float
    d2: float

    def power_w(self, t_out: np.ndarray) -> np.ndarray:
        """Electrical power of both machines (DC side) delivering ``t_out`` at the output."""
        t1 = self.base1 + self.d1 * t_out
        t2 = self.base2 + self.d2 * t_out
        return self.motor.elec_power_w(self.w1 * RADPS_TO_RPM, t1) + self.motor.elec_power_w(
            self.w2 * RADPS_TO_RPM, t2
        )

    def torque_ok(self, t_out: np.ndarray) -> np.ndarray:
        return (np.abs(self.base1 + self.d1 * t_out) <= self.m1 + _TORQUE_EPS_NM) & (
            np.abs(self.base2 + self.d2 * t_out) <= self.m2 + _TORQUE_EPS_NM
        )

    def at(self, sel: tuple[np.ndarray, ...]) -> _Machines:
        """The same machines at the selected (stage, step, decision) points only."""
        return dataclasses.replace(
            self, w1=self.w1[sel], w2=self.w2[sel], base1=self.base1[sel],
            base2=self.base2[sel], m1=self.m1[sel], m2=self.m2[sel],
        )


def _machines(
    cfg: PlantConfig, motor: MotorMap, m: int, st: _Stages, sl: slice, we: np.ndarray,
    te: np.ndarray,
) -> _Machines:
    tp = cfg.transmission
    (a1, b1), (a2, b2) = speed_coefficients(m, tp.i1, tp.i2)
    (c1, d1), (c2, d2) = torque_coefficients(m, tp.i1, tp.i2)
    inert = lumped_inertias(tp, m)
    # (stages, sub, decisions)
    W = st.w_out[sl, :, None]
    w1 = a1 * we[None, None, :] + b1 * W
    w2 = a2 * we[None, None, :] + b2 * W
    k1 = (inert.mg1 * b1 * st.dw_out[sl])[:, :, None]
    k2 = (inert.mg2 * b2 * st.dw_out[sl])[:, :, None]
    return _Machines(
        motor=motor,
        w1=w1,
        w2=w2,
        base1=c1 * te[None, None, :] + k1,
        base2=c2 * te[None, None, :] + k2,
        m1=motor.max_torque_nm(w1 * RADPS_TO_RPM),
        m2=motor.max_torque_nm(w2 * RADPS_TO_RPM),
        d1=d1,
        d2=d2,
    )


def _battery_power(
    mach: _Machines, T: np.ndarray, is_on: np.ndarray, w_max: float, bn: _BatteryNodes
) -> tuple[np.ndarray, np.ndarray]:
    """Battery power of each (stage, step, decision) and whether the machines can deliver it."""
    t_out = np.broadcast_to(T, mach.w1.shape).copy()
    speed_ok = (np.abs(mach.w1) <= w_max) & (np.abs(mach.w2) <= w_max)
    ok = speed_ok & mach.torque_ok(t_out)
    p = mach.power_w(t_out)
    ok &= (p >= bn.p_lo - 1e-6) & (p <= bn.p_hi + 1e-6)
    # engine off while braking: regenerate as much as the machines and battery take
    fix = (~ok) & (T < 0.0) & (~is_on)[None, None, :] & speed_ok
    if np.any(fix):
        _regenerate(mach, T, fix, p, ok, bn)
    return p, ok


def _regenerate(
    mach: _Machines, T: np.ndarray, fix: np.ndarray, p: np.ndarray, ok: np.ndarray,
    bn: _BatteryNodes,
) -> None:
    """Bisect the largest braking share the machines and battery take; update ``p``/``ok``."""
    sel = np.nonzero(fix)
    s_lo = np.zeros(sel[0].size)
    s_hi = np.ones(sel[0].size)
    tq = T[sel[0], sel[1], 0]
    part = mach.at(sel)
    for _ in range(20):
        mid = 0.5 * (s_lo + s_hi)
        tt = mid * tq
        good = part.torque_ok(tt)
        pp = part.power_w(tt)
        good &= (pp >= bn.p_lo) & (pp <= bn.p_hi)
        s_lo = np.where(good, mid, s_lo)
        s_hi = np.where(good, s_hi, mid)
    tt = s_lo * tq
    good = part.torque_ok(tt)
    pp = part.power_w(tt)
    good &= (pp >= bn.p_lo - 1e-6) & (pp <= bn.p_hi + 1e-6)
    p[sel] = pp
    ok[sel] = good


def _store_dsoc(
    dsoc: np.ndarray, sl: slice, idx: np.ndarray, p: np.ndarray, bn: _BatteryNodes,
    batt: BatteryPack, dt: float,
) -> None:
    """SOC change of each stage and decision from each SOC node (internal-resistance model)."""
    for j in range(bn.nodes.size):
        r = np.where(p >= 0.0, bn.r_dis[j], bn.r_chg[j])
        pc = np.minimum(p, bn.voc[j] ** 2 / (4.0 * r))
        disc = np.maximum(bn.voc[j] ** 2 - 4.0 * r * p, 0.0)
        cur = 2.0 * pc / (bn.voc[j] + np.sqrt(disc))
        cur = np.where(cur >= 0.0, cur, cur * batt.coulombic_efficiency)
        dsoc[sl, idx, j] = (-(cur.sum(axis=1)) * dt / batt.capacity_c).astype(np.float32)


def build_tables(
    cycle: Cycle, cfg: PlantConfig, grid: DpGrid, comps: Components | None = None
) -> DpTables:
    """Fuel and SOC change of every decision in every stage (vectorised over both)."""
    comps = comps if comps is not None else load_components(cfg)
    motor, batt, engine = comps.motor, comps.battery, comps.engine
    st = _stages(cycle, cfg, grid)
    n_stage = st.n_stage
    on, mode, spd, trq = _decisions(comps, cfg, grid)
    n_dec = on.size
    bn = _battery_nodes(batt, grid)

    fuel = np.zeros((n_stage, n_dec))
    dsoc = np.zeros((n_stage, n_dec, grid.soc_nodes), dtype=np.float32)
    feas = np.ones((n_stage, n_dec), dtype=bool)
    fuel_rate = np.where(on, engine.fuel_rate_gps(spd, trq), 0.0)

    # chunks of stages keep the (stages, steps, decisions) temporaries small
    chunk = max(1, int(_CHUNK_ELEMENTS // max(1, st.sub * n_dec)))
    for c0 in range(0, n_stage, chunk):
        sl = slice(c0, min(n_stage, c0 + chunk))
        valid = st.valid[sl, :, None]
        for m in (1, 2):
            idx = np.flatnonzero(mode == m)
            mach = _machines(cfg, motor, m, st, sl, spd[idx] * RPM_TO_RADPS, trq[idx])
            p, ok = _battery_power(mach, st.t_req[sl, :, None], on[idx], motor.max_speed_radps, bn)
            ok |= ~valid
            p = np.where(valid, p, 0.0)
            feas[sl, idx] = ok.all(axis=1)
            fuel[sl, idx] = fuel_rate[idx][None, :] * st.dt * st.stage_steps[sl, None]
            _store_dsoc(dsoc, sl, idx, p, bn, batt, st.dt)
        for m in FIXED_GEAR_MODES if cfg.transmission.fixed_gears else ():
            idx = np.flatnonzero(mode == m)
            p, ok, f_step = _gear_block(cfg, comps, m, st, sl, trq[idx], bn)
            ok |= ~valid
            p = np.where(valid, p, 0.0)
            feas[sl, idx] = ok.all(axis=1)
            fuel[sl, idx] = np.where(valid, f_step, 0.0).sum(axis=1)
            _store_dsoc(dsoc, sl, idx, p, bn, batt, st.dt)
    fuel = np.where(feas, fuel, BIG)
    shift_dsoc = _shift_dsoc(cfg, batt, st, on, mode, spd, bn)
    start = StartCost.of(cfg, batt, st.stage_steps, st.dt, float(np.mean(bn.voc)))
    return DpTables(
        fuel_g=fuel,
        dsoc=dsoc,
        feasible=feas,
        dec_on=on,
        dec_mode=mode,
        dec_speed_rpm=spd,
        dec_torque_nm=trq,
        soc_nodes=bn.nodes,
        stage_steps=st.stage_steps,
        shift_dsoc=shift_dsoc,
        start=start,
    )


def _shift_dsoc(cfg: PlantConfig, batt: BatteryPack, st: _Stages, on: np.ndarray,
                mode: np.ndarray, spd: np.ndarray, bn: _BatteryNodes) -> np.ndarray:  # fmt: skip
    """SOC drop of shifting into each decision's mode from each engaged mode at each stage
    start (the plant's shift model, plant.transmission.shift_energy_j, paid from the pack at
    its mean open-circuit voltage). A gear decision pays the shift into its base mode at
    its tied engine speed; closing the gear's own clutch is not charged (the plant enters a
    gear only within the sync tolerance: a few J, docs/optimum.md)."""
    w_out = st.w_out[:, :1]  # (stages, 1)
    w_e = np.broadcast_to(np.where(on, spd * RPM_TO_RADPS, 0.0)[None, :],
                          (st.n_stage, on.size)).copy()  # fmt: skip
    tp = cfg.transmission
    for m in FIXED_GEAR_MODES if tp.fixed_gears else ():
        w_e[:, mode == m] = fixed_gear(m, tp.i1, tp.i2).engine_ratio * w_out
    base = base_modes(mode)
    per_j = 1.0 / (float(np.mean(bn.voc)) * batt.capacity_c)
    out = np.zeros((st.n_stage, 2, on.size), dtype=np.float32)
    for old in (1, 2):
        new = 3 - old
        into = base == new
        _, supply = shift_energy_j(old, new, w_e[:, into], w_out, tp)
        out[:, old - 1, into] = -supply * per_j
    return out


def _node_weights(soc: np.ndarray, nodes: np.ndarray) -> np.ndarray:
    """(len(soc), len(nodes)) linear-interpolation weights (clamped)."""
    s = np.clip(soc, nodes[0], nodes[-1])
    h = nodes[1] - nodes[0]
    i = np.clip(((s - nodes[0]) / h).astype(int), 0, nodes.size - 2)
    f = (s - nodes[i]) / h
    w = np.zeros((soc.size, nodes.size))
    w[np.arange(soc.size), i] = 1.0 - f
    w[np.arange(soc.size), i + 1] = f
    return w


def _interp_value(v: np.ndarray, s: np.ndarray, s0: float, h: float) -> np.ndarray:
    """Linear interpolation of ``v`` (uniform grid from ``s0``, step ``h``); BIG outside."""
    pos = (s - s0) / h
    n = v.size
    out_of = (pos < -1e-9) | (pos > n - 1 + 1e-9)
    pos = np.clip(pos, 0.0, n - 1)
    i = np.minimum(pos.astype(np.int64), n - 2)
    f = pos - i
    val = v[i] * (1.0 - f) + v[i + 1] * f
    return np.where(out_of, BIG, val)


def _stage_terms(tab: DpTables, st: int, d: np.ndarray, ds: np.ndarray, wts: np.ndarray,
                 was_on: bool) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """(fuel g (d,), SOC change (soc, d)) of decisions ``d`` in stage ``st`` with the engine
    off (``was_on`` False) or running at the stage start: from rest an engine-on decision
    first cranks, its stage's first ``crank_steps`` run as EV in its base mode (the two EV
    decisions are 0 and 1), unfuelled, and the crank energy comes off the pack."""
    fuel = tab.fuel_g[st, d]
    if was_on:
        return fuel, ds
    f = float(tab.start.fraction[st])
    on = tab.dec_on[d]
    ev = wts @ tab.dsoc[st, :2, :].astype(float).T  # (soc, 2)
    ev_of = base_modes(tab.dec_mode[d]) - 1
    ds_start = (1.0 - f) * ds + f * ev[:, ev_of] + tab.start.dsoc
    return (np.where(on & (fuel < BIG), (1.0 - f) * fuel, fuel),
            np.where(on[None, :], ds_start, ds))


def solve(
    cycle: Cycle,
    cfg: PlantConfig,
    grid: DpGrid | None = None,
    comps: Components | None = None,
    soc_target: float | None = None,
) -> DpSolution:
    """Build the tables and run the backward value iteration."""
    grid = grid or DpGrid()
    t0 = time.perf_counter()
    comps = comps if comps is not None else load_components(cfg)
    tab = build_tables(cycle, cfg, grid, comps)
    batt = comps.battery
    soc = np.linspace(batt.soc_min, batt.soc_max, grid.soc_points)
    h = float(soc[1] - soc[0])
    target = float(cfg.soc_init if soc_target is None else soc_target)
    n_stage = tab.fuel_g.shape[0]
    value = np.empty((n_stage + 1, 2, 2, soc.size))
    dev = np.abs(soc - target)
    value[-1] = np.where(dev <= grid.soc_end_window, grid.terminal_weight_g * dev, BIG)
    wts = _node_weights(soc, tab.soc_nodes)  # (soc, nodes)
    for st in range(n_stage - 1, -1, -1):
        d = np.flatnonzero(tab.feasible[st])
        if d.size == 0:
            value[st] = BIG
            continue
        ds = wts @ tab.dsoc[st, d, :].astype(float).T  # (soc, d)
        nxt_mode = base_modes(tab.dec_mode[d]) - 1
        nxt_on = tab.dec_on[d].astype(np.int64)
        for was_on in (0, 1):
            fuel, ds_e = _stage_terms(tab, st, d, ds, wts, bool(was_on))
            for engaged in (0, 1):
                s1 = soc[:, None] + ds_e + tab.shift_dsoc[st, engaged, d][None, :]
                nxt = np.empty_like(s1)
                for m in (0, 1):
                    for e in (0, 1):
                        sel = (nxt_mode == m) & (nxt_on == e)
                        nxt[:, sel] = _interp_value(value[st + 1, m, e], s1[:, sel],
                                                    float(soc[0]), h)
                value[st, engaged, was_on] = np.minimum((fuel[None, :] + nxt).min(axis=1), BIG)
    s_start = float(cfg.soc_init)
    # the plant starts in mode 1, engine off
    pred = float(_interp_value(value[0, 0, 0], np.array([s_start]), float(soc[0]), h)[0])
    return DpSolution(
        grid=grid,
        tables=tab,
        soc_axis=soc,
        value=value,
        soc_start=s_start,
        soc_target=target,
        fuel_predicted_g=pred,
        solve_s=time.perf_counter() - t0,
    )


def _decision_costs(
    sol: DpSolution, stage: int, soc: float, mode: int, shift: np.ndarray | None = None,
    engine_on: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """(feasible decisions, their stage fuel + cost-to-go from ``soc`` in engaged ``mode``,
    1-6: a fixed gear counts as its base eCVT mode, with the engine running or not).

    ``shift``: each decision's shift SOC drop from the plant's actual state (the forward
    pass knows the engine speed at the shift, which the tables only estimate)."""
    tab = sol.tables
    d = np.flatnonzero(tab.feasible[stage])
    w = _node_weights(np.array([soc]), tab.soc_nodes)
    engaged = _BASE_MODE[mode]
    sh = tab.shift_dsoc[stage, engaged - 1, d] if shift is None else shift[d]
    ds = w @ tab.dsoc[stage, d, :].astype(float).T  # (1, d)
    fuel, ds = _stage_terms(tab, stage, d, ds, w, engine_on)
    s1 = soc + ds[0] + sh
    s0 = float(sol.soc_axis[0])
    h = float(sol.soc_axis[1] - sol.soc_axis[0])
    nxt = np.empty_like(s1)
    nxt_mode = base_modes(tab.dec_mode[d])
    nxt_on = tab.dec_on[d]
    for m in (1, 2):
        for e in (False, True):
            sel = (nxt_mode == m) & (nxt_on == e)
            nxt[sel] = _interp_value(sol.value[stage + 1, m - 1, int(e)], s1[sel], s0, h)
    return d, fuel + nxt


def best_decision(sol: DpSolution, stage: int, soc: float, mode: int = 1, *,
                  engine_off_only: bool = False, shift: np.ndarray | None = None,
                  engine_on: bool = False) -> int:  # fmt: skip
    """Index of the decision minimising stage fuel + cost-to-go from ``soc`` in ``mode``."""
    d, cost = _decision_costs(sol, stage, soc, mode, shift, engine_on)
    if engine_off_only:
        cost = np.where(sol.tables.dec_on[d], np.inf, cost)
    if d.size == 0 or not np.isfinite(cost).any():
        return 0
    return int(d[int(np.argmin(cost))])


def best_of_each_kind(sol: DpSolution, stage: int, soc: float, mode: int = 1,
                      shift: np.ndarray | None = None,
                      engine_on: bool = False) -> list[int]:  # fmt: skip
    """The cheapest decision of each kind (engine off/on x mode 1/2), cheapest kind first."""
    tab = sol.tables
    d, cost = _decision_costs(sol, stage, soc, mode, shift, engine_on)
    best: list[tuple[float, int]] = []
    for on in (False, True):
        for m in (1, 2):
            sel = (tab.dec_on[d] == on) & (tab.dec_mode[d] == m)
            if sel.any():
                i = int(np.argmin(np.where(sel, cost, np.inf)))
                best.append((float(cost[i]), int(d[i])))
    return [k for _, k in sorted(best)] or [0]


def _command(tab: DpTables, d: int) -> Command:
    return Command(
        engine_on=bool(tab.dec_on[d]),
        mode=int(tab.dec_mode[d]),
        engine_speed_rpm=float(tab.dec_speed_rpm[d]),
        engine_torque_nm=float(tab.dec_torque_nm[d]),
    )


#: the plant ran a step outside a component's envelope: the run's physics are not valid
LIMIT_EVENTS = ("mg_limit_exceeded", "mg1_overspeed", "mg2_overspeed")
#: the plant's own valid reactions (it held the engine speed because the commanded change
#: was infeasible for one step, as it clamps a torque): counted, not a violation
ADJUSTMENT_EVENTS = ("eng_speed_held",)
#: what makes a tried start or stop fail: a limit event, and an engine speed the plant had to
#: hold (the DP's model assumes the commanded speed; the measured runs of docs/optimum.md
#: were made with this rule)
_TRIAL_REJECTS = LIMIT_EVENTS + ADJUSTMENT_EVENTS


def gear_share(ts: pd.DataFrame) -> float:
    """Share of the engine-on steps run in a fixed gear (modes 3-6)."""
    on = ts["engine_on"].to_numpy().astype(bool)
    return float((ts["mode"].to_numpy()[on] >= 3).mean()) if on.any() else 0.0


def adjustments(ts: pd.DataFrame) -> dict[str, int]:
    """Counts of the plant's adjustments to the commands (valid physics; reported only)."""
    ev = ts["events"].fillna("").astype(str)
    return {e: int(ev.str.contains(e, regex=False).sum()) for e in ADJUSTMENT_EVENTS}

#: an engine stop is tried (on a copy of the plant) until the engine has run down, at most this
#: long: at speed, MG1 reacts the run-down inertia and may need more than the battery gives
STOP_TRIAL_S = 3.0


def gear_steered(cmd: Command, plant: Plant) -> Command:
    """A DP decision for the plant's state now: a fixed gear is commanded once the engine
    turns at its tied speed (the plant refuses it before), until then the engine is steered
    there in the gear's eCVT mode; anything else unchanged."""
    tp = plant.config.transmission
    if cmd.mode not in FIXED_GEAR_MODES:
        return cmd
    g = fixed_gear(cmd.mode, tp.i1, tp.i2)
    m, dem = plant.measured(), plant.demand()
    w0 = m.veh_speed_mps * tp.final_drive / plant.config.vehicle.tire_radius_m
    n_end = g.engine_ratio * max(2.0 * dem.out_speed_radps - w0, 0.0) * RADPS_TO_RPM
    base_ok = m.mode == g.base_mode or (m.mode in (1, 2) and g.mg1_ratio == 0.0)
    n_out = w0 * RADPS_TO_RPM  # every clutch the gear closes, as the plant judges the entry
    slip = max(abs(m.eng_speed_rpm - g.engine_ratio * n_out),
               abs(m.mg1_speed_rpm - g.mg1_ratio * n_out),
               abs(m.mg2_speed_rpm - g.mg2_ratio * n_out))
    if m.mode == cmd.mode or (m.engine_on and base_ok and slip <= 0.5 * tp.sync_tolerance_rpm):
        return dataclasses.replace(cmd, engine_speed_rpm=n_end)
    return Command(True, m.mode if base_ok else g.base_mode, n_end, cmd.engine_torque_nm)


def _trial_misses(plant: Plant, cmd: Command, n: int, n_stop: int = 0) -> bool:
    """Would ``n`` steps of ``cmd`` miss the trace or hit a limit? (on a copy of the plant)

    An engine stop (``n_stop`` > ``n``) is held until the engine stands still, at most
    ``n_stop`` steps."""
    memo: dict[int, Any] = {id(plant.components): plant.components, id(plant.cycle): plant.cycle}
    records = getattr(plant, "_records", None)
    if isinstance(records, list):
        memo[id(records)] = []
    trial = copy.deepcopy(plant, memo)
    for i in range(max(n, n_stop)):
        if trial.done:
            break
        rec = trial.step(gear_steered(cmd, trial))
        if rec.trace_miss or any(e in rec.events for e in _TRIAL_REJECTS):
            return True
        if i >= n - 1 and trial.measured().eng_speed_rpm <= 0.0:
            break
    return False


def shift_dsoc_now(sol: DpSolution, plant: Plant) -> np.ndarray:
    """Each decision's SOC drop for the shift it asks for, from the plant's state now: the
    change of base eCVT mode, if any (a gear's own clutch is not charged, as in the tables)."""
    tab = sol.tables
    m = plant.measured()
    old = _BASE_MODE[m.mode]
    w_e = m.eng_speed_rpm * RPM_TO_RADPS
    cfg = plant.config
    w_out = m.veh_speed_mps * cfg.transmission.final_drive / cfg.vehicle.tire_radius_m
    batt = plant.components.battery
    per_j = 1.0 / (float(batt.voc_lookup.at(plant.soc)) * batt.capacity_c)
    _, supply = shift_energy_j(old, 3 - old, w_e, w_out, cfg.transmission)
    return np.where(base_modes(tab.dec_mode) != old, -float(supply) * per_j, 0.0)


def _carried(sol: DpSolution, plant: Plant, st: int, d: int, n_sub: int,
             shift: np.ndarray | None = None) -> int:  # fmt: skip
    """The DP's decision ``d`` if the plant can carry its engine start or stop (or its mode
    shift while the engine turns), else the cheapest other kind (engine off/on x mode) it
    can carry (``d`` when none can).

    The DP's model starts and stops the engine at once; the plant cranks it first (no
    torque) and runs it down at its speed-rate limit, MG1 reacting the inertia. At speed
    (MG1 near -7500 rpm at 85 km/h in mode 1) that can need more than the battery gives."""
    tab = sol.tables
    m = plant.measured()
    spinning = m.eng_speed_rpm > 0.0  # running, or stopped and still running down
    # a gear is entered at its tied speed (gear_steered): only a change of base mode shifts
    same_mode = _BASE_MODE[int(tab.dec_mode[d])] == _BASE_MODE[m.mode]
    if bool(tab.dec_on[d]) == m.engine_on and (same_mode or not spinning):
        return d
    n_stop = int(round(STOP_TRIAL_S / plant.cycle.dt_s))
    kinds = best_of_each_kind(sol, st, plant.soc, m.mode, shift, m.engine_on)
    for k in [d] + [k for k in kinds if k != d]:
        stop = spinning and not bool(tab.dec_on[k])
        if not _trial_misses(plant, _command(tab, k), n_sub, n_stop if stop else 0):
            return k
    return d


def simulate(
    sol: DpSolution, cycle: Cycle, cfg: PlantConfig, comps: Components | None = None
) -> tuple[Plant, pd.DataFrame, list[int]]:
    """Closed-loop forward re-simulation of the DP policy through the real plant."""
    plant = Plant(cfg, cycle, comps)
    tab = sol.tables
    chosen: list[int] = []
    st = 0
    while not plant.done:
        n_sub = int(tab.stage_steps[st])
        mode = plant.measured().mode
        sh = shift_dsoc_now(sol, plant)
        on = plant.measured().engine_on
        best = best_decision(sol, st, plant.soc, mode, shift=sh, engine_on=on)
        d = _carried(sol, plant, st, best, n_sub, sh)
        chosen.append(d)
        cmd = _command(tab, d)
        for _ in range(n_sub):
            if plant.done:
                break
            plant.step(gear_steered(cmd, plant))
        st += 1
    return plant, run_timeseries(plant), chosen


def run_timeseries(plant: Plant) -> pd.DataFrame:
    """The plant's time series with the controller columns of a run (no controller: NaN/0)."""
    ts = plant.results()
    n = len(ts)
    ts["exec_us"] = np.full(n, np.nan)
    ts["rtt_ms"] = np.full(n, np.nan)
    ts["strategy_id"] = np.full(n, 3, dtype=np.int8)
    ts["command_held"] = np.zeros(n, dtype=bool)
    ts["deadline_miss"] = np.zeros(n, dtype=bool)
    return ts


def limit_violations(ts: pd.DataFrame, cfg: PlantConfig) -> dict[str, int]:
    """Counts of limit violations in a time series (all zero for a valid run)."""
    ev = ts["events"].fillna("").astype(str)
    out = {e: int(ev.str.contains(e, regex=False).sum()) for e in LIMIT_EVENTS}
    out["trace_miss"] = int(ts["trace_miss"].astype(bool).sum())
    b = cfg.battery
    soc = ts["soc"].to_numpy()
    out["soc_outside_window"] = int(((soc < b.soc_min - 1e-9) | (soc > b.soc_max + 1e-9)).sum())
    p = ts["batt_power_w"].to_numpy()
    out["batt_power_outside"] = int(
        ((p > b.max_discharge_power_w + 1.0) | (p < -b.max_charge_power_w - 1.0)).sum()
    )
    return out


def load_dp_cycle(cycle_name: str, cfg: PlantConfig, duration_s: float | None) -> Cycle:
    cycle = load_cycle(cycle_name, dt_s=cfg.control_period_s)
    return cycle.truncated(duration_s) if duration_s is not None else cycle


def dp_summary(
    strategy: str, cycle_name: str, cycle: Cycle, cfg: PlantConfig, plant: Plant,
    ts: pd.DataFrame, wall_s: float, dp_info: dict[str, Any],
) -> dict[str, Any]:
    """A DP run's summary in the format of every run (figures, audit), ``dp_info`` as ``dp``."""
    nec_j = float(plant.audit().battery_chemical_change_j)  # stored energy, as for every run
    figs = run_figures(ts, cycle.dt_s, soc_start=cfg.soc_init, nec_j=nec_j).as_dict()
    summary: dict[str, Any] = {
        "strategy": strategy,
        "cycle": cycle_name,
        "bus": "offline",
        "complete": True,
        "error": None,
        **figs,
        "steps_run": int(len(ts)),
        "steps_total": int(plant.n_steps),
        "wall_s": round(wall_s, 3),
        "timing": {
            "control_period_ms": cycle.dt_s * 1000.0,
            "mode": "dp (no controller)",
            "steps": int(len(ts)),
            "commands_held": 0,
            "bus": "offline",
        },
        "audit": plant.audit().as_dict(),
        "component_files": cfg.component_files(),
        "dp": {
            **dp_info,
            "fuel_plant_g": float(ts["fuel_g"].sum()),
            "limit_violations": limit_violations(ts, cfg),
            "adjustments": adjustments(ts),
        },
    }
    return json_safe(summary)


def write_dp_run(
    out_dir: Path | None, cycle_name: str, ts: pd.DataFrame, summary: dict[str, Any]
) -> dict[str, Any]:
    """With ``out_dir``: write ``<out_dir>/<cycle>_<strategy>/`` and note it in the summary."""
    if out_dir is not None:
        run_dir = out_dir / f"{_cycle_stem(cycle_name)}_{summary['strategy']}"
        run_dir.mkdir(parents=True, exist_ok=True)
        write_csv_atomic(run_dir / "timeseries.csv", ts)
        write_json_atomic(run_dir / "run.json", summary)
        summary["out_dir"] = str(run_dir)
    return summary


def run_dp(
    cycle_name: str,
    cfg: PlantConfig,
    grid: DpGrid | None = None,
    *,
    duration_s: float | None = None,
    out_dir: Path | None = None,
    cycle: Cycle | None = None,
    soc_target: float | None = None,
) -> dict[str, Any]:
    """Solve, re-simulate, and (with ``out_dir``) write ``<out_dir>/<cycle>_dp/``.

    ``soc_target`` is the final SOC the DP must reach (default: the start SOC, i.e.
    charge-sustaining); set it to another run's final SOC to compare under equal SOC
    start and end conditions.
    """
    grid = grid or DpGrid()
    t0 = time.perf_counter()
    cycle = cycle or load_dp_cycle(cycle_name, cfg, duration_s)
    comps = load_components(cfg)
    sol = solve(cycle, cfg, grid, comps, soc_target=soc_target)
    t_solve = time.perf_counter() - t0
    plant, ts, _ = simulate(sol, cycle, cfg, comps)
    info = {
        "grid": asdict(grid),
        "decisions": int(sol.tables.dec_on.size),
        "fixed_gear_share_engine_on": gear_share(ts),
        "stages": int(sol.tables.fuel_g.shape[0]),
        "soc_target": sol.soc_target,
        "fuel_predicted_g": sol.fuel_predicted_g,
        "solve_s": round(t_solve, 3),
        "duration_s": duration_s,
    }
    summary = dp_summary("dp", cycle_name, cycle, cfg, plant, ts, time.perf_counter() - t0, info)
    return write_dp_run(out_dir, cycle_name, ts, summary)


def _cycle_stem(cycle: str) -> str:
    return Path(cycle).stem if cycle.endswith(".csv") else cycle


# ----------------------------------------------------------------------------- CLI
