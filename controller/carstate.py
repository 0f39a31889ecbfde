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
        bat = latest["PLANT_BATTERY"].signals
        ptr = latest["PLANT_POWERTRAIN"].signals
        inputs = Inputs(
            step=raw_step,
            out_torque_req_nm=float(dem["OutTorqueReq"]),
            out_speed_radps=float(dem["OutSpeed"]),
            veh_speed_mps=float(ptr["VehSpeed"]),
            soc=float(bat["Soc"]),
            batt_voltage_v=float(bat["BattVoltage"]),
            batt_current_a=float(bat["BattCurrent"]),
            engine_on=bool(int(ptr["EngineOn"])),
            mode=_mode(int(ptr["ModeActual"]), latest["PLANT_MG"].signals),
            eng_speed_rpm=float(ptr["EngSpeed"]),
        )
        return StepState(inputs=inputs, counter=decoded.counter, stale=stale, age_steps=age)


def _mode(mode_actual: int, mg: dict[str, float | int]) -> int:
    """The engaged mode: a fixed gear (PLANT_MG GearActual 1-4) is mode 3-6, else ModeActual."""
    gear = int(mg.get("GearActual", 0))
    return 2 + gear if gear else mode_actual
