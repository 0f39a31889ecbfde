"""The rule DP's closed-loop re-simulation, its rule check and its run (``hil-run dp --rules``).

The controller's engine switch decides on every step from the plant's actual state and the
memory the commands leave; the DP's solution (:mod:`.dp_rules`) gives the engine point per
stage. ``rule_violations`` replays the switch on the time series afterwards.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from controller.calibration import Calibration
from controller.interface import STEPS_SATURATED, Inputs, Memory
from controller.mode import ev_mode
from controller.switch import engine_switch
from plant.components import Components, load_components
from plant.config import PlantConfig
from plant.cycles import Cycle
from plant.model import Command, Plant

from .dp import (
    STOP_TRIAL_S,
    DpGrid,
    _trial_misses,
    dp_summary,
    gear_share,
    gear_steered,
    load_dp_cycle,
    run_timeseries,
    write_dp_run,
)
from .dp_rules import RuleSolution, RuleTables, decision_costs, solve_rules


# ---------------------------------------------------------------- re-simulation
def _inputs(plant: Plant, k: int) -> Inputs:
    """What the controller would read at the coming step (the plant's measured state)."""
    m, dem = plant.measured(), plant.demand()
    return Inputs(
        step=k, out_torque_req_nm=dem.out_torque_req_nm, out_speed_radps=dem.out_speed_radps,
        veh_speed_mps=m.veh_speed_mps, soc=m.soc, batt_voltage_v=m.batt_voltage_v,
        batt_current_a=m.batt_current_a, engine_on=m.engine_on, mode=m.mode,
        eng_speed_rpm=m.eng_speed_rpm,
    )  # fmt: skip


def _step_command(
    sol: RuleSolution, cal: Calibration, inputs: Inputs, at: tuple[int, int, int],
    cost: np.ndarray, memory: Memory,
) -> tuple[Command, bool]:
    """The controller's engine switch (:func:`controller.switch.engine_switch`: Figure 10,
    zero demand, minimum on/off time, EV override) on the plant's state at step ``at`` =
    (stage, step, engine point); the DP's engine point when on. Returns (command, latch)."""
    tab = sol.tables
    k, j, d = at
    sw = engine_switch(cal, inputs, memory, not bool(tab.force_on[k, j]))
    if not sw.engine_on:
        p, ok = tab.p_ev[k, j], tab.ok_ev[k, j]
        mode = ev_mode(
            (float(p[0]), float(p[1])), (0.0 if ok[0] else 1.0, 0.0 if ok[1] else 1.0),
            memory.mode, bool(tab.synchronous[k, j, memory.mode - 1]), True,
            cal.mode.ev_shift_gain_w,
        )  # fmt: skip
        return Command(False, mode, 0.0, 0.0), sw.soc_latch
    if not tab.step_ok[k, j, d] and tab.step_ok[k, j].any():
        # the stage was planned with the engine off here (SOC crossed a threshold): the
        # cheapest point that is feasible on this step
        d = int(np.argmin(np.where(tab.step_ok[k, j], cost, np.inf)))
    mode = int(tab.mode[k, j])
    if tab.gear_mode is not None and tab.gear_mode[d]:
        mode = int(tab.gear_mode[d])  # simulate_rules steers the engine into it first
    cmd = Command(True, mode, float(tab.speed_rpm[d]), float(tab.torque_nm[d]))
    return cmd, sw.soc_latch


def next_memory(memory: Memory, engine_on: bool, mode: int, latch: bool) -> Memory:
    """The controller's memory after a command (timers as in :mod:`controller.strategy`)."""
    sat = STEPS_SATURATED
    eng = 1 if engine_on != memory.engine_on else min(memory.engine_steps + 1, sat)
    mode_steps = 1 if mode != memory.mode else min(memory.mode_steps + 1, sat)
    return dataclasses.replace(
        memory, engine_on=engine_on, mode=mode, engine_steps=eng, mode_steps=mode_steps,
        soc_latch=latch,
    )  # fmt: skip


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
    sol: RuleSolution, cycle: Cycle, cfg: PlantConfig, cal: Calibration,
    comps: Components | None = None,
) -> tuple[Plant, pd.DataFrame, list[int]]:
    """Closed loop through the real plant: the rules on every step, the DP's point per stage."""
    plant = Plant(cfg, cycle, comps)
    tab = sol.tables
    chosen: list[int] = []
    cmds: list[Command] = []
    memory = Memory.initial()  # the controller's power-up memory
    run_down: int | None = None  # EV mode held while the stopped engine runs down
    k = 0
    while not plant.done:
        cost = decision_costs(sol, cal, k, plant.soc, memory.soc_latch, memory.mode)
        d = int(np.argmin(cost))
        chosen.append(d)
        for j in range(int(tab.stage_steps[k])):
            if plant.done:
                break
            inputs = _inputs(plant, plant.step_index)
            cmd, latch = _step_command(sol, cal, inputs, (k, j, d), cost, memory)
            if not cmd.engine_on:
                cmd, run_down = _ev_command(plant, cmd, run_down)
            # the rules see a gear as the rule's mode it was entered from
            rule_cmd = cmd if cmd.mode <= 2 else dataclasses.replace(cmd, mode=int(tab.mode[k, j]))
            cmds.append(rule_cmd)
            memory = next_memory(memory, cmd.engine_on, rule_cmd.mode, latch)
            plant.step(gear_steered(cmd, plant))
        k += 1
    ts = run_timeseries(plant)
    ts["cmd_engine_on"] = np.array([c.engine_on for c in cmds], dtype=bool)
    ts["cmd_mode"] = np.array([c.mode for c in cmds], dtype=np.int8)
    return plant, ts, chosen


def rule_violations(
    ts: pd.DataFrame, cycle: Cycle, cal: Calibration, tab: RuleTables, soc_start: float
) -> dict[str, int]:
    """Steps whose commanded engine state or mode the controller's rules, replayed on the
    run's own states, forbid.

    :func:`controller.switch.engine_switch` is replayed step by step with the time series'
    states (SOC at the step start = the previous step's end, the demand and output speed;
    the vehicle speed at the step start is the trace's, equal to the car's without a trace
    miss) and the memory the commands leave (engaged mode, engine timer, latch). With the
    engine on, the mode must be the rule's. ``ev_override`` counts the steps the engine ran
    only because electric driving could not carry the demand (allowed, as in the
    controller)."""
    n = len(ts)
    soc0 = np.concatenate([[soc_start], ts["soc"].to_numpy()[:-1]])
    v0 = cycle.speed_mps[:n]
    demand = ts["out_torque_req_nm"].to_numpy()
    w_out = ts["out_speed_radps"].to_numpy()
    on_cmd = ts["cmd_engine_on"].to_numpy().astype(bool)
    mode_cmd = ts["cmd_mode"].to_numpy().astype(int)
    mode_rule = tab.mode.ravel()[:n]
    force = tab.force_on.ravel()[:n]
    out = dict.fromkeys(
        ("engine_on_against_rule", "engine_off_against_rule", "mode_against_rule", "ev_override"),
        0,
    )
    memory = Memory.initial()
    for i in range(n):
        inputs = Inputs(
            step=i, out_torque_req_nm=float(demand[i]), out_speed_radps=float(w_out[i]),
            veh_speed_mps=float(v0[i]), soc=float(soc0[i]), batt_voltage_v=0.0,
            batt_current_a=0.0, engine_on=memory.engine_on, mode=memory.mode, eng_speed_rpm=0.0,
        )  # fmt: skip
        sw = engine_switch(cal, inputs, memory, not bool(force[i]))
        if on_cmd[i] != sw.engine_on:
            key = "engine_on_against_rule" if on_cmd[i] else "engine_off_against_rule"
            out[key] += 1
        elif on_cmd[i] and sw.reason == "ev_infeasible":
            out["ev_override"] += 1
        if on_cmd[i] and mode_cmd[i] != mode_rule[i]:
            out["mode_against_rule"] += 1
        memory = next_memory(memory, bool(on_cmd[i]), int(mode_cmd[i]), sw.soc_latch)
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
        "fixed_gear_share_engine_on": gear_share(ts),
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
