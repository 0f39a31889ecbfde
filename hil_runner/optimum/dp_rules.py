"""Rule-constrained DP: the paper's engine on/off and mode rules, only the engine point free.

``hil-run dp CYCLE --rules paper`` solves the same charge-sustaining problem as the free DP
(:mod:`.dp`: same plant models, SOC grid, stages, terminal cost, closed-loop re-simulation
through :class:`plant.model.Plant`) but under the rules RB and ECMS obey, so that

    free DP - rule DP   = what the rules cost,
    rule DP - ECMS      = what the instantaneous (one-step) optimisation costs.

What the rules fix, step by step, with the controller's own functions and the calibration
``hil-run paper`` runs RB and ECMS on (:func:`hil_runner.calibrate.build_calibration`):

- **mode** (paper 3.4, "the mode of operation should be determined first"): the natural
  mode of Table 2's engine speed at the step's output speed, with the calibration's
  hysteresis and minimum dwell (:func:`controller.mode.natural_mode`,
  :func:`controller.mode.dwell_ok`, :func:`controller.rules.rb_setpoint`). Table 2's speed
  depends only on the torque band, so this sequence is known from the cycle alone;
- **engine on/off**: Figure 10 (:func:`controller.switch.paper_rule`, the mode above, the
  vehicle speed at the step start, the SOC and the high-SOC latch
  :func:`controller.switch.update_latch`), then the controller's zero-demand rule (engine
  off at ``out_torque_req <= zero_demand_torque_nm``) and its EV-infeasible override (on
  when electric driving cannot carry a positive demand within ``ev_power_margin`` of the
  battery's discharge limit).

What the DP chooses: the engine operating point (speed x torque on the free DP's grid),
held over a stage and used on the steps the rules switch the engine on, in the rule's
mode; and the engine-off (EV) mode on each step (the one drawing less battery power, as
the controller's EV mode choice does at a synchronous point).

State: SOC (grid) x latch. The rules depend on SOC only through its thresholds, so the SOC
grid splits into classes on which the rule is constant; in the tables the rule is taken at
the stage's start SOC (its class) and latch. The re-simulation applies the rules on every
step to the plant's actual state, so the trajectory obeys them exactly; ``rule_violations``
checks that afterwards on the time series.

Not modelled (documented in docs/optimum.md): the controller's minimum engine on/off time
(anti-chatter, where the paper is silent) and the "shift only when synchronous" condition
(a shift happens when the rule asks; the plant books an off-sync shift's energy). Both only
widen what the DP may do, so the rule DP stays a lower bound for RB and ECMS.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from controller.calibration import Calibration
from controller.interface import STEPS_SATURATED
from controller.mode import dwell_ok, natural_mode
from controller.rules import rb_setpoint
from controller.switch import paper_rule, update_latch
from plant.components import Components, load_components
from plant.config import RPM_TO_RADPS, PlantConfig
from plant.cycles import Cycle
from plant.model import Command, Plant

from ..errors import RunnerError
from .dp import (
    BIG,
    STOP_TRIAL_S,
    DpGrid,
    _battery_nodes,
    _battery_power,
    _BatteryNodes,
    _interp_value,
    _machines,
    _node_weights,
    _Stages,
    _stages,
    _store_dsoc,
    _trial_misses,
    dp_summary,
    engine_points,
    load_dp_cycle,
    run_timeseries,
    write_dp_run,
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
    def latched(self) -> int:
        """Pattern index of "latch set" (after the SOC classes)."""
        return self.n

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
    """The mode of every step: Table 2 speed's natural mode, hysteresis and dwell (RB's rule)."""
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
    mode: np.ndarray,
    t_req: np.ndarray,
) -> np.ndarray:
    """Figure 10 + zero demand on each step at one SOC and (updated) latch, before EV override."""
    zero = cal.switch.zero_demand_torque_nm
    pairs = zip(v_start, mode, strict=True)
    out = np.array([paper_rule(cal, soc, float(v), int(m), latch)[0] for v, m in pairs])
    return out & (t_req > zero)


# ------------------------------------------------------------------------- tables
@dataclass
class RuleTables:
    """Per stage, rule pattern and engine point: fuel, SOC change, feasibility; the rule's steps."""

    fuel_g: np.ndarray  #: (stages, patterns, points), BIG where infeasible
    dsoc: np.ndarray  #: (stages, patterns, points, soc_nodes) float32
    feasible: np.ndarray  #: (stages, patterns, points)
    step_ok: np.ndarray  #: (stages, sub, points) the point is feasible on that step (rule mode)
    on: np.ndarray  #: (patterns, stages, sub) engine on (rules + EV override), False on padding
    mode: np.ndarray  #: (stages, sub) the rule's mode
    ev_mode: np.ndarray  #: (stages, sub) the engine-off mode
    force_on: np.ndarray  #: (stages, sub) EV cannot carry the positive demand
    speed_rpm: np.ndarray  #: (points,)
    torque_nm: np.ndarray  #: (points,)
    soc_nodes: np.ndarray
    stage_steps: np.ndarray


def _flat(st: _Stages, a: np.ndarray) -> np.ndarray:
    return a.reshape(st.n_stage, st.sub)


def _cycle_rules(
    cal: Calibration, cycle: Cycle, st: _Stages, classes: SocClasses
) -> tuple[np.ndarray, np.ndarray]:
    """(rule mode (stages, sub), rule on (patterns, stages, sub)) of the whole cycle."""
    n_pad = st.n_stage * st.sub
    t_req, w_out = st.t_req.ravel(), st.w_out.ravel()
    v_start = np.zeros(n_pad)
    n = min(n_pad, cycle.speed_mps.size)
    v_start[:n] = cycle.speed_mps[:n]
    mode = rule_modes(cal, t_req, w_out)
    pats = [rule_on(cal, float(s), False, v_start, mode, t_req) for s in classes.reps]
    pats.append(rule_on(cal, float(classes.reps[0]), True, v_start, mode, t_req))
    on = np.stack([_flat(st, p) for p in pats]) & st.valid[None]
    return _flat(st, mode), on


def _ev_best(
    cfg: PlantConfig, comps: Components, st: _Stages, sl: slice, bn: _BatteryNodes
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Engine off: battery power, feasibility and mode of each step (the cheaper EV mode)."""
    motor = comps.motor
    zero = np.zeros(1)
    res = []
    for m in (1, 2):
        mach = _machines(cfg, motor, m, st, sl, zero, zero)
        p, ok = _battery_power(
            mach, st.t_req[sl, :, None], np.array([False]), motor.max_speed_radps, bn
        )
        res.append((p[..., 0], ok[..., 0]))
    (p1, ok1), (p2, ok2) = res
    take2 = ok2 & (~ok1 | (p2 < p1))
    return np.where(take2, p2, p1), ok1 | ok2, np.where(take2, 2, 1)


def _points_in_mode(
    cfg: PlantConfig,
    comps: Components,
    st: _Stages,
    sl: slice,
    bn: _BatteryNodes,
    spd: np.ndarray,
    trq: np.ndarray,
    mode: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Engine on at each point, in each step's rule mode: battery power and feasibility."""
    motor = comps.motor
    out = []
    for m in (1, 2):
        mach = _machines(cfg, motor, m, st, sl, spd * RPM_TO_RADPS, trq)
        out.append(
            _battery_power(
                mach,
                st.t_req[sl, :, None],
                np.ones(spd.size, dtype=bool),
                motor.max_speed_radps,
                bn,
            )
        )
    in1 = (mode[sl] == 1)[..., None]
    return np.where(in1, out[0][0], out[1][0]), np.where(in1, out[0][1], out[1][1])


def build_rule_tables(
    cycle: Cycle,
    cfg: PlantConfig,
    cal: Calibration,
    grid: DpGrid,
    comps: Components,
    classes: SocClasses,
) -> RuleTables:
    """Fuel and SOC change of every engine point under every rule pattern, every stage."""
    batt = comps.battery
    st = _stages(cycle, cfg, grid)
    spd, trq = engine_points(comps, cfg, grid)
    n_pts, n_pat = spd.size, classes.n + 1
    bn = _battery_nodes(batt, grid)
    mode, on_rule = _cycle_rules(cal, cycle, st, classes)
    fuel_rate = comps.engine.fuel_rate_gps(spd, trq)
    fuel = np.zeros((st.n_stage, n_pat, n_pts))
    dsoc = np.zeros((st.n_stage, n_pat, n_pts, grid.soc_nodes), dtype=np.float32)
    feas = np.zeros((st.n_stage, n_pat, n_pts), dtype=bool)
    step_ok = np.zeros((st.n_stage, st.sub, n_pts), dtype=bool)
    on = np.zeros_like(on_rule)
    ev_mode = np.ones((st.n_stage, st.sub), dtype=np.int64)
    force = np.zeros((st.n_stage, st.sub), dtype=bool)
    margin = cal.switch.ev_power_margin * bn.p_hi
    idx = np.arange(n_pts)
    chunk = max(1, int(1_000_000 // max(1, st.sub * n_pts * 2)))
    for c0 in range(0, st.n_stage, chunk):
        sl = slice(c0, min(st.n_stage, c0 + chunk))
        valid = st.valid[sl]
        p_ev, ok_ev, ev_mode[sl] = _ev_best(cfg, comps, st, sl, bn)
        force[sl] = (
            valid & (st.t_req[sl] > cal.switch.zero_demand_torque_nm) & ~(ok_ev & (p_ev <= margin))
        )
        p_on, ok_on = _points_in_mode(cfg, comps, st, sl, bn, spd, trq, mode)
        step_ok[sl] = ok_on
        for q in range(n_pat):
            on_q = (on_rule[q, sl] | force[sl]) & valid
            on[q, sl] = on_q
            p = np.where(on_q[..., None], p_on, p_ev[..., None])
            ok = np.where(on_q[..., None], ok_on, ok_ev[..., None]) | ~valid[..., None]
            feas[sl, q] = ok.all(axis=1)
            fuel[sl, q] = on_q.sum(axis=1)[:, None] * fuel_rate[None, :] * st.dt
            _store_dsoc(dsoc[:, q], sl, idx, np.where(valid[..., None], p, 0.0), bn, batt, st.dt)
    return RuleTables(
        fuel_g=np.where(feas, fuel, BIG),
        dsoc=dsoc,
        feasible=feas,
        step_ok=step_ok,
        on=on,
        mode=mode,
        ev_mode=ev_mode,
        force_on=force,
        speed_rpm=spd,
        torque_nm=trq,
        soc_nodes=bn.nodes,
        stage_steps=st.stage_steps,
    )


# -------------------------------------------------------------------------- solve
@dataclass
class RuleSolution:
    grid: DpGrid
    tables: RuleTables
    classes: SocClasses
    soc_axis: np.ndarray
    value: np.ndarray  #: (stages + 1, 2 latch states, soc_points) cost-to-go in g
    soc_start: float
    soc_target: float
    fuel_predicted_g: float
    solve_s: float

    def pattern(self, cal: Calibration, soc: float, latch_eff: bool) -> int:
        if latch_eff:
            return self.classes.latched
        return self.classes.class_of(cal, soc, self.soc_axis)


def _stage_costs(
    tab: RuleTables,
    k: int,
    q: int,
    soc: np.ndarray,
    w: np.ndarray,
    v_next: np.ndarray,
    s0: float,
    h: float,
) -> np.ndarray:
    """(len(soc), points) stage fuel + cost-to-go of each engine point under pattern ``q``."""
    ds = w @ tab.dsoc[k, q].astype(float).T
    nxt = _interp_value(v_next, soc[:, None] + ds, s0, h)
    return np.where(tab.feasible[k, q][None, :], tab.fuel_g[k, q][None, :] + nxt, BIG)


def solve_rules(
    cycle: Cycle,
    cfg: PlantConfig,
    cal: Calibration,
    grid: DpGrid | None = None,
    comps: Components | None = None,
    soc_target: float | None = None,
) -> RuleSolution:
    """Build the tables and run the backward value iteration over SOC x latch."""
    grid = grid or DpGrid()
    t0 = time.perf_counter()
    comps = comps if comps is not None else load_components(cfg)
    batt = comps.battery
    soc = np.linspace(batt.soc_min, batt.soc_max, grid.soc_points)
    s0, h = float(soc[0]), float(soc[1] - soc[0])
    classes = soc_classes(cal, soc)
    tab = build_rule_tables(cycle, cfg, cal, grid, comps, classes)
    target = float(cfg.soc_init if soc_target is None else soc_target)
    n_stage = tab.fuel_g.shape[0]
    value = np.empty((n_stage + 1, 2, soc.size))
    dev = np.abs(soc - target)
    beyond = np.maximum(dev - grid.soc_end_window, 0.0)
    value[-1] = grid.terminal_weight_g * (dev + _BEYOND_WINDOW_WEIGHT * beyond)[None]
    wts = _node_weights(soc, tab.soc_nodes)
    # latch after the stage-start update, and the rule pattern it leaves, per latch state
    l_eff = np.array([[update_latch(cal, float(s), bool(b)) for s in soc] for b in (0, 1)])
    pat = np.where(l_eff, classes.latched, classes.ids[None, :])
    for k in range(n_stage - 1, -1, -1):
        for q in np.unique(pat):
            rows = np.flatnonzero((pat == q).any(axis=0))
            nxt_latch = int(q == classes.latched)
            best = _stage_costs(
                tab, k, int(q), soc[rows], wts[rows], value[k + 1, nxt_latch], s0, h
            ).min(axis=1)
            for b in (0, 1):
                hit = pat[b, rows] == q
                value[k, b, rows[hit]] = np.minimum(best[hit], BIG)
    l0 = update_latch(cal, float(cfg.soc_init), False)
    pred = float(_interp_value(value[0, int(l0)], np.array([cfg.soc_init]), s0, h)[0])
    return RuleSolution(
        grid=grid,
        tables=tab,
        classes=classes,
        soc_axis=soc,
        value=value,
        soc_start=float(cfg.soc_init),
        soc_target=target,
        fuel_predicted_g=pred,
        solve_s=time.perf_counter() - t0,
    )


def decision_costs(
    sol: RuleSolution, cal: Calibration, k: int, soc: float, latch: bool
) -> np.ndarray:
    """Stage fuel + cost-to-go of each engine point from the plant's actual state."""
    l_eff = update_latch(cal, soc, latch)
    q = sol.pattern(cal, soc, l_eff)
    w = _node_weights(np.array([soc]), sol.tables.soc_nodes)
    s0, h = float(sol.soc_axis[0]), float(sol.soc_axis[1] - sol.soc_axis[0])
    v_next = sol.value[k + 1, int(l_eff)]
    return _stage_costs(sol.tables, k, q, np.array([soc]), w, v_next, s0, h)[0]


# ---------------------------------------------------------------- re-simulation
def _step_command(
    sol: RuleSolution,
    cal: Calibration,
    plant: Plant,
    k: int,
    j: int,
    d: int,
    cost: np.ndarray,
    latch: bool,
) -> tuple[Command, bool]:
    """The rules on the plant's actual state at step (k, j); the engine point ``d`` when on."""
    tab = sol.tables
    m = plant.measured()
    latch = update_latch(cal, m.soc, latch)
    mode = int(tab.mode[k, j])
    want = paper_rule(cal, m.soc, m.veh_speed_mps, mode, latch)[0]
    if plant.demand().out_torque_req_nm <= cal.switch.zero_demand_torque_nm:
        want = False
    if not want and tab.force_on[k, j]:
        want = True
    if not want:
        return Command(False, int(tab.ev_mode[k, j]), 0.0, 0.0), latch
    if not tab.step_ok[k, j, d] and tab.step_ok[k, j].any():
        # the stage was planned with the engine off here (SOC crossed a threshold): the
        # cheapest point that is feasible on this step
        d = int(np.argmin(np.where(tab.step_ok[k, j], cost, np.inf)))
    return Command(True, mode, float(tab.speed_rpm[d]), float(tab.torque_nm[d])), latch


def _ev_command(plant: Plant, cmd: Command, run_down: int | None) -> tuple[Command, int | None]:
    """The EV mode for an engine that stops now or is still running down.

    The tables assume the engine stands still in EV; the plant runs it down at its rate
    limit with MG1 reacting the inertia, which at speed can overrun a limit in one of the
    modes. So a stop is tried (on a copy of the plant, until the engine stands still) in the
    planned EV mode, then in the other, and the mode is held until the engine stands still."""
    m = plant.measured()
    if m.engine_on:
        n_stop = int(round(STOP_TRIAL_S / plant.cycle.dt_s))
        run_down = cmd.mode
        for mode in (cmd.mode, 3 - cmd.mode):
            if not _trial_misses(plant, dataclasses.replace(cmd, mode=mode), 1, n_stop):
                run_down = mode
                break
    elif m.eng_speed_rpm <= 0.0:
        run_down = None
    if run_down is None:
        return cmd, None
    return dataclasses.replace(cmd, mode=run_down), run_down


def simulate_rules(
    sol: RuleSolution,
    cycle: Cycle,
    cfg: PlantConfig,
    cal: Calibration,
    comps: Components | None = None,
) -> tuple[Plant, pd.DataFrame, list[int]]:
    """Closed loop through the real plant: the rules on every step, the DP's point per stage."""
    plant = Plant(cfg, cycle, comps)
    tab = sol.tables
    chosen: list[int] = []
    cmd_on: list[bool] = []
    cmd_mode: list[int] = []
    latch = False  # the controller's power-up memory
    run_down: int | None = None  # EV mode held while the stopped engine runs down
    k = 0
    while not plant.done:
        cost = decision_costs(sol, cal, k, plant.soc, latch)
        d = int(np.argmin(cost))
        chosen.append(d)
        for j in range(int(tab.stage_steps[k])):
            if plant.done:
                break
            cmd, latch = _step_command(sol, cal, plant, k, j, d, cost, latch)
            if not cmd.engine_on:
                cmd, run_down = _ev_command(plant, cmd, run_down)
            cmd_on.append(cmd.engine_on)
            cmd_mode.append(cmd.mode)
            plant.step(cmd)
        k += 1
    ts = run_timeseries(plant)
    ts["cmd_engine_on"] = np.array(cmd_on, dtype=bool)
    ts["cmd_mode"] = np.array(cmd_mode, dtype=np.int8)
    return plant, ts, chosen


def rule_violations(
    ts: pd.DataFrame, cycle: Cycle, cal: Calibration, tab: RuleTables, soc_start: float
) -> dict[str, int]:
    """Steps whose commanded engine state or mode the rules, on the run's own states, forbid.

    The states are the time series' (SOC at the step start = the previous step's end, the
    demand), the vehicle speed at the step start the trace's (equal to the car's without a
    trace miss). ``ev_override`` counts the steps the engine ran only because electric
    driving could not carry the demand (allowed, as in the controller).
    """
    n = len(ts)
    soc0 = np.concatenate([[soc_start], ts["soc"].to_numpy()[:-1]])
    v0 = cycle.speed_mps[:n]
    demand = ts["out_torque_req_nm"].to_numpy()
    on_cmd = ts["cmd_engine_on"].to_numpy().astype(bool)
    mode_cmd = ts["cmd_mode"].to_numpy()
    mode_rule = tab.mode.ravel()[:n]
    force = tab.force_on.ravel()[:n]
    out = {
        "engine_on_against_rule": 0,
        "engine_off_against_rule": 0,
        "mode_against_rule": 0,
        "ev_override": 0,
    }
    latch = False
    zero = cal.switch.zero_demand_torque_nm
    for i in range(n):
        latch = update_latch(cal, float(soc0[i]), latch)
        want = paper_rule(cal, float(soc0[i]), float(v0[i]), int(mode_rule[i]), latch)[0]
        want = want and demand[i] > zero
        if on_cmd[i] and not want:
            key = "ev_override" if force[i] else "engine_on_against_rule"
            out[key] += 1
        elif want and not on_cmd[i]:
            out["engine_off_against_rule"] += 1
        if on_cmd[i] and mode_cmd[i] != mode_rule[i]:
            out["mode_against_rule"] += 1
    return out


# ------------------------------------------------------------------------------ run
def run_dp_rules(
    cycle_name: str,
    cfg: PlantConfig,
    cal: Calibration,
    grid: DpGrid | None = None,
    *,
    duration_s: float | None = None,
    out_dir: Path | None = None,
    cycle: Cycle | None = None,
    soc_target: float | None = None,
) -> dict[str, Any]:
    """Solve under the paper's rules, re-simulate, and (with ``out_dir``) write
    ``<out_dir>/<cycle>_dp_rules/`` (the same files as the free DP's run)."""
    grid = grid or DpGrid()
    t0 = time.perf_counter()
    cycle = cycle or load_dp_cycle(cycle_name, cfg, duration_s)
    comps = load_components(cfg)
    sol = solve_rules(cycle, cfg, cal, grid, comps, soc_target=soc_target)
    t_solve = time.perf_counter() - t0
    plant, ts, _ = simulate_rules(sol, cycle, cfg, cal, comps)
    tab = sol.tables
    info = {
        "rules": "paper",
        "grid": asdict(grid),
        "decisions": int(tab.speed_rpm.size),
        "stages": int(tab.fuel_g.shape[0]),
        "soc_classes": [float(s) for s in sol.classes.reps],
        "switch": dataclasses.asdict(cal.switch),
        "soc_target": sol.soc_target,
        "fuel_predicted_g": sol.fuel_predicted_g,
        "solve_s": round(t_solve, 3),
        "duration_s": duration_s,
        "rule_violations": rule_violations(ts, cycle, cal, tab, cfg.soc_init),
        "mode2_share_engine_on": _mode2_share(ts),
        # the rule's shifts are not held for the synchronous point (docs/optimum.md)
        "mode_shifts_off_sync": int(
            ts["events"].fillna("").astype(str).str.contains("mode_shift_off_sync").sum()
        ),
    }
    summary = dp_summary(
        "dp_rules", cycle_name, cycle, cfg, plant, ts, time.perf_counter() - t0, info
    )
    return write_dp_run(out_dir, cycle_name, ts, summary)


def _mode2_share(ts: pd.DataFrame) -> float:
    on = ts["cmd_engine_on"].to_numpy().astype(bool)
    return float((ts["cmd_mode"].to_numpy()[on] == 2).mean()) if on.any() else 0.0
