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

from dbc.codec import Codec, Decoded

from .model import Command, Demand, Measured

STATE_MESSAGES = ("PLANT_BATTERY", "PLANT_POWERTRAIN", "PLANT_MG", "PLANT_DEMAND")
COMMAND_MESSAGE = "CTRL_COMMAND"
DIAG_MESSAGE = "CTRL_DIAG"
STEP_MODULO = 1 << 16


@dataclass(frozen=True)
class ReceivedCommand:
    """A decoded CTRL_COMMAND: the step it answers and the plant command."""

    step: int
    command: Command


class PlantNode:
    """Encodes plant state as DBC frames and decodes controller commands (no I/O here)."""

    def __init__(self, codec: Codec) -> None:
        self._codec = codec

    def state_frames(self, demand: Demand, measured: Measured) -> list[can.Message]:
        counter = demand.step % 16
        enc = self._codec.encode
        return [
            enc(
                "PLANT_BATTERY",
                {
                    "Soc": measured.soc,
                    "BattVoltage": measured.batt_voltage_v,
                    "BattCurrent": measured.batt_current_a,
                },
                counter=counter,
            ),
            enc(
                "PLANT_POWERTRAIN",
                {
                    "EngineOn": int(measured.engine_on),
                    "ModeActual": int(measured.mode),
                    "TraceMiss": int(measured.trace_miss),
                    "EngSpeed": measured.eng_speed_rpm,
                    "VehSpeed": measured.veh_speed_mps,
                    "EngTorque": measured.eng_torque_nm,
                },
                counter=counter,
            ),
            enc(
                "PLANT_MG",
                {
                    "Mg1Speed": measured.mg1_speed_rpm,
                    "Mg2Speed": measured.mg2_speed_rpm,
                    "FrictionBrakeTorque": measured.friction_brake_torque_nm,
                },
                counter=counter,
            ),
            enc(
                "PLANT_DEMAND",
                {
                    "Step": demand.step % STEP_MODULO,
                    "OutTorqueReq": demand.out_torque_req_nm,
                    "OutSpeed": demand.out_speed_radps,
                },
                counter=counter,
            ),
        ]

    @staticmethod
    def command_from(decoded: Decoded) -> ReceivedCommand:
        s = decoded.signals
        return ReceivedCommand(
            step=int(s["CmdStep"]),
            command=Command(
                engine_on=bool(int(s["EngineOnReq"])),
                mode=int(s["ModeReq"]),
                engine_speed_rpm=float(s["EngSpeedReq"]),
                engine_torque_nm=float(s["EngTorqueReq"]),
            ),
        )
