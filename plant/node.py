"""The plant's CAN face: the DBC frames of one step out, the controller's command in.

The plant sends, per step and in this order, PLANT_BATTERY, PLANT_POWERTRAIN,
PLANT_MG and last PLANT_DEMAND (the controller acts on the demand). All four
carry the same E2E counter (``step % 16``) so the receiver can tell they belong
to one step; PLANT_DEMAND also carries the full step index, which the command
echoes.
"""

from __future__ import annotations

from dataclasses import dataclass

import can

from dbc.codec import Codec, Decoded, DecodeError
from dbc.tracker import RxMonitor

from .frozen import builder
from .model import Command, Demand, Measured
from .transmission import can_modes

STATE_MESSAGES = ("PLANT_BATTERY", "PLANT_POWERTRAIN", "PLANT_MG", "PLANT_DEMAND")
COMMAND_MESSAGE = "CTRL_COMMAND"
DIAG_MESSAGE = "CTRL_DIAG"
STEP_MODULO = 1 << 16


@dataclass(frozen=True, slots=True)
class ReceivedCommand:
    """A decoded CTRL_COMMAND: the step it answers and the plant command."""

    step: int
    command: Command


# each step's answer: the fields positionally, in declaration order (plant.frozen)
_new_received = builder(ReceivedCommand)
_new_command = builder(Command)


class PlantNode:
    """Encodes plant state as DBC frames and decodes controller commands (no I/O here)."""

    def __init__(self, codec: Codec) -> None:
        self._codec = codec
        # each frame's signals in a fixed order, encoded without building a mapping per step
        # (the same bytes and range errors as ``codec.encode``)
        enc = codec.values_encoder
        self._battery = enc("PLANT_BATTERY", ("Soc", "BattVoltage", "BattCurrent"))
        self._powertrain = enc("PLANT_POWERTRAIN", (
            "EngineOn", "ModeActual", "TraceMiss", "EngSpeed", "VehSpeed", "EngTorque"))
        self._mg = enc("PLANT_MG", ("GearActual", "Mg1Speed", "Mg2Speed", "FrictionBrakeTorque"))
        self._demand = enc("PLANT_DEMAND", ("Step", "OutTorqueReq", "OutSpeed"))

    def state_frames(self, demand: Demand, measured: Measured) -> list[can.Message]:
        counter = demand.step % 16
        mode_actual, gear_actual = can_modes(int(measured.mode))
        m = measured
        return [
            self._battery(m.soc, m.batt_voltage_v, m.batt_current_a, counter=counter),
            self._powertrain(int(m.engine_on), mode_actual, int(m.trace_miss), m.eng_speed_rpm,
                             m.veh_speed_mps, m.eng_torque_nm, counter=counter),
            self._mg(gear_actual, m.mg1_speed_rpm, m.mg2_speed_rpm, m.friction_brake_torque_nm,
                     counter=counter),
            self._demand(demand.step % STEP_MODULO, demand.out_torque_req_nm,
                         demand.out_speed_radps, counter=counter),
        ]

    @staticmethod
    def command_from(decoded: Decoded) -> ReceivedCommand:
        s = decoded.signals
        return _new_received(
            int(s["CmdStep"]),  # step
            _new_command(  # command
                bool(int(s["EngineOnReq"])),  # engine_on
                int(s["ModeReq"]),  # mode
                float(s["EngSpeedReq"]),  # engine_speed_rpm
                float(s["EngTorqueReq"]),  # engine_torque_nm
            ),
        )


def answered_step(decoded: Decoded) -> int:
    """The (16-bit) step a CTRL_COMMAND or CTRL_DIAG answers."""
    key = "CmdStep" if decoded.name == COMMAND_MESSAGE else "DiagStep"
    return int(decoded.signals[key])


#: The plant holds the last valid command for this many consecutive steps without one,
#: then applies ``Plant.safe_command()`` (docs/reliability.md).
COMMAND_HOLD_STEPS = 3


class CommandReceiver:
    """The plant's receive side: E2E/freshness checks on CTRL_COMMAND / CTRL_DIAG.

    Every frame goes through an :class:`~dbc.tracker.RxMonitor` (bad CRC, wrong DLC,
    repeated / wrong-sequence counters, out-of-range values are dropped and counted);
    an accepted command is used only when it answers the step the plant is waiting for
    (``CmdStep``), anything else is counted in ``wrong_step``. Never raises on bad frames.
    Time is passed in: the runner uses simulated step time, so the tracker's timeout of
    ``(COMMAND_HOLD_STEPS + 0.5)`` control periods coincides with the safe reaction.
    """

    def __init__(self, codec: Codec, control_period_s: float = 0.1) -> None:
        t = (COMMAND_HOLD_STEPS + 0.5) * control_period_s
        self.rx = RxMonitor(codec, [COMMAND_MESSAGE, DIAG_MESSAGE],
                            timeout_s={COMMAND_MESSAGE: t, DIAG_MESSAGE: t})
        self.wrong_step: dict[str, int] = {COMMAND_MESSAGE: 0, DIAG_MESSAGE: 0}

    def feed(
        self, msg: can.Message, now_s: float, want_step: int, *, previous_diag: bool = False,
        checked: Decoded | DecodeError | None = None,
    ) -> Decoded | None:
        """An accepted CTRL_COMMAND or CTRL_DIAG for ``want_step``, else None (counted).

        ``previous_diag``: also accept the CTRL_DIAG of ``want_step - 1`` (it carries only
        timing and status, and in lock-step it may trail its command into the next step);
        tell it apart with :func:`answered_step`. ``checked``: what ``codec.decode(msg)``
        gave, when the caller has it already (see :meth:`RxMonitor.feed_checked`).
        """
        dec = (self.rx.feed(msg, now_s) if checked is None
               else self.rx.feed_checked(msg, now_s, checked))
        if dec is None:
            return None
        got = answered_step(dec)
        if got == want_step % STEP_MODULO:
            return dec
        if previous_diag and dec.name == DIAG_MESSAGE and got == (want_step - 1) % STEP_MODULO:
            return dec
        self.wrong_step[dec.name] += 1
        return None

    def counters(self) -> dict[str, dict[str, int]]:
        out = self.rx.counters()
        for name, n in self.wrong_step.items():
            out[name]["wrong_step"] = n
        return out
