"""The backward ("quasi-static") plant of the AHS-II two-mode hybrid, stepped by commands.

One :meth:`Plant.step` is one control period. The cycle gives the speed the car
must reach at the end of the step; the vehicle model turns it into the torque the
transmission output must deliver (:class:`Demand`); the command sets the engine
(on/off, speed and torque set-points) and the eCVT mode; the plant then solves the
machines' speeds and torques from the kinematics (eqs 5-12) plus the torque that
changes shaft speeds, applies every limit (engine torque curve, MG torque and speed,
battery power), and integrates SOC (eq 21) and fuel. What the plant decides on its
own, and the event tag it leaves in the step's ``events``:

- engine off: unfuelled, its speed runs down to 0 at the speed-rate limit, MG1
  reacting the inertia (and recovering its kinetic energy).
- engine on: its speed follows the set-point at most at
  ``engine.speed_rate_limit_rpm_per_s``; below ``min_running_speed_rpm`` it is being
  cranked (``eng_cranking``: no fuel, no torque); above it, it is fuelled and
  delivers the torque set-point clamped to [0, max curve] (``eng_torque_clamped``).
- the engine torque is *reduced* (never raised) when MG1/MG2 or the battery cannot
  react it while delivering the demand (``eng_torque_limited``).
- traction the powertrain cannot deliver: it delivers the most it can, the car
  falls short of the trace (its actual speed is integrated and the next demand
  aims back at the trace), the step counts a trace miss with the shortfall.
- braking: the machines regenerate up to their limits and the battery's, the
  friction brakes take the rest (``friction_brake``; not a trace miss).
- a mode shift engages the commanded mode at the start of the step through the
  oncoming clutch, whose slip is the old mode's MG1 speed: synchronous (|w_mg1| <=
  sync tolerance) it is ``mode_shift``, otherwise ``mode_shift_off_sync``. The
  clutch dissipates ``shift_loss_j`` >= 0 (its slip loss, or the whole drop in
  rotating kinetic energy if that is larger) and the machines supply, from the
  battery, whatever the new mode's kinetic energy plus that loss takes: no shift
  creates energy (docs/model.md §4). They pay it at up to ``SHIFT_SUPPLY_SHARE`` of
  the pack's discharge limit, so a large shift takes several steps; a further shift
  commanded before it is paid is refused (mode held, ``mode_shift_pending``). With the
  fixed gears on, a gear entry (within the sync tolerance, else ``shift_refused``) and
  exit are priced by the same rule (``_shift_energy``); a gear that must open
  (``fixed_gear_released``) opens even while a shift is being paid.
- when no feasible split exists even at zero output torque (an MG over its speed
  limit, say), the engine speed is held for the step (``eng_speed_held``) and, if
  that is not enough, the step runs engine torque 0 / output torque 0 with the
  machines past their limits (``mg_limit_exceeded``).

See docs/model.md for the equations, the derivations and every parameter.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from operator import attrgetter
from typing import Any

import numpy as np
import pandas as pd

from .components import Components, load_components
from .config import RPM_TO_RADPS, PlantConfig
from .cycles import Cycle
from .errors import CommandError, ConfigError, SimulationError
from .frozen import builder
from .transmission import (
    FIXED_GEAR_MODES,
    FixedGear,
    fixed_gear,
    lumped_inertias,
    shift_energy_j,
    speed_coefficients,
    torque_coefficients,
)
from .vehicle import StepLoad, VehicleModel

RADPS_TO_RPM = 30.0 / math.pi

#: the per-step time-series columns (docs/architecture.md), in order
TIME_SERIES_COLUMNS: tuple[str, ...] = (
    "step", "time_s", "speed_ref_mps", "speed_mps", "accel_mps2", "out_torque_req_nm",
    "out_torque_nm", "out_speed_radps", "engine_on", "mode", "engine_speed_rpm",
    "engine_torque_nm", "engine_power_w", "fuel_rate_gps", "fuel_g", "engine_bsfc_g_per_kwh",
    "engine_efficiency", "mg1_speed_rpm", "mg1_torque_nm", "mg1_elec_w", "mg1_efficiency",
    "mg2_speed_rpm", "mg2_torque_nm", "mg2_elec_w", "mg2_efficiency", "batt_power_w",
    "batt_current_a", "batt_voltage_v", "soc", "friction_brake_w", "shift_loss_j", "trace_miss",
    "shortfall_nm", "events",
)  # fmt: skip

#: a shortfall at or below this (output-shaft N m) is numerical noise, not a trace miss
TRACE_MISS_TOLERANCE_NM = 1e-3
#: share of the pack's discharge limit the machines may spend on bringing a shift's shafts
#: to speed; the rest stays for traction. At 60 kW a typical off-sync shift (2-8 kJ) is
#: paid in 1-3 steps, about the 0.2-0.5 s a clutch-to-clutch shift takes
SHIFT_SUPPLY_SHARE = 0.5
_TORQUE_SEARCH_TOL_NM = 1e-4
_POWER_TOL_W = 1e-6


@dataclass(frozen=True, slots=True)
class Command:
    """The controller's command for one step (the CTRL_COMMAND frame)."""

    engine_on: bool
    mode: int
    engine_speed_rpm: float
    engine_torque_nm: float


@dataclass(frozen=True, slots=True)
class Demand:
    """What the coming step asks of the powertrain (the PLANT_DEMAND frame).

    ``out_torque_req_nm`` is the torque the transmission output shaft must deliver
    over the step (road load + vehicle inertia, before the final drive; negative
    when braking) at mean output speed ``out_speed_radps``; ``veh_speed_mps`` and
    ``accel_mps2`` are the step's mean speed and acceleration.
    """

    step: int
    time_s: float
    out_torque_req_nm: float
    out_speed_radps: float
    veh_speed_mps: float
    accel_mps2: float


@dataclass(frozen=True, slots=True)
class Measured:
    """Plant state at the start of the step (result of the previous command).

    Speeds are instantaneous; ``batt_voltage_v``/``batt_current_a``,
    ``eng_torque_nm``, ``friction_brake_torque_nm`` (at the wheels) and
    ``trace_miss`` are those of the previous step (open-circuit voltage and zeros
    before the first step).
    """

    soc: float
    batt_voltage_v: float
    batt_current_a: float
    engine_on: bool
    mode: int
    eng_speed_rpm: float
    eng_torque_nm: float
    veh_speed_mps: float
    mg1_speed_rpm: float
    mg2_speed_rpm: float
    friction_brake_torque_nm: float
    trace_miss: bool


@dataclass(frozen=True, slots=True)
class StepRecord:
    """One row of the time series (see ``TIME_SERIES_COLUMNS`` and docs/model.md).

    Speeds, torques and powers are means over the step; ``soc`` is at its end;
    ``fuel_g`` is the fuel burnt in this step; ``mg*_elec_w`` is DC-side (inverter
    included, they sum to ``batt_power_w``); ``mg*_efficiency`` is the machine map
    efficiency at the point (NaN without mechanical power); ``out_torque_nm`` is what
    the transmission delivered (friction brakes not included).
    """

    step: int
    time_s: float
    speed_ref_mps: float
    speed_mps: float
    accel_mps2: float
    out_torque_req_nm: float
    out_torque_nm: float
    out_speed_radps: float
    engine_on: bool
    mode: int
    engine_speed_rpm: float
    engine_torque_nm: float
    engine_power_w: float
    fuel_rate_gps: float
    fuel_g: float
    engine_bsfc_g_per_kwh: float
    engine_efficiency: float
    mg1_speed_rpm: float
    mg1_torque_nm: float
    mg1_elec_w: float
    mg1_efficiency: float
    mg2_speed_rpm: float
    mg2_torque_nm: float
    mg2_elec_w: float
    mg2_efficiency: float
    batt_power_w: float
    batt_current_a: float
    batt_voltage_v: float
    soc: float
    friction_brake_w: float
    shift_loss_j: float
    trace_miss: bool
    shortfall_nm: float
    events: str


assert tuple(f.name for f in fields(StepRecord)) == TIME_SERIES_COLUMNS

# the step loop's constructors: the fields positionally, in declaration order (plant.frozen)
_new_demand = builder(Demand)
_new_measured = builder(Measured)
_new_record = builder(StepRecord)


@dataclass(frozen=True)
class EnergyAudit:
    """Energy balance of the run so far (all J), FASTSim ``set_post_scalars`` style.

    Sources: ``fuel_energy_j`` (LHV) and the battery's chemical energy given up
    (``-battery_chemical_change_j``). Sinks: engine, machine, inverter and battery
    losses, friction brakes, road load (aero, rolling, grade), the change of
    vehicle kinetic energy (equivalent mass, eq 17) and of the rotating shafts, and
    the clutch loss of mode shifts (``shift_loss_j`` >= 0; the machines draw
    ``shift_supply_j`` >= 0 from the battery for it and for the new mode's rotating
    energy, docs/model.md §4). ``shift_supply_due_j`` is what they still owed the last
    shift when the run stopped: the closure counts it as a source, since the shafts are
    already at speed; it is 0 unless a run stops within a few steps of a shift.
    ``battery_limit_energy_j`` is nonzero only
    after steps that ran past the limits with the pack empty (energy it could not have
    given, > 0) or full (energy it could not take, < 0); SOC is held at 0 or 1 then.
    ``closure_error`` is the residual over ``reference_j`` (fuel energy + gross
    battery discharge).
    """

    steps: int
    distance_m: float
    fuel_g: float
    fuel_energy_j: float
    engine_brake_energy_j: float
    engine_loss_j: float
    mg1_loss_j: float
    mg2_loss_j: float
    inverter_loss_j: float
    battery_terminal_energy_j: float
    battery_resistive_loss_j: float
    battery_coulombic_loss_j: float
    battery_chemical_change_j: float
    battery_discharge_gross_j: float
    battery_limit_energy_j: float
    friction_brake_j: float
    aero_j: float
    rolling_j: float
    grade_j: float
    road_load_j: float
    vehicle_kinetic_change_j: float
    rotating_kinetic_change_j: float
    shift_loss_j: float
    shift_supply_j: float
    shift_supply_due_j: float
    soc_start: float
    soc_end: float
    trace_misses: int
    reference_j: float
    closure_residual_j: float
    closure_error: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class _Pass:
    """Solution of one step for one speed trajectory (internal)."""

    __slots__ = (
        "load", "w_e", "dw_e", "w_out", "w1", "w2", "te", "te_cap", "t_pt", "t1", "t2",
        "p1", "p2", "l1", "l2", "inv1", "inv2", "running", "feasible", "p_lo", "p_hi",
        "c1", "d1", "k1", "c2", "d2", "k2", "m1", "m2", "fg", "ma", "mb", "te_wot",
        "pb_te", "pb_t_out", "pb_t", "pb1", "pb2",
    )  # fmt: skip

    load: StepLoad
    w_e: float
    dw_e: float
    w_out: float
    w1: float
    w2: float
    te: float
    te_cap: float
    t_pt: float
    t1: float
    t2: float
    p1: float
    p2: float
    l1: float
    l2: float
    inv1: float
    inv2: float
    running: bool
    feasible: bool
    p_lo: float
    p_hi: float
    # T_mgj = cj * T_e + dj * T_out + kj (kj: inertia torques); mj: torque limits
    c1: float
    d1: float
    k1: float
    c2: float
    d2: float
    k2: float
    m1: float
    m2: float
    # fixed gear (None in modes 1-2): then c, d, k map to X = ρ1 T_mg1 + ρ2 T_mg2, the
    # machines' share at the output, m1 = m2 = the limit of X, ma/mb the machines' own limits
    fg: FixedGear | None
    ma: float
    mb: float
    te_wot: float  # the engine's full-load torque at w_e (0 when not running)
    # the split _pb tried last: its (te, t_out) objects, machine torques and power_at() results
    pb_te: float | None
    pb_t_out: float | None
    pb_t: tuple[float, float]
    pb1: tuple[float, float, float]
    pb2: tuple[float, float, float]


class Plant:
    """Backward plant stepped through ``cycle`` (see the module docstring for its behaviour)."""

    def __init__(self, config: PlantConfig, cycle: Cycle, components: Components | None = None):
        if abs(cycle.dt_s - config.control_period_s) > 1e-9:
            raise ConfigError(
                f"cycle {cycle.name} is sampled every {cycle.dt_s:g} s but control_period_s is "
                f"{config.control_period_s:g} s; load it with dt_s={config.control_period_s:g}"
            )
        self.config = config
        self.cycle = cycle
        self.components = components if components is not None else load_components(config)
        self._veh = VehicleModel(config.vehicle, config.transmission)
        tp = config.transmission
        self._tp = tp
        self._dt = float(cycle.dt_s)
        self._kin = {m: speed_coefficients(m, tp.i1, tp.i2) for m in (1, 2)}
        self._tq = {m: torque_coefficients(m, tp.i1, tp.i2) for m in (1, 2)}
        self._inert = {m: lumped_inertias(tp, m) for m in (1, 2)}
        self._gears: dict[int, FixedGear] = {}
        if tp.fixed_gears:
            for m in FIXED_GEAR_MODES:
                g = fixed_gear(m, tp.i1, tp.i2)
                self._gears[m] = g
                self._kin[m] = ((0.0, g.mg1_ratio), (0.0, g.mg2_ratio))
                self._tq[m] = ((-g.engine_ratio, 1.0), (-g.engine_ratio, 1.0))  # of X, see _setup
                self._inert[m] = lumped_inertias(tp, g.base_mode)
        self._has_gears = bool(self._gears)
        #: per mode, what _setup needs: (a1, b1, a2, b2, c1, d1, c2, d2, -c1 I_e, -c2 I_e,
        #: I_mg1, I_mg2, gear); -cj I_e is the very product _setup's -cj * I_e * dw_e starts with
        self._mc: dict[int, tuple[Any, ...]] = {}
        for m, ((a1, b1), (a2, b2)) in self._kin.items():
            (c1, d1), (c2, d2) = self._tq[m]
            inert = self._inert[m]
            self._mc[m] = (a1, b1, a2, b2, c1, d1, c2, d2, -c1 * inert.engine,
                           -c2 * inert.engine, inert.mg1, inert.mg2, self._gears.get(m))
        self._sync_tol = tp.sync_tolerance_rpm * RPM_TO_RADPS
        eng = config.engine
        self._w_e_min = eng.min_running_speed_rpm * RPM_TO_RADPS
        self._w_e_run = self._w_e_min - 1e-9  # the running test's threshold, as _setup had it
        self._w_e_max = eng.max_speed_rpm * RPM_TO_RADPS
        self._w_e_rate = eng.speed_rate_limit_rpm_per_s * RPM_TO_RADPS
        self._lhv = eng.fuel_lhv_j_per_kg
        self._v_ref = [float(v) for v in cycle.speed_mps]
        self._grade = [float(g) for g in 0.5 * (cycle.grade[1:] + cycle.grade[:-1])]
        self._time = [float(t) for t in cycle.time_s]
        vr = self._v_ref
        self._v_ref_mean = [0.5 * (vr[i] + vr[i + 1]) for i in range(len(vr) - 1)]
        self._n = cycle.n_steps
        # state at the start of the current step
        self._k = 0
        self._v = self._v_ref[0]
        self._soc = float(config.soc_init)
        self._w_e = 0.0
        self._mode = 1
        self._running = False
        self._last_v_batt = self.components.battery.voc_lookup.at(self._soc)
        self._last_i_batt = 0.0
        self._last_te = 0.0
        self._last_fric_wheel_nm = 0.0
        self._last_miss = False
        #: (step, demand, end speed aimed at, its load) of the coming step, once asked for
        self._demand: tuple[int, Demand, float, StepLoad] | None = None
        #: the battery power window of the step being solved (_power_window, once a step)
        self._window = (0.0, 0.0)
        self._a_catch = float(config.catch_up_accel_mps2)
        self._records: list[StepRecord] = []
        #: the last step's record as a tuple in ``TIME_SERIES_COLUMNS`` order (its fields'
        #: order): the row a streamed time series writes, without reading 34 attributes back
        self.last_row: tuple[Any, ...] = ()
        # the step loop's per-config constants and bound lookups, fetched once
        comps = self.components
        self._opv = self._veh.out_per_v
        self._kf = self._veh.kf
        self._power_at = comps.motor.power_at
        self._mg_w_max = comps.motor.max_speed_radps
        self._mg_tmax_at = comps.motor.max_torque_lookup.at
        self._eng_tmax_at = comps.engine.max_torque_lookup.at
        self._fuel_at = comps.engine.fuel_lookup.at
        #: (SOC, Voc, R_dis) the step's power window looked up, reused for its current
        self._batt_now = (math.nan, 0.0, 0.0)
        # audit accumulators
        self._soc0 = self._soc
        self._v0 = self._v
        self._ke_rot0 = self._ke_rot(self._mode, self._w_e, self._v * self._veh.out_per_v)
        self._acc = dict.fromkeys(
            ("fuel_g", "engine_j", "mg1_loss_j", "mg2_loss_j", "inverter_loss_j", "batt_terminal_j",
             "batt_res_j", "batt_coul_j", "batt_dis_gross_j", "friction_j", "aero_j", "rolling_j",
             "grade_j", "shift_loss_j", "shift_supply_j", "distance_m", "batt_limit_j"),
            0.0,
        )  # fmt: skip
        self._misses = 0
        #: battery power the machines draw this step to carry out its mode shift (W)
        self._p_shift = 0.0
        #: what the machines still owe the last shift (J): its supply is paid over steps
        self._shift_due_j = 0.0

    # ------------------------------------------------------------------ public API

    @staticmethod
    def safe_command() -> Command:
        """Engine off, mode 1, zero set-points (the plant's reaction to a lost controller)."""
        return Command(engine_on=False, mode=1, engine_speed_rpm=0.0, engine_torque_nm=0.0)

    @property
    def n_steps(self) -> int:
        return self.cycle.n_steps

    @property
    def step_index(self) -> int:
        """Index of the next step to run."""
        return self._k

    @property
    def done(self) -> bool:
        return self._k >= self._n

    @property
    def soc(self) -> float:
        return self._soc

    def demand(self) -> Demand:
        """The coming step's demand: from the car's actual speed to the trace's next sample."""
        return self._current_demand()[1]

    def measured(self) -> Measured:
        """The plant state the controller sees at the start of the coming step."""
        v, w_e = self._v, self._w_e
        w_out = v * self._veh.out_per_v
        (a1, b1), (a2, b2) = self._kin[self._mode]
        return _new_measured(
            self._soc,  # soc
            self._last_v_batt,  # batt_voltage_v
            self._last_i_batt,  # batt_current_a
            self._running,  # engine_on
            self._mode,  # mode
            w_e * RADPS_TO_RPM,  # eng_speed_rpm
            self._last_te,  # eng_torque_nm
            v,  # veh_speed_mps
            (a1 * w_e + b1 * w_out) * RADPS_TO_RPM,  # mg1_speed_rpm
            (a2 * w_e + b2 * w_out) * RADPS_TO_RPM,  # mg2_speed_rpm
            self._last_fric_wheel_nm,  # friction_brake_torque_nm
            self._last_miss,  # trace_miss
        )

    def step(self, command: Command) -> StepRecord:
        """Apply ``command`` for one control step and advance; returns the step's record."""
        if self._k >= self._n:
            raise SimulationError(f"cycle {self.cycle.name} finished after {self.n_steps} steps")
        cmd = _checked(command, self._has_gears)
        cached = self._demand
        if cached is None or cached[0] != self._k:
            cached = self._current_demand()
        k, demand, v_target, load = cached
        dt = self._dt
        opv = self._opv
        v0 = self._v
        v1 = v_target
        grade = self._grade[k]
        events: list[str] = []
        mode = cmd.mode
        w_e0 = self._w_e
        if self._has_gears:
            mode = self._gear_mode(cmd, v0, v1, events)
        shift_loss = 0.0
        if mode != self._mode:
            if self._shift_due_j > 0.0 and "fixed_gear_released" not in events:
                # the last shift's shafts are still being brought to speed (a gear that has to
                # open still opens: that costs nothing, see _shift_energy)
                events.append("mode_shift_pending")
                mode = self._mode
            else:
                shift_loss, supply = self._shift_energy(mode, w_e0, v0 * opv, events)
                self._shift_due_j += supply
        # a pure function of the SOC, which stays put until the step is committed
        self._window = window = self._power_window()
        if self._shift_due_j > 0.0:
            cap = SHIFT_SUPPLY_SHARE * max(window[1], 0.0)
            self._p_shift = min(self._shift_due_j / dt, cap)

        # engine speed trajectory over the step
        on = cmd.engine_on
        if on:
            target = cmd.engine_speed_rpm * RPM_TO_RADPS
            if target > self._w_e_max:
                events.append("eng_speed_clamped")
                target = self._w_e_max
            elif target < 0.0:
                target = 0.0
        else:
            target = 0.0
        step_max = self._w_e_rate * dt
        w_e1 = w_e0 + min(max(target - w_e0, -step_max), step_max)
        te_cmd = cmd.engine_torque_nm if on else 0.0
        if on and te_cmd < 0.0:
            events.append("eng_torque_clamped")

        gear = self._gears.get(mode) if self._has_gears else None
        if gear is not None:
            w_e0 = gear.engine_ratio * v0 * opv  # the clutch locks
            w_e1 = gear.engine_ratio * v1 * opv
            if abs(cmd.engine_speed_rpm * RPM_TO_RADPS - w_e1) > self._sync_tol:
                events.append("eng_speed_tied")
        # the demand's load is this trajectory's (same v0, v1, grade): not computed again
        res = self._solve(v0, v1, grade, w_e0, w_e1, mode, on, te_cmd, load)
        t_req = res.load.out_torque_nm
        if t_req > 0.0 and (not res.feasible or res.t_pt < t_req - TRACE_MISS_TOLERANCE_NM):
            # traction the powertrain cannot deliver: the car falls behind the trace
            res, v1, w_e1 = self._catch_up(v0, v1, grade, w_e0, w_e1, mode, on, te_cmd, events)
        elif not res.feasible:
            res, w_e1 = self._attempt(v0, v1, grade, w_e0, w_e1, mode, on, te_cmd, events)
        if gear is not None:
            w_e1 = gear.engine_ratio * v1 * opv  # tied to where the car actually got
        return self._commit(k, demand, cmd, res, v0, v1, w_e0, w_e1, mode, shift_loss, events)

    def results(self) -> pd.DataFrame:
        """All step records so far as a DataFrame with exactly ``TIME_SERIES_COLUMNS``."""
        getter = attrgetter(*TIME_SERIES_COLUMNS)
        rows = [getter(r) for r in self._records]
        df = pd.DataFrame.from_records(rows, columns=list(TIME_SERIES_COLUMNS))
        if not rows:
            return df
        df["engine_on"] = df["engine_on"].astype(bool)
        df["trace_miss"] = df["trace_miss"].astype(bool)
        df["mode"] = df["mode"].astype(np.int8)
        df["step"] = df["step"].astype(np.int64)
        return df

    def audit(self) -> EnergyAudit:
        """Energy audit of the steps run so far (closes to ~1e-6 of the energy throughput)."""
        a = self._acc
        batt = self.components.battery
        fuel_j = a["fuel_g"] * 1e-3 * self._lhv
        chem = float(batt.chemical_energy_j(self._soc) - batt.chemical_energy_j(self._soc0))
        m_eq = self._veh.m_eq_kg
        ke_veh = 0.5 * m_eq * (self._v * self._v - self._v0 * self._v0)
        ke_rot = self._ke_rot(self._mode, self._w_e, self._v * self._veh.out_per_v) - self._ke_rot0
        road = a["aero_j"] + a["rolling_j"] + a["grade_j"]
        sinks = (
            a["mg1_loss_j"] + a["mg2_loss_j"] + a["inverter_loss_j"] + a["batt_res_j"]
            + a["batt_coul_j"] + a["friction_j"] + road + ke_veh + ke_rot + a["shift_loss_j"]
        )  # fmt: skip
        residual = a["engine_j"] - chem + a["batt_limit_j"] + self._shift_due_j - sinks
        reference = fuel_j + a["batt_dis_gross_j"]
        if reference <= 0.0:
            reference = abs(road) + abs(ke_veh) + a["friction_j"]
        return EnergyAudit(
            steps=self._k,
            distance_m=a["distance_m"],
            fuel_g=a["fuel_g"],
            fuel_energy_j=fuel_j,
            engine_brake_energy_j=a["engine_j"],
            engine_loss_j=fuel_j - a["engine_j"],
            mg1_loss_j=a["mg1_loss_j"],
            mg2_loss_j=a["mg2_loss_j"],
            inverter_loss_j=a["inverter_loss_j"],
            battery_terminal_energy_j=a["batt_terminal_j"],
            battery_resistive_loss_j=a["batt_res_j"],
            battery_coulombic_loss_j=a["batt_coul_j"],
            battery_chemical_change_j=chem,
            battery_discharge_gross_j=a["batt_dis_gross_j"],
            battery_limit_energy_j=a["batt_limit_j"],
            friction_brake_j=a["friction_j"],
            aero_j=a["aero_j"],
            rolling_j=a["rolling_j"],
            grade_j=a["grade_j"],
            road_load_j=road,
            vehicle_kinetic_change_j=ke_veh,
            rotating_kinetic_change_j=ke_rot,
            shift_loss_j=a["shift_loss_j"],
            shift_supply_j=a["shift_supply_j"],
            shift_supply_due_j=self._shift_due_j,
            soc_start=self._soc0,
            soc_end=self._soc,
            trace_misses=self._misses,
            reference_j=reference,
            closure_residual_j=residual,
            closure_error=residual / reference if reference > 0.0 else 0.0,
        )

    # ------------------------------------------------------------------ internals

    def _gear_ok(self, gear: FixedGear, engine_on: bool, v0: float, v1: float) -> str:
        """Why ``gear`` cannot run this step ('' when it can): it needs the engine on and
        running, its tied speed inside the engine's speed range at both ends of the step."""
        if not engine_on or not self._running:
            return "engine_off"
        opv = self._veh.out_per_v
        lo, hi = self._w_e_min, self._w_e_max
        for v in (v0, v1):
            if not lo <= gear.engine_ratio * v * opv <= hi:
                return "tied_speed"
        return ""

    def _gear_mode(self, cmd: Command, v0: float, v1: float, events: list[str]) -> int:
        """The mode the step runs in. A fixed gear is entered only when every clutch it closes
        slips at most the sync tolerance; a refused command (``shift_refused``) holds the
        engaged mode, and a fixed gear that cannot go on opens into its base eCVT mode
        (``fixed_gear_released``)."""
        want = cmd.mode
        cur = self._mode
        gear = self._gears.get(want)
        if gear is not None and want != cur:
            w_out0 = v0 * self._veh.out_per_v
            (a1, b1), (a2, b2) = self._kin[cur]
            slip = max(
                abs(self._w_e - gear.engine_ratio * w_out0),
                abs(a1 * self._w_e + b1 * w_out0 - gear.mg1_ratio * w_out0),
                abs(a2 * self._w_e + b2 * w_out0 - gear.mg2_ratio * w_out0),
            )
            if slip > self._sync_tol:
                events.append("shift_refused")
                want = cur
                gear = self._gears.get(cur)
        if gear is not None:
            why = self._gear_ok(gear, cmd.engine_on, v0, v1)
            if why:
                if want == cmd.mode and want != cur:
                    events.append("shift_refused")
                    want, gear = cur, self._gears.get(cur)
                    why = "" if gear is None else self._gear_ok(gear, cmd.engine_on, v0, v1)
                if gear is not None and why:
                    events.append("fixed_gear_released")
                    want = gear.base_mode
        return want

    def _base(self, mode: int) -> int:
        gear = self._gears.get(mode)
        return mode if gear is None else gear.base_mode

    def _shift_energy(self, mode: int, w_e: float, w_out: float,
                      events: list[str]) -> tuple[float, float]:  # fmt: skip
        """(clutch loss, machine supply) of a shift into ``mode``, both >= 0.

        A fixed gear is its base eCVT mode plus one more closed clutch (FG2: both mode
        clutches, at the synchronous point), so a shift is taken in two parts: a gear being
        left opens that clutch (no slip, no speed change: free), a change of base mode is
        the eCVT shift of ``shift_energy_j`` (its slip tags the event), and a gear being
        entered closes its clutch. That last jump moves the shafts to the gear's speeds
        with the output held by the car's mass: it dissipates at least the kinetic energy
        of the jump, 1/2 sum J_i dw_i^2 over the base mode's lumped shafts, or the whole
        drop in rotating kinetic energy if that is larger; the machines supply the rise
        plus that loss (docs/model.md, "Fixed gears").
        """
        old_b, new_b = self._base(self._mode), self._base(mode)
        loss = supply = 0.0
        slip = 0.0
        if old_b != new_b:
            (a1, b1), _ = self._kin[old_b]
            slip = a1 * w_e + b1 * w_out
            l_e, s_e = shift_energy_j(old_b, new_b, w_e, w_out, self._tp)
            loss, supply = float(l_e), float(s_e)
        events.append("mode_shift" if abs(slip) <= self._sync_tol else "mode_shift_off_sync")
        gear = self._gears.get(mode)
        if gear is not None:
            w_lock = gear.engine_ratio * w_out
            (a1, b1), (a2, b2) = self._kin[new_b]
            inert = self._inert[new_b]
            dw_e = w_lock - w_e
            dw1 = gear.mg1_ratio * w_out - (a1 * w_e + b1 * w_out)
            dw2 = gear.mg2_ratio * w_out - (a2 * w_e + b2 * w_out)
            jump_j = 0.5 * (inert.engine * dw_e**2 + inert.mg1 * dw1**2 + inert.mg2 * dw2**2)
            d_ke = self._ke_rot(mode, w_lock, w_out) - self._ke_rot(new_b, w_e, w_out)
            l_g = max(jump_j, -d_ke, 0.0)
            loss += l_g
            supply += d_ke + l_g
        return loss, max(supply, 0.0)

    def _ke_rot(self, mode: int, w_e: float, w_out: float) -> float:
        (a1, b1), (a2, b2) = self._kin[mode]
        inert = self._inert[mode]
        w1 = a1 * w_e + b1 * w_out
        w2 = a2 * w_e + b2 * w_out
        return 0.5 * (inert.engine * w_e * w_e + inert.mg1 * w1 * w1 + inert.mg2 * w2 * w2)

    def _current_demand(self) -> tuple[int, Demand, float, StepLoad]:
        """(step, demand, end speed aimed at, its vehicle load). On the trace the aim is the
        next sample; a car that fell behind aims at it with at most ``catch_up_accel_mps2`` on
        top of the trace's own acceleration (a driver flooring it, within the DBC's torque
        range)."""
        k = self._k
        cached = self._demand
        if cached is not None and cached[0] == k:  # only ever set for a step still to run
            return cached
        if k >= self._n:
            raise SimulationError(f"cycle {self.cycle.name} finished after {self.n_steps} steps")
        dt = self._dt
        v_next = self._v_ref[k + 1]
        a_ref = (v_next - self._v_ref[k]) / dt
        v_target = min(v_next, self._v + dt * (max(a_ref, 0.0) + self._a_catch))
        load = self._veh.step(self._v, v_target, self._grade[k], dt)
        # step, time_s, out_torque_req_nm, out_speed_radps, veh_speed_mps, accel_mps2
        d = _new_demand(k, self._time[k], load.out_torque_nm, load.out_speed_radps,
                        load.v_mean_mps, load.accel_mps2)
        self._demand = (k, d, v_target, load)
        return self._demand

    def _power_window(self) -> tuple[float, float]:
        """Battery power window of the coming step: the pack limits, narrowed near empty or
        full so that one step cannot carry SOC past 0 or 1."""
        batt = self.components.battery
        soc = self._soc
        voc, r_dis, p_lo, p_hi = batt.state_at(soc)
        self._batt_now = (soc, voc, r_dis)
        if soc < 0.02 or soc > 0.98:
            if soc < 0.02:
                i_max = max(soc, 0.0) * batt.capacity_c / self._dt
                p_hi = min(p_hi, max(voc * i_max - r_dis * i_max * i_max, 0.0))
            if soc > 0.98:
                i_min = (
                    max(1.0 - soc, 0.0) * batt.capacity_c / (self._dt * batt.coulombic_efficiency)
                )
                p_lo = max(p_lo, -(voc * i_min + batt.r_chg_lookup.at(soc) * i_min * i_min))
        return p_lo, p_hi

    def _setup(
        self, v0: float, v1: float, grade: float, w_e0: float, w_e1: float, mode: int,
        engine_on: bool, te_cmd: float, load: StepLoad | None = None,
    ) -> _Pass:  # fmt: skip
        """Speeds, limits and the affine torque maps of one trajectory (``load``: its
        vehicle load, if already known)."""
        dt = self._dt
        opv = self._opv
        if load is None:
            load = self._veh.step(v0, v1, grade, dt)
        w_out = load.out_speed_radps
        dw_out = (v1 - v0) * opv / dt
        a1, b1, a2, b2, c1, d1, c2, d2, kc1, kc2, i1, i2, gear = self._mc[mode]
        if gear is not None:  # the engine turns with the output (a catch-up changes v1)
            w_e0 = gear.engine_ratio * v0 * opv
            w_e1 = gear.engine_ratio * v1 * opv
        w_e = 0.5 * (w_e0 + w_e1)
        dw_e = (w_e1 - w_e0) / dt
        w1 = a1 * w_e + b1 * w_out
        w2 = a2 * w_e + b2 * w_out
        k1 = kc1 * dw_e + i1 * (a1 * dw_e + b1 * dw_out)
        k2 = kc2 * dw_e + i2 * (a2 * dw_e + b2 * dw_out)
        # MotorMap.max_torque_at, inlined
        w_max = self._mg_w_max
        s = abs(w1)
        m1 = 0.0 if s > w_max else self._mg_tmax_at(s)
        s = abs(w2)
        m2 = 0.0 if s > w_max else self._mg_tmax_at(s)
        running = engine_on and w_e >= self._w_e_run and w_e > 0.0
        if running:
            te_wot = self._eng_tmax_at(w_e)
            te_cap = min(max(te_cmd, 0.0), te_wot)
        else:
            te_wot = te_cap = 0.0
        p_lo, p_hi = self._window
        # the machines' share: what the shift draws comes off the pack's window first
        p_shift = self._p_shift
        r = _Pass()
        r.load = load
        r.w_e = w_e
        r.dw_e = dw_e
        r.w_out = w_out
        r.w1 = w1
        r.w2 = w2
        r.running = running
        r.te_cap = te_cap
        r.p_lo = p_lo - p_shift
        r.p_hi = p_hi - p_shift
        r.c1 = c1
        r.d1 = d1
        r.k1 = k1
        r.c2 = c2
        r.d2 = d2
        r.k2 = k2
        r.m1 = r.ma = m1
        r.m2 = r.mb = m2
        r.fg = gear
        r.te_wot = te_wot
        r.pb_te = r.pb_t_out = None
        if gear is not None:
            g, rho1, rho2 = gear.engine_ratio, gear.mg1_ratio, gear.mg2_ratio
            # rho1 T1 + rho2 T2 = T_out - g (T_e - I_e dw_e) + (I1 rho1^2 + I2 rho2^2) dw_out
            inert = self._inert[mode]
            j_mg = inert.mg1 * rho1 * rho1 + inert.mg2 * rho2 * rho2
            kx = g * inert.engine * dw_e + j_mg * dw_out
            mx = rho1 * m1 + rho2 * m2
            r.c1 = r.c2 = -g
            r.d1 = r.d2 = 1.0
            r.k1 = r.k2 = kx
            r.m1 = r.m2 = mx
        return r

    @staticmethod
    def _mg_torques(r: _Pass, te: float, t_out: float) -> tuple[float, float]:
        """(T_mg1, T_mg2) of a trial split. In a fixed gear the machines' share X goes to the
        free machine up to its limit, the rest to the other (docs/model.md); a braked one
        (ratio 0) carries nothing."""
        fg = r.fg
        if fg is None:
            return r.c1 * te + r.d1 * t_out + r.k1, r.c2 * te + r.d2 * t_out + r.k2
        x = r.c1 * te + r.d1 * t_out + r.k1
        if fg.free == 2:
            t2 = min(max(x / fg.mg2_ratio, -r.mb), r.mb)
            rest = x - fg.mg2_ratio * t2
            return (rest / fg.mg1_ratio if fg.mg1_ratio > 0.0 else 0.0), t2
        t1 = min(max(x / fg.mg1_ratio, -r.ma), r.ma)
        rest = x - fg.mg1_ratio * t1
        return t1, (rest / fg.mg2_ratio if fg.mg2_ratio > 0.0 else 0.0)

    def _finish(self, r: _Pass, te: float, t_out: float) -> _Pass:
        r.te = te
        r.t_pt = t_out
        if te is r.pb_te and t_out is r.pb_t_out:  # the very floats _pb last tried: same result
            r.t1, r.t2 = r.pb_t
            r.p1, r.l1, r.inv1 = r.pb1
            r.p2, r.l2, r.inv2 = r.pb2
            return r
        power_at = self._power_at
        r.t1, r.t2 = t1, t2 = self._mg_torques(r, te, t_out)
        r.p1, r.l1, r.inv1 = power_at(r.w1, t1)
        r.p2, r.l2, r.inv2 = power_at(r.w2, t2)
        return r

    def _attempt(
        self, v0: float, v1: float, grade: float, w_e0: float, w_e1: float, mode: int,
        engine_on: bool, te_cmd: float, events: list[str],
    ) -> tuple[_Pass, float]:  # fmt: skip
        """Solve; if infeasible hold the engine speed; if still infeasible run past the limits.

        Returns the pass and the engine end speed it used.
        """
        res = self._solve(v0, v1, grade, w_e0, w_e1, mode, engine_on, te_cmd)
        if res.feasible:
            return res, w_e1
        if w_e1 != w_e0 and mode not in self._gears:
            if "eng_speed_held" not in events:
                events.append("eng_speed_held")
            w_e1 = w_e0
            res = self._solve(v0, v1, grade, w_e0, w_e1, mode, engine_on, te_cmd)
            if res.feasible:
                return res, w_e1
        if "mg_limit_exceeded" not in events:
            events.append("mg_limit_exceeded")
        return self._forced(v0, v1, grade, w_e0, w_e1, mode, engine_on, te_cmd, 0.0, 0.0), w_e1

    def _forced(
        self, v0: float, v1: float, grade: float, w_e0: float, w_e1: float, mode: int,
        engine_on: bool, te_cmd: float, te: float, t_out: float,
    ) -> _Pass:  # fmt: skip
        r = self._setup(v0, v1, grade, w_e0, w_e1, mode, engine_on, te_cmd)
        r.feasible = False
        return self._finish(r, min(max(te, 0.0), r.te_cap), t_out)

    def _pb(self, r: _Pass, te: float, t_out: float) -> float:
        """Battery (DC bus) power of a trial split (kept in ``r`` for :meth:`_finish`)."""
        if r.fg is None:  # _mg_torques' eCVT case, inlined: the search's inner loop
            t1 = r.c1 * te + r.d1 * t_out + r.k1
            t2 = r.c2 * te + r.d2 * t_out + r.k2
            r.pb_t = (t1, t2)
        else:
            r.pb_t = t1, t2 = self._mg_torques(r, te, t_out)
        power_at = self._power_at
        r.pb1 = pw1 = power_at(r.w1, t1)
        r.pb2 = pw2 = power_at(r.w2, t2)
        r.pb_te = te
        r.pb_t_out = t_out
        return pw1[0] + pw2[0]

    def _te_max(self, r: _Pass, t_out: float) -> float | None:
        """Largest engine torque in [0, cap] that, with output torque ``t_out``, keeps both
        MG torques within their limits and the battery power within its window; None if
        there is none. Battery power falls as engine torque rises (the engine takes load
        off the machines), which makes the feasible set an interval."""
        c1, d1, k1, c2, d2, k2 = r.c1, r.d1, r.k1, r.c2, r.d2, r.k2
        m1, m2, p_lo, p_hi = r.m1, r.m2, r.p_lo, r.p_hi
        lo, hi = 0.0, r.te_cap
        b = d1 * t_out + k1  # T1 = c1 Te + b with c1 < 0
        lo = max(lo, (m1 - b) / c1)
        hi = min(hi, (-m1 - b) / c1)
        b = d2 * t_out + k2
        lo = max(lo, (m2 - b) / c2)
        hi = min(hi, (-m2 - b) / c2)
        if lo > hi + 1e-9:
            return None
        lo = min(lo, hi)
        p = self._pb(r, hi, t_out)
        if p_lo - _POWER_TOL_W <= p <= p_hi + _POWER_TOL_W:
            return hi
        if p > p_hi:
            return None  # discharge-limited even at the most engine torque available
        f_lo = self._pb(r, lo, t_out) - p_lo
        if f_lo < -_POWER_TOL_W or f_lo + p_lo > p_hi + _POWER_TOL_W:
            return None
        # over-charging at hi: reduce the engine torque to meet the charge limit (Illinois)
        a, fa, c, fc = lo, f_lo, hi, p - p_lo  # fa >= 0 > fc
        side = 0
        for _ in range(60):
            if c - a < _TORQUE_SEARCH_TOL_NM:
                break
            m = (a * fc - c * fa) / (fc - fa)
            if not (a < m < c):
                m = 0.5 * (a + c)
            fm = self._pb(r, m, t_out) - p_lo
            if fm >= 0.0:
                a, fa = m, fm
                if side == 1:
                    fc *= 0.5
                side = 1
            else:
                c, fc = m, fm
                if side == -1:
                    fa *= 0.5
                side = -1
        return a

    def _solve(
        self, v0: float, v1: float, grade: float, w_e0: float, w_e1: float, mode: int,
        engine_on: bool, te_cmd: float, load: StepLoad | None = None,
    ) -> _Pass:  # fmt: skip
        """Output torque closest to the demand (between it and 0) that some engine torque
        <= its cap can deliver within every limit; the largest such engine torque.
        ``feasible`` is False when not even zero output torque is possible."""
        r = self._setup(v0, v1, grade, w_e0, w_e1, mode, engine_on, te_cmd, load)
        t_req = r.load.out_torque_nm
        te = self._te_max(r, t_req)
        if te is not None:
            r.feasible = True
            return self._finish(r, te, t_req)
        te0 = self._te_max(r, 0.0)
        if te0 is None:
            r.feasible = False
            return self._finish(r, 0.0, 0.0)
        lo_s, hi_s, te = 0.0, 1.0, te0
        scale = abs(t_req)
        while (hi_s - lo_s) * scale > _TORQUE_SEARCH_TOL_NM:
            mid = 0.5 * (lo_s + hi_s)
            tm = self._te_max(r, mid * t_req)
            if tm is None:
                hi_s = mid
            else:
                lo_s, te = mid, tm
        r.feasible = True
        return self._finish(r, te, lo_s * t_req)

    def _deliverable(
        self, v0: float, v1: float, grade: float, w_e0: float, w_e1: float, mode: int,
        engine_on: bool, te_cmd: float,
    ) -> bool:  # fmt: skip
        """Can the powertrain deliver exactly what reaching ``v1`` takes?"""
        r = self._setup(v0, v1, grade, w_e0, w_e1, mode, engine_on, te_cmd)
        return self._te_max(r, r.load.out_torque_nm) is not None

    def _catch_up(
        self, v0: float, v1: float, grade: float, w_e0: float, w_e1: float, mode: int,
        engine_on: bool, te_cmd: float, events: list[str],
    ) -> tuple[_Pass, float, float]:  # fmt: skip
        """Traction shortfall: the highest end speed (between coasting and the trace) the
        powertrain can deliver exactly. Returns (pass, end speed, engine end speed)."""
        dt = self._dt
        v_lo = min(self._veh.end_speed_for_force(v0, 0.0, grade, dt), v1)
        for w_try in (w_e1, w_e0) if w_e1 != w_e0 else (w_e1,):
            args = (grade, w_e0, w_try, mode, engine_on, te_cmd)
            if not self._deliverable(v0, v_lo, *args):
                continue
            lo, hi = v_lo, v1
            while hi - lo > 1e-9 * (1.0 + hi):
                mid = 0.5 * (lo + hi)
                if self._deliverable(v0, mid, *args):
                    lo = mid
                else:
                    hi = mid
            if w_try != w_e1 and "eng_speed_held" not in events:
                events.append("eng_speed_held")
            return self._solve(v0, lo, *args), lo, w_try
        res, w_end = self._attempt(v0, v_lo, grade, w_e0, w_e1, mode, engine_on, te_cmd, events)
        return res, v_lo, w_end

    def _commit(self, k: int, demand: Demand, cmd: Command, r: _Pass, v0: float, v1: float,
                w_e0: float, w_e1: float, mode: int, shift_loss: float,
                events: list[str]) -> StepRecord:  # fmt: skip
        """Book the solved step: events, engine and pack figures, the audit, the record, and
        the state at its end (once a step: small helpers are inlined, same float order)."""
        dt = self._dt
        load = r.load
        te, w_e, running = r.te, r.w_e, r.running
        # the engine's events: cranking, a torque request it clamped or could not give
        if cmd.engine_on and not running:
            events.append("eng_cranking")
        if running:
            if "eng_torque_clamped" not in events and cmd.engine_torque_nm > r.te_wot + 1e-9:
                events.append("eng_torque_clamped")
            if te < r.te_cap - 1e-6:
                events.append("eng_torque_limited")
        # fuel rate g/s, brake power W, BSFC g/kWh (NaN without power) and brake efficiency
        fuel_rate = self._fuel_at(w_e, te) if running else 0.0
        p_eng = te * w_e
        if p_eng > 0.0 and fuel_rate > 0.0:
            eta_e = p_eng / (fuel_rate * 1e-3 * self._lhv)
            bsfc = fuel_rate * 3.6e6 / p_eng
        else:
            bsfc, eta_e = math.nan, 0.0
        fuel_g = fuel_rate * dt
        p_shift = self._p_shift
        p_mg1, p_mg2, i_batt, voc, r_int, v_batt, i_eff, soc1 = self._battery_step(r, events)
        p_batt = p_mg1 + p_mg2
        # friction brakes and trace
        t_fric = load.out_torque_nm - r.t_pt  # <= 0 when braking
        fric_w = -t_fric * r.w_out if t_fric < 0.0 else 0.0
        if fric_w > 1.0:
            events.append("friction_brake")
        shortfall = demand.out_torque_req_nm - load.out_torque_nm
        miss = shortfall > TRACE_MISS_TOLERANCE_NM
        if not miss:
            shortfall = 0.0
        else:
            self._misses += 1
        eta1, eta2 = self._mg_figures(r, mode, w_e1, v1, events)
        self._audit(r, fuel_g, p_eng, p_batt, r_int, i_batt, voc, i_eff, fric_w, shift_loss,
                    p_shift)
        w1, w2, t1, t2 = r.w1, r.w2, r.t1, r.t2
        v_mean = load.v_mean_mps
        row = (  # the record's fields in order, kept as the time-series row too
            k,  # step
            self._time[k],  # time_s
            self._v_ref_mean[k],  # speed_ref_mps
            v_mean,  # speed_mps
            load.accel_mps2,  # accel_mps2
            demand.out_torque_req_nm,  # out_torque_req_nm
            r.t_pt,  # out_torque_nm
            r.w_out,  # out_speed_radps
            running,  # engine_on
            mode,  # mode
            w_e * RADPS_TO_RPM,  # engine_speed_rpm
            te,  # engine_torque_nm
            p_eng,  # engine_power_w
            fuel_rate,  # fuel_rate_gps
            fuel_g,  # fuel_g
            bsfc,  # engine_bsfc_g_per_kwh
            eta_e,  # engine_efficiency
            w1 * RADPS_TO_RPM,  # mg1_speed_rpm
            t1,  # mg1_torque_nm
            p_mg1,  # mg1_elec_w
            eta1,  # mg1_efficiency
            w2 * RADPS_TO_RPM,  # mg2_speed_rpm
            t2,  # mg2_torque_nm
            p_mg2,  # mg2_elec_w
            eta2,  # mg2_efficiency
            p_batt,  # batt_power_w
            i_batt,  # batt_current_a
            v_batt,  # batt_voltage_v
            soc1,  # soc
            fric_w,  # friction_brake_w
            shift_loss,  # shift_loss_j
            miss,  # trace_miss
            shortfall,  # shortfall_nm
            ";".join(events),  # events
        )
        rec = _new_record(*row)  # positional: 4x faster than by keyword (see plant.frozen)
        self.last_row = row
        self._records.append(rec)
        # move the plant's state to the end of step k
        self._k, self._v, self._soc, self._w_e, self._mode = k + 1, v1, soc1, w_e1, mode
        self._running = running
        self._last_v_batt = v_batt
        self._last_i_batt = i_batt
        self._last_te = te
        self._last_fric_wheel_nm = -t_fric * self._kf if t_fric < 0.0 else 0.0
        self._last_miss = miss
        self._demand = None
        due = self._shift_due_j - p_shift * dt
        # below a microjoule it is rounding of due / dt * dt, not a debt
        self._shift_due_j = due if due > 1e-6 else 0.0
        self._p_shift = 0.0
        return rec

    def _mg_figures(self, r: _Pass, mode: int, w_e1: float, v1: float,
                    events: list[str]) -> tuple[float, float]:
        """An MG over its speed limit at the start or the end of the step (an event, not a
        clamp), and both machines' map efficiency at the point."""
        w1, w2, t1, t2 = r.w1, r.w2, r.t1, r.t2
        (a1, b1), (a2, b2) = self._kin[mode]
        w_max = self._mg_w_max
        w_out1 = v1 * self._opv
        w1_end = a1 * w_e1 + b1 * w_out1
        w2_end = a2 * w_e1 + b2 * w_out1
        if abs(w1) > w_max or abs(w1_end) > w_max:
            events.append("mg1_overspeed")
        if abs(w2) > w_max or abs(w2_end) > w_max:
            events.append("mg2_overspeed")
        return _map_efficiency(t1 * w1, r.l1), _map_efficiency(t2 * w2, r.l2)

    def _audit(self, r: _Pass, fuel_g: float, p_eng: float, p_batt: float, r_int: float,
               i_batt: float, voc: float, i_eff: float, fric_w: float, shift_loss: float,
               p_shift: float) -> None:
        """The step into the energy audit's accumulators."""
        dt, load, acc = self._dt, r.load, self._acc
        acc["fuel_g"] += fuel_g
        acc["engine_j"] += p_eng * dt
        acc["mg1_loss_j"] += r.l1 * dt
        acc["mg2_loss_j"] += r.l2 * dt
        acc["inverter_loss_j"] += (r.inv1 + r.inv2) * dt
        acc["batt_terminal_j"] += p_batt * dt
        acc["batt_res_j"] += r_int * i_batt * i_batt * dt
        if i_batt < 0.0:
            acc["batt_coul_j"] += voc * (i_eff - i_batt) * dt
        else:
            acc["batt_dis_gross_j"] += voc * i_batt * dt
        acc["friction_j"] += fric_w * dt
        ds = load.v_mean_mps * dt
        acc["aero_j"] += load.aero_n * ds
        acc["rolling_j"] += load.rolling_n * ds
        acc["grade_j"] += load.grade_n * ds
        acc["shift_loss_j"] += shift_loss
        acc["shift_supply_j"] += p_shift * dt
        acc["distance_m"] += ds

    def _battery_step(self, r: _Pass, events: list[str]) -> tuple[float, ...]:
        """MG1 and MG2 electrical power with the shift's supply, and the pack over the step:
        (p_mg1, p_mg2, current, Voc, R, terminal voltage, the current that moves charge
        (coulombic efficiency applied), SOC at the end)."""
        batt = self.components.battery
        # the shift's supply is booked on MG1, the machine that brings the clutch to speed
        # (on MG2 in a gear that brakes MG1)
        p_shift = self._p_shift
        fg = r.fg
        on_mg2 = fg is not None and fg.mg1_ratio == 0.0
        p_mg1 = r.p1 + (0.0 if on_mg2 else p_shift)
        p_mg2 = r.p2 + (p_shift if on_mg2 else 0.0)
        p_batt = p_mg1 + p_mg2
        soc = self._soc
        soc_w, voc, r_dis = self._batt_now
        if soc_w != soc:  # not looked up by this step's _power_window (never in step())
            voc, r_dis, _, _ = batt.state_at(soc)
        r_int = r_dis if p_batt >= 0.0 else batt.r_chg_lookup.at(soc)
        i_batt = batt.current_from(p_batt, voc, r_int)
        v_batt = voc - r_int * i_batt
        if abs(p_batt - p_shift - r.p_hi) < 1.0 and p_batt > 0.0:
            events.append("batt_discharge_limit")
        elif abs(p_batt - p_shift - r.p_lo) < 1.0 and p_batt < 0.0:
            events.append("batt_charge_limit")
        i_eff = i_batt if i_batt >= 0.0 else i_batt * batt.coulombic_efficiency
        soc1 = soc - i_eff * self._dt / batt.capacity_c
        if soc1 < 0.0 or soc1 > 1.0:
            # only reachable in a step that ran past the limits (mg_limit_exceeded): SOC stays
            # physical and the charge that was not there is booked in the audit
            edge = 0.0 if soc1 < 0.0 else 1.0
            self._acc["batt_limit_j"] += voc * (edge - soc1) * batt.capacity_c
            events.append("batt_empty" if edge == 0.0 else "batt_full")
            soc1 = edge
        return p_mg1, p_mg2, i_batt, voc, r_int, v_batt, i_eff, soc1


def _map_efficiency(pm: float, loss: float) -> float:
    """A machine's map efficiency at mechanical power ``pm`` with ``loss``; NaN without
    mechanical power."""
    if pm == 0.0:
        return math.nan
    pm = abs(pm)
    return pm / (pm + loss)


def _checked(c: Command, fixed_gears: bool) -> Command:
    s, t = c.engine_speed_rpm, c.engine_torque_nm
    if (c.mode in (1, 2) and type(s) is float and type(t) is float
            and math.isfinite(s) and math.isfinite(t)):
        return c  # the usual command, without the general checks below
    if fixed_gears:
        if c.mode not in (1, 2, *FIXED_GEAR_MODES):
            raise CommandError(f"command mode {c.mode!r}: must be 1-2 (eCVT) or 3-6 (FG1-FG4)")
    elif c.mode not in (1, 2):
        raise CommandError(
            f"command mode {c.mode!r}: must be 1 or 2 (fixed gears 3-6 need "
            "[transmission] fixed_gears = true)"
        )
    for name in ("engine_speed_rpm", "engine_torque_nm"):
        v = getattr(c, name)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise CommandError(f"command {name} {v!r}: must be a finite number")
    return c
