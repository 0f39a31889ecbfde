"""Decode CAN into controller state (opendbc ``carstate`` style).

Collects the latest valid plant frames and, when a step's PLANT_DEMAND arrives,
assembles the strategy's :class:`~controller.strategy.Inputs`. A frame of the
step that did not arrive (dropped, bad CRC) is replaced by the last valid one
while that is still fresh; ``stale`` says so.
"""

from __future__ import annotations

from dataclasses import dataclass

from dbc.codec import Decoded

from .strategy import Inputs

STATE_MESSAGES = ("PLANT_BATTERY", "PLANT_POWERTRAIN", "PLANT_MG", "PLANT_DEMAND")


@dataclass(frozen=True)
class StepState:
    """What the controller knows at one step: the inputs and how trustworthy they are."""

    inputs: Inputs
    counter: int
    stale: tuple[str, ...]


class CarState:
    def __init__(self) -> None:
        self._latest: dict[str, Decoded] = {}

    def update(self, decoded: Decoded) -> StepState | None:
        """Record a valid plant frame; return the step's state when it is a PLANT_DEMAND."""
        self._latest[decoded.name] = decoded
        if decoded.name != "PLANT_DEMAND":
            return None
        missing = [n for n in STATE_MESSAGES if n not in self._latest]
        if missing:
            return None
        stale = tuple(n for n in STATE_MESSAGES[:-1] if self._latest[n].counter != decoded.counter)
        bat = self._latest["PLANT_BATTERY"].signals
        ptr = self._latest["PLANT_POWERTRAIN"].signals
        dem = decoded.signals
        inputs = Inputs(
            step=int(dem["Step"]),
            out_torque_req_nm=float(dem["OutTorqueReq"]),
            out_speed_radps=float(dem["OutSpeed"]),
            veh_speed_mps=float(ptr["VehSpeed"]),
            soc=float(bat["Soc"]),
            batt_voltage_v=float(bat["BattVoltage"]),
            batt_current_a=float(bat["BattCurrent"]),
            engine_on=bool(int(ptr["EngineOn"])),
            mode=int(ptr["ModeActual"]),
            eng_speed_rpm=float(ptr["EngSpeed"]),
        )
        return StepState(inputs=inputs, counter=decoded.counter, stale=stale)
