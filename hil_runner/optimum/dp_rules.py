"""Rule-constrained DP: the paper's engine on/off and mode rules, only the engine point free.

``hil-run dp CYCLE --rules paper`` solves the same charge-sustaining problem as the free DP
(:mod:`.dp`: same plant models, SOC grid, 0.5 s stages, terminal cost, closed-loop
re-simulation through :class:`plant.model.Plant`) but under the rules RB and ECMS obey:

    free DP - rule DP   = what the rules cost,
    rule DP - ECMS      = what the instantaneous (one-step) optimisation costs.

The rules are the controller's own functions on the calibration ``hil-run paper`` runs RB
and ECMS on (:func:`hil_runner.calibrate.build_calibration`):

- **mode** (paper 3.4, "the mode of operation should be determined first"): with the engine
  on, the natural mode of Table 2's engine speed at the step's output speed, with hysteresis
  and dwell (:func:`controller.mode.natural_mode`, :func:`controller.mode.dwell_ok`,
  :func:`controller.rules.rb_setpoint`); Table 2's speed depends only on the torque band, so
  this sequence follows from the cycle alone. With the engine off, the engaged mode follows
  :func:`controller.mode.ev_mode` (kept, changed at a synchronous standstill or for a gain);
- **engine on/off**: :func:`controller.switch.engine_switch`: Figure 10 read with the
  *engaged* mode (the last command's), the vehicle speed at the step start, the SOC and the
  high-SOC latch; zero demand; minimum on/off time; EV-infeasible override.

What the DP chooses: the engine operating point among ECMS's own candidates (calibration
``[ecms]`` grid inside the engine's limits), held over a stage and used on the steps the
rules run the engine.

State: SOC (grid) x latch x engaged mode. The rules depend on SOC only through its
thresholds, so the grid splits into classes on which the rule is constant; a stage's steps
are worked through per (class or latched) x engaged mode at its start, with the timers taken
as run out there. The re-simulation (:mod:`.dp_rules_sim`) runs the controller's switch on
the plant's actual state on every step, and ``rule_violations`` replays it on the result.

Not modelled (docs/optimum.md): "shift only when synchronous" (a shift happens when the rule
asks; the plant books an off-sync shift's energy) and the dwell before an EV mode change.
Both widen what the DP may do, so it stays a lower bound for RB and ECMS.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from controller.calibration import Calibration
from controller.interface import STEPS_SATURATED
from controller.kinematics import RPM_PER_RADPS, mg_speeds
from controller.mode import dwell_ok, natural_mode
from controller.rules import rb_setpoint
from controller.switch import paper_rule, update_latch
from plant.components import Components, load_components
from plant.config import RPM_TO_RADPS, PlantConfig
from plant.cycles import Cycle
from plant.transmission import FIXED_GEAR_MODES, fixed_gear

from ..errors import RunnerError
from .dp import (
    BIG,
    DpGrid,
    _battery_nodes,
    _battery_power,
    _BatteryNodes,
    _gear_block,
    _interp_value,
    _machines,
    _node_weights,
    _Stages,
    _stages,
    _store_dsoc,
)

RULE_SETS = ("none", "paper")
#: terminal cost per unit SOC beyond the end window (x100 the in-window weight). The rules
#: force stretches no decision can steer (engine off, regenerating to a stop at the end of
#: FTP-75: +0.011 SOC), so a hard BIG there would be interpolated into the value as "fuel"
_BEYOND_WINDOW_WEIGHT = 100.0


class RuleDpError(RunnerError):
    """The rule-constrained DP cannot represent this calibration's rules."""


# ------------------------------------------------------------------ what the rules fix
@dataclass(frozen=True)
class SocClasses:
    """SOC grid points grouped by the engine rule's answer (constant on each class)."""

    ids: np.ndarray  #: (soc_points,) class of each grid point
    reps: np.ndarray  #: (classes,) one SOC of each class
    keys: tuple[tuple[bool, ...], ...]

    @property
    def n(self) -> int:
        return int(self.reps.size)

    @property
    def n_patterns(self) -> int:
        """(SOC classes + "latched") x engaged mode 1/2."""
        return 2 * (self.n + 1)

    def pattern(self, cls: Any, latched: Any, mode: Any) -> Any:
        """Index of the rule pattern of SOC class x latch x engaged mode (arrays or scalars)."""
        return 2 * np.where(latched, self.n, cls) + (np.asarray(mode) - 1)

    def class_of(self, cal: Calibration, soc: float, soc_axis: np.ndarray) -> int:
        key = _rule_key(cal, soc)
        if key in self.keys:
            return self.keys.index(key)
        return int(self.ids[int(np.argmin(np.abs(soc_axis - soc)))])


def _rule_key(cal: Calibration, soc: float) -> tuple[bool, ...]:
    """The rule's answer at ``soc`` in every speed band and mode (latch clear)."""
    sw = cal.switch
    kph = (0.5 * sw.v_low_kph, 0.5 * (sw.v_low_kph + sw.v_high_kph), sw.v_high_kph + 1.0)
    return tuple(paper_rule(cal, soc, v / 3.6, m, False)[0] for v in kph for m in (1, 2))


def soc_classes(cal: Calibration, soc_axis: np.ndarray) -> SocClasses:
    keys: list[tuple[bool, ...]] = []
    reps: list[float] = []
    ids = np.empty(soc_axis.size, dtype=np.int64)
    for i, s in enumerate(soc_axis):
        k = _rule_key(cal, float(s))
        if k not in keys:
            keys.append(k)
            reps.append(float(s))
        ids[i] = keys.index(k)
    return SocClasses(ids=ids, reps=np.array(reps), keys=tuple(keys))


def rule_modes(cal: Calibration, t_req: np.ndarray, w_out: np.ndarray) -> np.ndarray:
    """The wanted mode of every step: Table 2 speed's natural mode, hysteresis, dwell."""
    speeds = cal.rb.engine_speed_rpm
    if any(len(set(row)) > 1 for row in speeds):
        raise RuleDpError(
            "calibration [rb] engine_speed_rpm: the rule DP needs Table 2 speeds that do not "
            "depend on the SOC column (its mode sequence is computed from the cycle alone)"
        )
    soc_any = cal.limits.soc_min
    mode, mode_steps = 1, STEPS_SATURATED
    out = np.empty(t_req.size, dtype=np.int64)
    for i in range(t_req.size):
        n_rule = rb_setpoint(cal, float(t_req[i]), soc_any)[0]
        want = natural_mode(cal, n_rule, float(w_out[i]), mode)
        if want != mode and dwell_ok(cal, mode_steps):
            mode, mode_steps = want, 1
        else:
            mode_steps = min(mode_steps + 1, STEPS_SATURATED)
        out[i] = mode
    return out


def rule_on(
    cal: Calibration,
    soc: float,
    latch: bool,
    v_start: np.ndarray,
    engaged: int,
    t_req: np.ndarray,
) -> np.ndarray:
    """Figure 10 + zero demand on each step at one SOC, latch and engaged mode (no override)."""
    zero = cal.switch.zero_demand_torque_nm
    out = np.array([paper_rule(cal, soc, float(v), engaged, latch)[0] for v in v_start])
    return out & (t_req > zero)


def ev_modes(
    engaged: np.ndarray, p_ev: np.ndarray, ok_ev: np.ndarray, synchronous: np.ndarray,
    gain_w: float,
) -> np.ndarray:
    """:func:`controller.mode.ev_mode`, vectorised, with the dwell time taken as over.

    ``p_ev`` / ``ok_ev``: (..., 2) battery power and feasibility of EV in mode 1 / 2."""
    cur = engaged - 1
    other = 1 - cur
    p_cur = np.take_along_axis(p_ev, cur[..., None], -1)[..., 0]
    p_oth = np.take_along_axis(p_ev, other[..., None], -1)[..., 0]
    ok_cur = np.take_along_axis(ok_ev, cur[..., None], -1)[..., 0]
    ok_oth = np.take_along_axis(ok_ev, other[..., None], -1)[..., 0]
    margin = np.where(synchronous, 1.0, gain_w)
    return np.where(ok_oth & (~ok_cur | (p_oth < p_cur - margin)), other + 1, engaged)


# ------------------------------------------------------------------------- tables
@dataclass
class RuleTables:
    """Per stage, rule pattern and engine point: fuel, SOC change, feasibility; the rule's steps."""

    fuel_g: np.ndarray  #: (stages, patterns, points), BIG where infeasible
    dsoc: np.ndarray  #: (stages, patterns, points, soc_nodes) float32
    feasible: np.ndarray  #: (stages, patterns, points)
    mode_end: np.ndarray  #: (stages, patterns) engaged mode after the stage
    step_ok: np.ndarray  #: (stages, sub, points) the point is feasible on that step (rule mode)
    on: np.ndarray  #: (patterns, stages, sub) engine on (rules + EV override), False on padding
    mode: np.ndarray  #: (stages, sub) the rule's (wanted) mode when the engine runs
    p_ev: np.ndarray  #: (stages, sub, 2) EV battery power in mode 1 / 2
    ok_ev: np.ndarray  #: (stages, sub, 2)
    synchronous: np.ndarray  #: (stages, sub, 2) an engine-off shift out of mode 1 / 2 is sync
    force_on: np.ndarray  #: (stages, sub) EV cannot carry the positive demand
    speed_rpm: np.ndarray  #: (points,)
    torque_nm: np.ndarray  #: (points,)
    soc_nodes: np.ndarray
    stage_steps: np.ndarray
    #: (points,) 0 for an eCVT point, else the fixed gear (mode 3-6) the point runs in
    gear_mode: np.ndarray | None = None


def _flat(st: _Stages, a: np.ndarray) -> np.ndarray:
    return a.reshape(st.n_stage, st.sub)


def _v_start(cycle: Cycle, st: _Stages) -> np.ndarray:
    """Vehicle speed at each step's start (the trace), (stages, sub)."""
    v = np.zeros(st.n_stage * st.sub)
    n = min(v.size, cycle.speed_mps.size)
    v[:n] = cycle.speed_mps[:n]
    return _flat(st, v)


def _ev_all(
    cfg: PlantConfig, cal: Calibration, comps: Components, st: _Stages, bn: _BatteryNodes,
    v_start: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Engine off, every step: battery power, feasibility (both (stages, sub, 2)), and
    whether a shift out of each mode would be synchronous (engine still, |w_MG1| small)."""
    motor = comps.motor
    zero = np.zeros(1)
    p = np.zeros((st.n_stage, st.sub, 2))
    ok = np.zeros((st.n_stage, st.sub, 2), dtype=bool)
    chunk = max(1, int(1_000_000 // max(1, st.sub)))
    for c0 in range(0, st.n_stage, chunk):
        sl = slice(c0, min(st.n_stage, c0 + chunk))
        for m in (1, 2):
            mach = _machines(cfg, motor, m, st, sl, zero, zero)
            pm, okm = _battery_power(
                mach, st.t_req[sl, :, None], np.array([False]), motor.max_speed_radps, bn
            )
            p[sl, :, m - 1], ok[sl, :, m - 1] = pm[..., 0], okm[..., 0]
    pt = cal.powertrain
    w_out0 = v_start * pt.final_drive / pt.tire_radius_m
    sync = np.stack(
        [np.abs(mg_speeds(m, 0.0, w_out0, pt.i1, pt.i2)[0]) * RPM_PER_RADPS
         <= cal.mode.sync_tolerance_rpm for m in (1, 2)],
        axis=-1,
    )  # fmt: skip
    return p, ok, sync


def _evolve(
    cal: Calibration, on_rule: np.ndarray, force: np.ndarray, st: _Stages, mode: np.ndarray,
    ev: tuple[np.ndarray, ...], m0: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step through every stage at once from engaged mode ``m0``, as
    :func:`controller.switch.engine_switch` does: the rule with the engaged mode
    (``on_rule``: (2 engaged modes, stages, sub), zero demand included), the minimum on/off
    time counted from the stage start (timers taken as run out there), the EV override; then
    the mode after each step (the rule's mode when on, the EV mode rule when off).
    Returns (on, EV mode, engaged mode at the end) per stage."""
    p_ev, ok_ev, sync = ev
    sw, dt = cal.switch, cal.control_period_s
    traction = st.t_req > sw.zero_demand_torque_nm
    n_stage, sub = st.valid.shape
    engaged = np.full(n_stage, m0)
    on = np.zeros((n_stage, sub), dtype=bool)
    evm = np.ones((n_stage, sub), dtype=np.int64)
    rows = np.arange(n_stage)
    steps = np.full(n_stage, STEPS_SATURATED)
    for j in range(sub):
        r = on_rule[engaged - 1, rows, j]
        if j:
            prev = on[:, j - 1]
            held_s = np.where(prev, sw.min_on_time_s, sw.min_off_time_s)
            hold = (r != prev) & ~(~traction[:, j] & ~r) & (steps * dt < held_s - 1e-9)
            r = np.where(hold, prev, r)
        r = (r | force[:, j]) & st.valid[:, j]
        if j:
            steps = np.where(r != on[:, j - 1], 1, np.minimum(steps + 1, STEPS_SATURATED))
        e = ev_modes(engaged, p_ev[:, j], ok_ev[:, j], sync[rows, j, engaged - 1],
                     cal.mode.ev_shift_gain_w)
        on[:, j], evm[:, j] = r, e
        engaged = np.where(st.valid[:, j], np.where(r, mode[:, j], e), engaged)
    return on, evm, engaged


def _patterns(
    cal: Calibration, cycle: Cycle, st: _Stages, classes: SocClasses, ev: tuple[np.ndarray, ...],
    force: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The rule's steps for every pattern: (rule mode, on, EV mode, engaged mode at the end)."""
    t_req, w_out = st.t_req.ravel(), st.w_out.ravel()
    v0 = _v_start(cycle, st)
    mode = _flat(st, rule_modes(cal, t_req, w_out))
    n_pat = classes.n_patterns
    on = np.zeros((n_pat, st.n_stage, st.sub), dtype=bool)
    ev_m = np.ones((n_pat, st.n_stage, st.sub), dtype=np.int64)
    mode_end = np.ones((st.n_stage, n_pat), dtype=np.int64)
    for c in range(classes.n + 1):
        latched = c == classes.n
        soc = float(classes.reps[min(c, classes.n - 1)])
        on_rule = np.stack(
            [_flat(st, rule_on(cal, soc, latched, v0.ravel(), m, t_req)) for m in (1, 2)]
        )
        for m0 in (1, 2):
            q = int(classes.pattern(c, latched, m0))
            on[q], ev_m[q], mode_end[:, q] = _evolve(cal, on_rule, force, st, mode, ev, m0)
    return mode, on, ev_m, mode_end


def _gears_in_mode(
    cfg: PlantConfig, comps: Components, st: _Stages, sl: slice, bn: _BatteryNodes,
    gears: np.ndarray, trq: np.ndarray, mode: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gear points (gear ``gears[i]`` at engine torque ``trq[i]``) on each step: battery power,
    feasibility (the gear entered from the step's rule mode) and fuel (g), (stages, sub, n)."""
    tp = cfg.transmission
    shape = (sl.stop - sl.start, st.sub, gears.size)
    p, ok, fuel = np.zeros(shape), np.zeros(shape, dtype=bool), np.zeros(shape)
    for m in FIXED_GEAR_MODES:
        i = np.flatnonzero(gears == m)
        if i.size == 0:
            continue
        g = fixed_gear(m, tp.i1, tp.i2)
        pm, okm, fm = _gear_block(cfg, comps, m, st, sl, trq[i], bn)
        rule = mode[sl][..., None]
        okm &= (rule == g.base_mode) | (g.mg1_ratio == 0.0)
        p[..., i], ok[..., i], fuel[..., i] = pm, okm, fm
    return p, ok, fuel


def gear_points(cfg: PlantConfig, cal: Calibration, comps: Components
                ) -> tuple[np.ndarray, np.ndarray]:
    """(gear mode, engine torque) of the gear points: ECMS's torque grid in each gear (the
    speed is the gear's); none without the plant option."""
    if not cfg.transmission.fixed_gears:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    e = cal.ecms
    t = e.torque_start_nm + e.torque_step_nm * np.arange(e.torque_count)
    t = t[t <= float(np.max(comps.engine.max_torque_nm(np.linspace(
        cal.limits.eng_speed_min_rpm, cal.limits.eng_speed_max_rpm, 101)))) + 1e-9]
    gears = np.repeat(np.array(FIXED_GEAR_MODES, dtype=np.int64), t.size)
    return gears, np.tile(t, len(FIXED_GEAR_MODES))


def _points_in_mode(
    cfg: PlantConfig, comps: Components, st: _Stages, sl: slice, bn: _BatteryNodes,
    spd: np.ndarray, trq: np.ndarray, mode: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Engine on at each point, in each step's rule mode: battery power and feasibility."""
    motor = comps.motor
    out = []
    for m in (1, 2):
        mach = _machines(cfg, motor, m, st, sl, spd * RPM_TO_RADPS, trq)
        on = np.ones(spd.size, dtype=bool)
        out.append(_battery_power(mach, st.t_req[sl, :, None], on, motor.max_speed_radps, bn))
    in1 = (mode[sl] == 1)[..., None]
    return np.where(in1, out[0][0], out[1][0]), np.where(in1, out[0][1], out[1][1])


def ecms_points(cal: Calibration, comps: Components) -> tuple[np.ndarray, np.ndarray]:
    """(speed rpm, torque Nm) of ECMS's candidate grid (calibration ``[ecms]``) that the
    engine can run: within its speed window, torque curve and power limit (eq 29).

    The rule DP chooses among the points ECMS chooses among, so rule DP - ECMS is the cost
    of the one-step horizon alone, not of a coarser or finer grid."""
    e, lim = cal.ecms, cal.limits
    n = e.speed_start_rpm + e.speed_step_rpm * np.arange(e.speed_count)
    t = e.torque_start_nm + e.torque_step_nm * np.arange(e.torque_count)
    spd, trq = (a.ravel() for a in np.meshgrid(n, t, indexing="ij"))
    ok = (spd >= lim.eng_speed_min_rpm) & (spd <= lim.eng_speed_max_rpm)
    ok &= trq <= comps.engine.max_torque_nm(spd) + 1e-9
    ok &= trq * spd * RPM_TO_RADPS <= lim.eng_power_max_w
    return spd[ok], trq[ok]


def build_rule_tables(
    cycle: Cycle, cfg: PlantConfig, cal: Calibration, grid: DpGrid, comps: Components,
    classes: SocClasses,
) -> RuleTables:
    """Fuel and SOC change of every engine point under every rule pattern, every stage."""
    batt = comps.battery
    st = _stages(cycle, cfg, grid)
    spd, trq = ecms_points(cal, comps)
    n_e = spd.size
    gears, g_trq = gear_points(cfg, cal, comps)
    gear_mode = np.concatenate([np.zeros(n_e, dtype=np.int64), gears])
    n_pts, n_pat = n_e + gears.size, classes.n_patterns
    bn = _battery_nodes(batt, grid)
    p_ev, ok_ev, sync = _ev_all(cfg, cal, comps, st, bn, _v_start(cycle, st))
    margin = cal.switch.ev_power_margin * bn.p_hi
    ev_ok_any = (ok_ev & (p_ev <= margin)).any(axis=-1)
    force = st.valid & (st.t_req > cal.switch.zero_demand_torque_nm) & ~ev_ok_any
    mode, on, ev_m, mode_end = _patterns(cal, cycle, st, classes, (p_ev, ok_ev, sync), force)
    fuel_rate = comps.engine.fuel_rate_gps(spd, trq)
    fuel = np.zeros((st.n_stage, n_pat, n_pts))
    dsoc = np.zeros((st.n_stage, n_pat, n_pts, grid.soc_nodes), dtype=np.float32)
    feas = np.zeros((st.n_stage, n_pat, n_pts), dtype=bool)
    step_ok = np.zeros((st.n_stage, st.sub, n_pts), dtype=bool)
    idx = np.arange(n_pts)
    chunk = max(1, int(1_000_000 // max(1, st.sub * n_pts * 2)))
    for c0 in range(0, st.n_stage, chunk):
        sl = slice(c0, min(st.n_stage, c0 + chunk))
        valid = st.valid[sl][..., None]
        p_on, ok_on = _points_in_mode(cfg, comps, st, sl, bn, spd, trq, mode)
        f_gear = None
        if gears.size:
            p_g, ok_g, f_gear = _gears_in_mode(cfg, comps, st, sl, bn, gears, g_trq, mode)
            p_on = np.concatenate([p_on, p_g], axis=-1)
            ok_on = np.concatenate([ok_on, ok_g], axis=-1)
        step_ok[sl] = ok_on
        for q in range(n_pat):
            on_q = on[q, sl][..., None]
            e = ev_m[q, sl][..., None] - 1
            p_off = np.take_along_axis(p_ev[sl], e, -1)
            ok_off = np.take_along_axis(ok_ev[sl], e, -1)
            ok = np.where(on_q, ok_on, ok_off) | ~valid
            feas[sl, q] = ok.all(axis=1)
            fuel[sl, q, :n_e] = on[q, sl].sum(axis=1)[:, None] * fuel_rate[None, :] * st.dt
            if f_gear is not None:  # a gear's fuel changes with its speed, step by step
                fuel[sl, q, n_e:] = (on_q * f_gear).sum(axis=1)
            p = np.where(valid, np.where(on_q, p_on, p_off), 0.0)
            _store_dsoc(dsoc[:, q], sl, idx, p, bn, batt, st.dt)
    return RuleTables(
        fuel_g=np.where(feas, fuel, BIG), dsoc=dsoc, feasible=feas, mode_end=mode_end,
        step_ok=step_ok, on=on, mode=mode, p_ev=p_ev, ok_ev=ok_ev, synchronous=sync,
        force_on=force, speed_rpm=np.concatenate([spd, np.zeros(gears.size)]),
        torque_nm=np.concatenate([trq, g_trq]), soc_nodes=bn.nodes,
        stage_steps=st.stage_steps, gear_mode=gear_mode,
    )  # fmt: skip


# -------------------------------------------------------------------------- solve
@dataclass
class RuleSolution:
    grid: DpGrid
    tables: RuleTables
    classes: SocClasses
    soc_axis: np.ndarray
    value: np.ndarray  #: (stages + 1, latch 0/1, engaged mode 1/2, soc_points) cost-to-go, g
    soc_start: float
    soc_target: float
    fuel_predicted_g: float
    solve_s: float

    def pattern(self, cal: Calibration, soc: float, latch_eff: bool, engaged: int) -> int:
        cls = 0 if latch_eff else self.classes.class_of(cal, soc, self.soc_axis)
        return int(self.classes.pattern(cls, latch_eff, engaged))


def _stage_costs(
    tab: RuleTables, k: int, q: int, soc: np.ndarray, w: np.ndarray, v_next: np.ndarray,
    s0: float, h: float,
) -> np.ndarray:
    """(len(soc), points) stage fuel + cost-to-go of each engine point under pattern ``q``."""
    ds = w @ tab.dsoc[k, q].astype(float).T
    nxt = _interp_value(v_next, soc[:, None] + ds, s0, h)
    return np.where(tab.feasible[k, q][None, :], tab.fuel_g[k, q][None, :] + nxt, BIG)


def _backward(
    tab: RuleTables, classes: SocClasses, pat: np.ndarray, soc: np.ndarray, value: np.ndarray,
    wts: np.ndarray,
) -> None:
    """Value iteration over SOC x latch x engaged mode; ``pat`` (latch, mode, soc) patterns."""
    s0, h = float(soc[0]), float(soc[1] - soc[0])
    latched_from = 2 * classes.n
    for k in range(tab.fuel_g.shape[0] - 1, -1, -1):
        for q in np.unique(pat):
            rows = np.flatnonzero((pat == q).any(axis=(0, 1)))
            nxt = value[k + 1, int(q >= latched_from), int(tab.mode_end[k, q]) - 1]
            best = _stage_costs(tab, k, int(q), soc[rows], wts[rows], nxt, s0, h).min(axis=1)
            for b in (0, 1):
                for m in (0, 1):
                    hit = pat[b, m, rows] == q
                    value[k, b, m, rows[hit]] = np.minimum(best[hit], BIG)


def solve_rules(
    cycle: Cycle, cfg: PlantConfig, cal: Calibration, grid: DpGrid | None = None,
    comps: Components | None = None, soc_target: float | None = None,
) -> RuleSolution:
    """Build the tables and run the backward value iteration over SOC x latch x mode."""
    grid = grid or DpGrid()
    t0 = time.perf_counter()
    comps = comps if comps is not None else load_components(cfg)
    batt = comps.battery
    soc = np.linspace(batt.soc_min, batt.soc_max, grid.soc_points)
    classes = soc_classes(cal, soc)
    tab = build_rule_tables(cycle, cfg, cal, grid, comps, classes)
    target = float(cfg.soc_init if soc_target is None else soc_target)
    value = np.empty((tab.fuel_g.shape[0] + 1, 2, 2, soc.size))
    dev = np.abs(soc - target)
    beyond = np.maximum(dev - grid.soc_end_window, 0.0)
    value[-1] = grid.terminal_weight_g * (dev + _BEYOND_WINDOW_WEIGHT * beyond)
    # latch after the stage-start update, and the rule pattern it leaves, per state
    l_eff = np.array([[update_latch(cal, float(s), bool(b)) for s in soc] for b in (0, 1)])
    pat = np.stack([classes.pattern(classes.ids[None, :], l_eff, m) for m in (1, 2)], axis=1)
    _backward(tab, classes, pat, soc, value, _node_weights(soc, tab.soc_nodes))
    l0 = update_latch(cal, float(cfg.soc_init), False)
    s0, h = float(soc[0]), float(soc[1] - soc[0])
    pred = float(_interp_value(value[0, int(l0), 0], np.array([cfg.soc_init]), s0, h)[0])
    return RuleSolution(
        grid=grid, tables=tab, classes=classes, soc_axis=soc, value=value,
        soc_start=float(cfg.soc_init), soc_target=target, fuel_predicted_g=pred,
        solve_s=time.perf_counter() - t0,
    )  # fmt: skip


def decision_costs(
    sol: RuleSolution, cal: Calibration, k: int, soc: float, latch: bool, engaged: int
) -> np.ndarray:
    """Stage fuel + cost-to-go of each engine point from the plant's actual state."""
    l_eff = update_latch(cal, soc, latch)
    q = sol.pattern(cal, soc, l_eff, engaged)
    w = _node_weights(np.array([soc]), sol.tables.soc_nodes)
    s0, h = float(sol.soc_axis[0]), float(sol.soc_axis[1] - sol.soc_axis[0])
    v_next = sol.value[k + 1, int(l_eff), int(sol.tables.mode_end[k, q]) - 1]
    return _stage_costs(sol.tables, k, q, np.array([soc]), w, v_next, s0, h)[0]
