"""``python -m controller --core c``: the controller process answers on the C core."""

from __future__ import annotations

import threading

import can
import pytest

from controller import ccore
from controller.__main__ import main
from controller.calibration import Calibration
from dbc import dbc_hash
from dbc.codec import Codec


def test_controller_process_runs_on_the_c_core(c_core: ccore.CCore,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(ccore.LIB_ENV, str(c_core.path))
    codec = Codec()
    got: dict[str, object] = {}
    channel = "fw14-core-c"
    bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)

    def bench() -> None:
        def wait_for(name: str) -> can.Message | None:
            for _ in range(200):
                m = bus.recv(timeout=0.05)
                if m is not None and codec.name_of(m.arbitration_id) == name:
                    return m
            return None

        got["hello"] = wait_for("CTRL_HELLO")
        c = 3
        for name, sig in (
            ("PLANT_BATTERY", {"Soc": 0.5, "BattVoltage": 300.0, "BattCurrent": 0.0}),
            ("PLANT_POWERTRAIN", {"EngineOn": 1, "ModeActual": 1, "TraceMiss": 0,
                                  "EngSpeed": 2000.0, "VehSpeed": 12.0, "EngTorque": 80.0}),
            ("PLANT_MG", {
            "GearActual": 0, "Mg1Speed": 1000.0, "Mg2Speed": 3000.0, "FrictionBrakeTorque": 0.0}),
            ("PLANT_DEMAND", {"Step": 3, "OutTorqueReq": 150.0, "OutSpeed": 102.0}),
        ):
            bus.send(codec.encode(name, sig, counter=c))
        got["command"] = wait_for("CTRL_COMMAND")
        bus.send(codec.encode("BENCH_CONTROL", {"BenchCommand": 2, "BenchDbcHash": dbc_hash(),
                                                "BenchProtocolVersion": 2,
                                                "BenchSessionNonce": 0}))

    t = threading.Thread(target=bench, daemon=True)
    t.start()
    try:
        code = main(["--strategy", "ecms", "--core", "c", "--bus", f"virtual:{channel}",
                     "--idle-exit-s", "10"])
    finally:
        t.join(timeout=15)
        bus.shutdown()
    assert code == 0
    assert isinstance(got["hello"], can.Message) and isinstance(got["command"], can.Message)
    hello = codec.decode(got["hello"]).signals
    assert hello["HelloCalibrationHash"] == Calibration.load_default().hash & 0xFFFF
    assert hello["HelloXcp"] == 0  # started without --xcp
    cmd = codec.decode(got["command"]).signals
    assert cmd["CmdStep"] == 3 and cmd["EngineOnReq"] == 1 and cmd["EngSpeedReq"] > 0
