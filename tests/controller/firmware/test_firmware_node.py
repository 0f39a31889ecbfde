"""The firmware's node (ahs2_node.c, generated codec) sends the Python node's frames, byte for byte.

Both nodes get the same frames at the same (simulated) times; neither measures time, so
CTRL_DIAG's ExecTime is 0 on both sides and every answer frame must be identical: command,
diagnostics, E2E counter and CRC. The plant loop covers a whole cycle; the fault sequence
covers dropped, corrupted, repeated and late frames (hold, then safe strategy, recovery).
"""

from __future__ import annotations

import can
import numpy as np
import pytest
from firmware_build import CNode

from controller import ccore
from controller.calibration import Calibration
from controller.node import ControllerNode
from dbc import dbc_hash
from dbc.codec import Codec
from plant.config import PlantConfig
from plant.cycles import load_cycle
from plant.model import Plant
from plant.node import PlantNode


def py_node(strategy: str, step_clock_s: float | None = None) -> ControllerNode:
    return ControllerNode(Calibration.load_default(), strategy, Codec(), dbc_hash=dbc_hash(),
                          clock_ns=lambda: 0, step_clock_s=step_clock_s)


def frames_of(msgs: list[can.Message]) -> list[tuple[int, bytes]]:
    return [(m.arbitration_id, bytes(m.data)) for m in msgs]


@pytest.mark.parametrize("strategy", ["rb", "ecms", "aecms", "ecms-free"])
def test_hello_equals(c_core: ccore.CCore, strategy: str) -> None:
    c = CNode(c_core, strategy, dbc_hash())
    assert c.hello() == frames_of([py_node(strategy).hello()])[0]


@pytest.mark.slow
@pytest.mark.parametrize(("cycle", "strategy", "duration_s"),
                         [("ftp75", "rb", 600.0), ("hwfet", "ecms", 400.0),
                          ("ftp75", "aecms", 400.0), ("us06", "ecms-free", 400.0)])
def test_node_frames_equal_over_a_cycle(c_core: ccore.CCore, cycle: str, strategy: str,
                                        duration_s: float | None) -> None:
    cal = Calibration.load_default()
    cyc = load_cycle(cycle, dt_s=cal.control_period_s)
    plant = Plant(PlantConfig.default(), cyc.truncated(duration_s) if duration_s else cyc)
    codec = Codec()
    pnode = PlantNode(codec)
    py, c = py_node(strategy), CNode(c_core, strategy, dbc_hash())
    k = 0
    while not plant.done:
        py_out: list[tuple[int, bytes]] = []
        c_out: list[tuple[int, bytes]] = []
        for f in pnode.state_frames(plant.demand(), plant.measured()):
            py_out += frames_of(py.on_message(f, k * 0.1))
            c_out += c.on_frame(f.arbitration_id, bytes(f.data), k * 0.1)
        assert c_out == py_out, f"step {k}"
        cmd = can.Message(arbitration_id=py_out[0][0], data=py_out[0][1], is_extended_id=False)
        plant.step(PlantNode.command_from(codec.decode(cmd)).command)
        k += 1
    assert k > 3000


@pytest.mark.parametrize("step_clock_s", [None, 0.1], ids=["wall-clock", "step-clock"])
def test_node_frames_equal_under_faults(c_core: ccore.CCore, step_clock_s: float | None) -> None:
    """Freshness on the wall clock, or (lock-step) on step time, where only lost steps age."""
    codec = Codec()
    py = py_node("rb", step_clock_s)
    c = CNode(c_core, "rb", dbc_hash(), step_clock_s=step_clock_s)
    rng = np.random.default_rng(7)
    t = 0.0
    answers = 0
    silent_until = -1
    for k in range(600):
        t += 0.1 if rng.random() > 0.03 else 0.5  # now and then a wall-clock pause
        if rng.random() < 0.01:
            silent_until = k + 5                   # the plant's frames of 5 steps are lost
        if k < silent_until:
            continue
        cnt = k % 16
        msgs = [
            codec.encode("PLANT_BATTERY", {"Soc": float(rng.uniform(0.38, 0.62)),
                                           "BattVoltage": 300.0, "BattCurrent": 1.0}, counter=cnt),
            codec.encode("PLANT_POWERTRAIN", {
                "EngineOn": int(rng.random() < 0.5), "ModeActual": int(rng.integers(1, 3)),
                "TraceMiss": 0, "EngSpeed": float(rng.uniform(0, 3000)),
                "VehSpeed": float(rng.uniform(0, 30)), "EngTorque": 50.0}, counter=cnt),
            codec.encode("PLANT_MG", {"GearActual": 0, "Mg1Speed": 0.0, "Mg2Speed": 0.0,
                                      "FrictionBrakeTorque": 0.0}, counter=cnt),
            codec.encode("PLANT_DEMAND", {"Step": k, "OutTorqueReq": float(rng.uniform(-100, 400)),
                                          "OutSpeed": float(rng.uniform(0, 300))}, counter=cnt),
        ]
        sent = []
        for m in msgs:
            r = rng.random()
            if r < 0.05:
                continue                                   # dropped
            data = bytearray(m.data)
            if r < 0.09:
                data[3] ^= 0x10                            # corrupted: CRC fails
            sent.append((m.arbitration_id, bytes(data)))
            if r > 0.97:
                sent.append((m.arbitration_id, bytes(data)))  # repeated
        if rng.random() < 0.02:
            sent.append((0x100, bytes(7)))                 # wrong DLC
        for fid, data in sent:
            msg = can.Message(arbitration_id=fid, data=data, is_extended_id=False,
                              dlc=len(data))
            want = frames_of(py.on_message(msg, t))
            got = c.on_frame(fid, data, t, dlc=len(data))
            assert got == want, f"step {k}, frame {fid:#x}"
            answers += len(want)
    assert py.stats.fallback_steps > 0 and py.stats.stale_steps > 0 and answers > 600


def bench(codec: Codec, command: int, bench_hash: int, counter: int, nonce: int = 0x11,
          version: int = 2) -> can.Message:
    return codec.encode("BENCH_CONTROL", {"BenchCommand": command, "BenchDbcHash": bench_hash,
                                          "BenchProtocolVersion": version,
                                          "BenchSessionNonce": nonce}, counter=counter)


def test_node_sessions_equal(c_core: ccore.CCore) -> None:
    """Starts (each its nonce), refused starts (other DBC, unknown protocol version),
    shutdowns: the same answers, then fresh sessions."""
    codec = Codec()
    py, c = py_node("ecms", 0.1), CNode(c_core, "ecms", dbc_hash(), step_clock_s=0.1)
    cal = Calibration.load_default()
    plant = Plant(PlantConfig.default(), load_cycle("ftp75", dt_s=cal.control_period_s))
    pnode = PlantNode(codec)
    # (step, bench command, DBC hash, nonce, protocol version) before that step's plant frames
    h = dbc_hash()
    script = {0: (1, h, 0x01, 2), 40: (2, h, 0x01, 2), 45: (1, h ^ 1, 0xFF, 2),
              50: (1, h, 0x80, 2), 90: (1, h, 0x7E, 2), 100: (1, h, 0x33, 7),
              105: (1, h, 0x34, 2), 120: (2, h, 0x34, 2)}
    answered = []
    for k in range(140):
        msgs = []
        if k in script:
            cmd_, hash_, nonce, version = script[k]
            msgs.append(bench(codec, cmd_, hash_, k % 16, nonce, version))
        msgs += pnode.state_frames(plant.demand(), plant.measured())
        step_out: list[tuple[int, bytes]] = []
        for m in msgs:
            want = frames_of(py.on_message(m, k * 0.1))
            got = c.on_frame(m.arbitration_id, bytes(m.data), k * 0.1)
            assert got == want, f"step {k}, frame {m.arbitration_id:#x}"
            step_out += want
        cmd = [f for f in step_out if f[0] == codec.frame_id("CTRL_COMMAND")]
        answered.append(bool(cmd))
        if cmd:
            msg = can.Message(arbitration_id=cmd[0][0], data=cmd[0][1], is_extended_id=False)
            plant.step(PlantNode.command_from(codec.decode(msg)).command)
        else:
            plant.step(plant.safe_command())
    # answered in sessions only: not after a shutdown, not while a start is refused
    assert answered[:40] == [True] * 40 and not any(answered[40:50]) and all(answered[50:100])
    assert not any(answered[100:105]) and all(answered[105:120])
    assert not any(answered[120:]) and py.stats.refused_starts == 2
