"""Build the controller's CAN messages from a decision (opendbc ``carcontroller`` style)."""

from __future__ import annotations

import can

from dbc.codec import Codec

from .strategy import Decision

STRATEGY_IDS = {"rb": 1, "ecms": 2, "safe": 3, "aecms": 4, "ecms-free": 6}
#: CTRL_HELLO.HelloStrategyId of a hello that refuses the session (wrong DBC, unknown version)
REFUSED_ID = 0
#: the DBC's id for a strategy the bench does not have (a third-party ECU's own)
OTHER_ID = 5
STEP_MODULO = 1 << 16

FAULT_PLANT_STALE = 0x01
FAULT_CRC_ERRORS = 0x02
FAULT_COUNTER_ERRORS = 0x04
FAULT_FALLBACK = 0x08


class CarController:
    def __init__(self, codec: Codec) -> None:
        self._codec = codec
        # every step's two frames: encoders that take the values, not a mapping of them
        self._command = codec.values_encoder(
            "CTRL_COMMAND", ("EngineOnReq", "ModeReq", "CmdStep", "EngSpeedReq", "EngTorqueReq"))
        self._diag = codec.values_encoder(
            "CTRL_DIAG", ("StrategyId", "DiagStep", "ExecTime", "OverrunCount", "FaultFlags"))

    def command(self, step: int, decision: Decision) -> can.Message:
        on = decision.engine_on
        return self._command(
            int(on),
            int(decision.mode),
            step % STEP_MODULO,
            decision.engine_speed_rpm if on else 0.0,
            decision.engine_torque_nm if on else 0.0,
        )

    def diag(
        self, step: int, strategy: str, exec_us: int, overruns: int, fault_flags: int
    ) -> can.Message:
        # the clamps as comparisons: what min/max give for these ints, without the calls
        us = int(exec_us)
        return self._diag(
            STRATEGY_IDS.get(strategy, 0),
            step % STEP_MODULO,
            0 if us < 0 else (65535 if us > 65535 else us),
            overruns if overruns < 255 else 255,
            fault_flags & 0xFF,
        )

    def hello(
        self, strategy: str, dbc_hash: int, calibration_hash: int, nonce: int = 0,
        *, refused: bool = False, xcp: bool = False,
    ) -> can.Message:
        """The hello: ``nonce`` 0 at start-up, else the start's; ``refused`` says no session;
        ``xcp`` announces the XCP slave (the tester's XCP cases key on it)."""
        return self._codec.encode(
            "CTRL_HELLO",
            {
                "HelloStrategyId": REFUSED_ID if refused else STRATEGY_IDS.get(strategy, 0),
                "HelloXcp": int(xcp),
                "HelloDbcHash": dbc_hash & 0xFFFFFF,
                "HelloSessionNonce": nonce & 0xFF,
                "HelloCalibrationHash": calibration_hash & 0xFFFF,
            },
        )
