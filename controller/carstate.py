"""Decode CAN into controller state (opendbc ``carstate`` style).

Collects the latest valid plant frames and, when a step's PLANT_DEMAND arrives,
assembles the strategy's :class:`~controller.strategy.Inputs`. A frame of the
step that did not arrive (dropped, bad CRC) is replaced by the last valid one;
``stale`` names those messages and ``age_steps`` says how many steps old each
message's data is (0 = this step's frame), so the node can bound the hold.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from dbc.codec import Decoded

from .strategy import Inputs

STATE_MESSAGES = ("PLANT_BATTERY", "PLANT_POWERTRAIN", "PLANT_MG", "PLANT_DEMAND")
STEP_MODULO = 1 << 16
#: the messages whose last valid data may be held for a step (the demand's never is)
HELD_MESSAGES = STATE_MESSAGES[:-1]


@dataclass(frozen=True)
class StepState:
    """What the controller knows at one step: the inputs and how trustworthy they are."""

    inputs: Inputs
    counter: int
    stale: tuple[str, ...]
    age_steps: dict[str, int] = field(default_factory=dict)

    @property
    def max_age_steps(self) -> int:
        return max(self.age_steps.values(), default=0)


class CarState:
    def __init__(self) -> None:
        self._latest: dict[str, Decoded] = {}  #: data the inputs are built from
        self._new: dict[str, Decoded] = {}  #: state frames accepted since the last PLANT_DEMAND
        self._data_step: dict[str, int] = {}  #: step whose frame each message's data is
        self._last_step: int | None = None  #: unwrapped step of the last demand
        self.old_demands = 0  #: PLANT_DEMAND frames for a step at or before the last one

    @property
    def last_step(self) -> int | None:
        """Unwrapped step of the last PLANT_DEMAND used (None before the first)."""
        return self._last_step

    def update(self, decoded: Decoded) -> StepState | None:
        """Record a valid plant frame; return the step's state when it is a PLANT_DEMAND."""
        if decoded.name != "PLANT_DEMAND":
            self._new[decoded.name] = decoded
            return None
        dem = decoded.signals
        raw_step = int(dem["Step"])
        # unwrap the 16-bit step so ages stay right across the wrap
        if self._last_step is None:
            step = raw_step
        else:
            ahead = (raw_step - self._last_step) % STEP_MODULO
            if ahead == 0 or ahead > STEP_MODULO // 2:
                self.old_demands += 1  # a step already answered (duplicate / replay): ignore
                return None
            step = self._last_step + ahead
        self._last_step = step
        # only this step's frames (same E2E counter) refresh the data; an old frame that
        # passed the E2E window (e.g. a replay) is never used
        new, latest, data_step = self._new, self._latest, self._data_step
        for n in HELD_MESSAGES:
            fresh = new.get(n)
            if fresh is not None and fresh.counter == decoded.counter:
                latest[n] = fresh
                data_step[n] = step
        new.clear()
        if len(latest) < len(HELD_MESSAGES):  # one has never arrived
            return None
        age = {n: step - data_step.get(n, step - STEP_MODULO) for n in HELD_MESSAGES}
        # ages are never negative: all 0 (the common case) is no stale message
        stale = tuple(n for n in HELD_MESSAGES if age[n] > 0) if any(age.values()) else ()
        inputs = _inputs(raw_step, dem, latest["PLANT_BATTERY"].signals,
                         latest["PLANT_POWERTRAIN"].signals, latest["PLANT_MG"].signals)
        return StepState(inputs=inputs, counter=decoded.counter, stale=stale, age_steps=age)

    def next_step(self, raw_step: int) -> int | None:
        """The unwrapped step of a demand for ``raw_step`` when :meth:`update` would answer
        it (a step after the last one), else None; changes nothing."""
        last = self._last_step
        if last is None:
            return None  # the first demand: update's own business
        ahead = (raw_step - last) % STEP_MODULO
        return None if ahead == 0 or ahead > STEP_MODULO // 2 else last + ahead

    def update_in_step(self, bat: Decoded, ptr: Decoded, mg: Decoded, demand: Decoded,
                       raw_step: int, step: int) -> Inputs:
        """:meth:`update` of this step's PLANT_BATTERY, PLANT_POWERTRAIN and PLANT_MG frames
        (all with the demand's counter) and then of ``demand`` (its Step ``raw_step``, which
        :meth:`next_step` unwrapped to ``step``): every message's data is this step's, none
        stale, so the step's state is its inputs alone."""
        self._last_step = step
        latest, data_step = self._latest, self._data_step
        latest["PLANT_BATTERY"] = bat
        latest["PLANT_POWERTRAIN"] = ptr
        latest["PLANT_MG"] = mg
        data_step["PLANT_BATTERY"] = data_step["PLANT_POWERTRAIN"] = data_step["PLANT_MG"] = step
        self._new.clear()
        return _inputs(raw_step, demand.signals, bat.signals, ptr.signals, mg.signals)


def _inputs(raw_step: int, dem: dict[str, float | int], bat: dict[str, float | int],
            ptr: dict[str, float | int], mg: dict[str, float | int]) -> Inputs:
    """The strategy's inputs from a demand's and the held messages' signals (positionally:
    Inputs' one-store __init__, :mod:`controller.frozen`)."""
    return Inputs(
        raw_step,  # step
        float(dem["OutTorqueReq"]),  # out_torque_req_nm
        float(dem["OutSpeed"]),  # out_speed_radps
        float(ptr["VehSpeed"]),  # veh_speed_mps
        float(bat["Soc"]),  # soc
        float(bat["BattVoltage"]),  # batt_voltage_v
        float(bat["BattCurrent"]),  # batt_current_a
        bool(int(ptr["EngineOn"])),  # engine_on
        _mode(int(ptr["ModeActual"]), mg),  # mode
        float(ptr["EngSpeed"]),  # eng_speed_rpm
    )


def _mode(mode_actual: int, mg: dict[str, float | int]) -> int:
    """The engaged mode: a fixed gear (PLANT_MG GearActual 1-4) is mode 3-6, else ModeActual."""
    gear = int(mg.get("GearActual", 0))
    return 2 + gear if gear else mode_actual
