"""ControllerNode reactions: bounded hold of stale plant data, safe fallback, recovery."""

from __future__ import annotations

import can
import pytest

from controller.calibration import Calibration
from controller.carcontroller import FAULT_CRC_ERRORS, FAULT_FALLBACK, FAULT_PLANT_STALE
from controller.node import HOLD_STEPS, ControllerNode
from dbc import dbc_hash
from dbc.codec import Codec


@pytest.fixture(scope="module")
def cal() -> Calibration:
    return Calibration.load_default()


def frames(codec: Codec, k: int, *, torque: float = 400.0, speed: float = 60.0) -> dict:
    c = k % 16
    return {
        "PLANT_BATTERY": codec.encode("PLANT_BATTERY", {"Soc": 0.5, "BattVoltage": 300.0,
                                                        "BattCurrent": 0.0}, counter=c),
        "PLANT_POWERTRAIN": codec.encode("PLANT_POWERTRAIN", {
            "EngineOn": 1, "ModeActual": 1, "TraceMiss": 0, "EngSpeed": 2000.0,
            "VehSpeed": 12.0, "EngTorque": 80.0}, counter=c),
        "PLANT_MG": codec.encode("PLANT_MG", {
            "GearActual": 0, "Mg1Speed": 1000.0, "Mg2Speed": 3000.0,
                                              "FrictionBrakeTorque": 0.0}, counter=c),
        "PLANT_DEMAND": codec.encode("PLANT_DEMAND", {"Step": k, "OutTorqueReq": torque,
                                                      "OutSpeed": speed}, counter=c),
    }


def step(node: ControllerNode, codec: Codec, k: int, skip: tuple[str, ...] = (),
         dt: float = 0.1) -> list:
    out: list = []
    for name, msg in frames(codec, k).items():
        if name not in skip:
            out += node.on_message(msg, k * dt)
    return out


def test_node_holds_three_steps_then_safe_strategy_then_recovers(cal: Calibration) -> None:
    codec = Codec()
    node = ControllerNode(cal, "ecms", codec, dbc_hash=dbc_hash())
    for k in range(5):
        assert len(step(node, codec, k)) == 2
    ids = []
    for k in range(5, 12):  # PLANT_BATTERY silent
        cmd, diag = step(node, codec, k, skip=("PLANT_BATTERY",))
        d = codec.decode(diag).signals
        ids.append(int(d["StrategyId"]))
        flags = int(d["FaultFlags"])
        assert flags & FAULT_PLANT_STALE
        if ids[-1] == 3:
            c = codec.decode(cmd).signals
            assert (c["EngineOnReq"], c["ModeReq"], c["EngSpeedReq"], c["EngTorqueReq"]) == (
                0, 1, 0.0, 0.0)
            assert flags & FAULT_FALLBACK
    assert ids == [2] * HOLD_STEPS + [3] * (7 - HOLD_STEPS)
    # first battery frame after 8 silent steps: counter jump 8 > 3 = WRONG_SEQUENCE
    # offline (sim time 0.8 s > 0.35 s timeout) the tracker resyncs: accepted, back to normal
    _, diag = step(node, codec, 12)
    assert int(codec.decode(diag).signals["StrategyId"]) == 2
    assert node.stats.fallback_entries == 1 and node.stats.fallback_steps == 4


def test_corrupted_demand_gets_no_command_and_sets_crc_flag(cal: Calibration) -> None:
    codec = Codec()
    node = ControllerNode(cal, "rb", codec, dbc_hash=dbc_hash())
    step(node, codec, 0)
    f = frames(codec, 1)
    for name in ("PLANT_BATTERY", "PLANT_POWERTRAIN", "PLANT_MG"):
        assert node.on_message(f[name], 0.1) == []
    bad = f["PLANT_DEMAND"]
    bad.data[3] ^= 0x10
    assert node.on_message(bad, 0.1) == []
    _, diag = step(node, codec, 2)
    assert int(codec.decode(diag).signals["FaultFlags"]) & FAULT_CRC_ERRORS
    assert node.report()["rx"]["PLANT_DEMAND"]["crc_errors"] == 1


def test_old_demand_is_not_answered(cal: Calibration) -> None:
    codec = Codec()
    node = ControllerNode(cal, "rb", codec, dbc_hash=dbc_hash())
    for k in range(6):
        step(node, codec, k)
    old = frames(codec, 3)["PLANT_DEMAND"]  # counter 3 vs last 5: WRONG_SEQUENCE anyway
    assert node.on_message(old, 0.6) == []
    # a replay inside the E2E window (delta 1..3) is caught by the step check
    node2 = ControllerNode(cal, "rb", codec, dbc_hash=dbc_hash())
    for k in range(6):
        step(node2, codec, k)
    sneaky = codec.encode("PLANT_DEMAND", {"Step": 2, "OutTorqueReq": 0.0, "OutSpeed": 0.0},
                          counter=6)
    assert node2.on_message(sneaky, 0.6) == []
    assert node2.report()["old_demands"] == 1


def _start(codec: Codec, bench_hash: int, nonce: int = 0x5C, version: int = 2) -> can.Message:
    return codec.encode("BENCH_CONTROL", {"BenchCommand": 1, "BenchDbcHash": bench_hash,
                                          "BenchProtocolVersion": version,
                                          "BenchSessionNonce": nonce})


def test_wrong_dbc_hash_is_refused_without_exiting_and_a_good_start_is_accepted(
    cal: Calibration,
) -> None:
    codec = Codec()
    node = ControllerNode(cal, "rb", codec, dbc_hash=dbc_hash())
    (hello,) = node.on_message(_start(codec, dbc_hash() ^ 0x5A5A, nonce=0x21), 0.0)
    # the hello names the controller's own DBC, so the bench can report both hashes, and
    # refuses (strategy 0) the start it answers (its nonce)
    got = codec.decode(hello).signals
    assert got["HelloDbcHash"] == dbc_hash() & 0xFFFFFF
    assert got["HelloStrategyId"] == 0 and got["HelloSessionNonce"] == 0x21
    assert node.refusal is not None and f"{dbc_hash() ^ 0x5A5A:08x}" in node.refusal
    assert step(node, codec, 0) == []  # no session: plant frames are not answered
    assert node.stats.refused_starts == 1 and node.rx.counters()["PLANT_DEMAND"]["received"] == 0
    (hello,) = node.on_message(_start(codec, dbc_hash()), 0.05)
    assert node.refusal is None
    assert len(step(node, codec, 0)) == 2


def test_each_start_is_answered_with_its_nonce_and_the_start_up_hello_has_none(
    cal: Calibration,
) -> None:
    codec = Codec()
    node = ControllerNode(cal, "ecms", codec, dbc_hash=dbc_hash())
    assert codec.decode(node.hello()).signals["HelloSessionNonce"] == 0
    for nonce in (0x01, 0xFE, 0x80):
        (hello,) = node.on_message(_start(codec, dbc_hash(), nonce=nonce), 0.0)
        got = codec.decode(hello).signals
        assert got["HelloSessionNonce"] == nonce and got["HelloStrategyId"] == 2


def test_the_hello_announces_xcp_only_when_the_node_serves_it(cal: Calibration) -> None:
    from controller.xcp.endpoint import CMD_MESSAGE, RES_MESSAGE, XcpEndpoint

    codec = Codec()
    get = codec.db.get_message_by_name
    xcp = XcpEndpoint(cal, get(CMD_MESSAGE).frame_id, get(RES_MESSAGE).frame_id)
    plain = ControllerNode(cal, "ecms", codec, dbc_hash=dbc_hash())
    served = ControllerNode(cal, "ecms", codec, dbc_hash=dbc_hash(), xcp=xcp)
    for node, want in ((plain, 0), (served, 1)):
        assert codec.decode(node.hello()).signals["HelloXcp"] == want
        (hello,) = node.on_message(_start(codec, dbc_hash(), nonce=0x33), 0.0)
        got = codec.decode(hello).signals
        assert got["HelloXcp"] == want and got["HelloStrategyId"] == 2  # the id keeps its bits


@pytest.mark.parametrize("version", [1, 3, 255])
def test_an_unknown_protocol_version_is_refused_and_the_node_stays_up(
    cal: Calibration, version: int
) -> None:
    codec = Codec()
    node = ControllerNode(cal, "rb", codec, dbc_hash=dbc_hash())
    assert len(step(node, codec, 0)) == 2  # a session runs ...
    (hello,) = node.on_message(_start(codec, dbc_hash(), nonce=0x42, version=version), 0.1)
    got = codec.decode(hello).signals
    assert got["HelloStrategyId"] == 0 and got["HelloSessionNonce"] == 0x42
    assert node.refusal is not None and f"version {version}" in node.refusal
    assert step(node, codec, 1) == []  # ... and the refused start ended it
    node.on_message(_start(codec, dbc_hash(), nonce=0x43), 0.2)
    assert node.refusal is None and len(step(node, codec, 0, dt=0.3)) == 2


def test_a_good_start_begins_a_new_session(cal: Calibration) -> None:
    codec = Codec()
    node = ControllerNode(cal, "ecms", codec, dbc_hash=dbc_hash())
    for k in range(20):
        step(node, codec, k)
    # without a new session step 0 would be an old demand (and counter 0 a wrong sequence)
    node.on_message(_start(codec, dbc_hash()), 2.0)
    assert len(step(node, codec, 0, dt=0.0)) == 2
    assert node.report()["old_demands"] == 0


def test_after_shutdown_nothing_is_answered_until_the_next_start(cal: Calibration) -> None:
    codec = Codec()
    node = ControllerNode(cal, "rb", codec, dbc_hash=dbc_hash())
    assert len(step(node, codec, 0)) == 2
    shutdown = codec.encode("BENCH_CONTROL", {"BenchCommand": 2, "BenchDbcHash": dbc_hash(),
                                              "BenchProtocolVersion": 2,
                                              "BenchSessionNonce": 0x5C})
    assert node.on_message(shutdown, 0.1) == [] and node.shutdown_requested
    assert step(node, codec, 1) == []
    node.on_message(_start(codec, dbc_hash()), 0.2)
    assert not node.shutdown_requested and len(step(node, codec, 0, dt=0.3)) == 2


def test_step_clock_ignores_wall_time_between_steps(cal: Calibration) -> None:
    """Lock-step: a bench that pauses seconds between steps must not change the answers."""
    codec = Codec()
    sim = ControllerNode(cal, "ecms", codec, dbc_hash=dbc_hash())
    lock = ControllerNode(cal, "ecms", codec, dbc_hash=dbc_hash(), step_clock_s=0.1)
    wall = ControllerNode(cal, "ecms", codec, dbc_hash=dbc_hash())
    got: dict[str, list] = {"sim": [], "lock": [], "wall": []}

    def answers(node: ControllerNode, k: int, skip: tuple[str, ...], dt: float) -> list:
        out = step(node, codec, k, skip, dt)  # [command, diag]; the diag's exec time varies
        return [codec.decode(out[0]).signals, int(codec.decode(out[1]).signals["StrategyId"])]

    for k in range(12):
        skip = ("PLANT_BATTERY",) if k in (4, 5) else ()
        got["sim"] += answers(sim, k, skip, 0.1)
        # the stepped node is given a wall clock with a 2 s stall per step
        got["lock"] += answers(lock, k, skip, 2.0)
        got["wall"] += answers(wall, k, skip, 2.0)
    assert got["lock"] == got["sim"]
    assert got["wall"] != got["sim"]  # on the stalled wall clock the held data times out


def test_step_clock_advances_over_a_silence_like_the_plant(cal: Calibration) -> None:
    """Lock-step: 4 silent steps are 0.4 s of step time, past the 0.35 s timeout, so the
    receivers resync and the first frames after the silence are used (as offline)."""
    codec = Codec()
    lock = ControllerNode(cal, "rb", codec, dbc_hash=dbc_hash(), step_clock_s=0.1)
    sim = ControllerNode(cal, "rb", codec, dbc_hash=dbc_hash())
    for node, dt in ((lock, 99.0), (sim, 0.1)):  # the stepped node sees a useless wall clock
        for k in range(5):
            assert len(step(node, codec, k, dt=dt)) == 2
        out = step(node, codec, 9, dt=dt)  # steps 5..8 never sent
        assert len(out) == 2, "the demand after the silence is answered"
        assert int(codec.decode(out[1]).signals["StrategyId"]) == 1  # fresh data, rb
        assert node.report()["rx"]["PLANT_BATTERY"]["timeouts"] == 1


def _faulty_steps(codec: Codec, seed: int) -> list[list[can.Message]]:
    """Each step's frames, some dropped, corrupted, repeated from the step before or late."""
    import random

    rng, out, last = random.Random(seed), [], []
    for k in range(120):
        msgs = list(frames(codec, k, torque=rng.uniform(-200, 400)).values())
        u = rng.random()
        if u < 0.08:
            msgs.pop(rng.randrange(len(msgs)))
        elif u < 0.14:
            bad = msgs[rng.randrange(len(msgs))]
            bad.data[4] ^= 0x01
        elif u < 0.18 and last:
            msgs.insert(0, last[rng.randrange(len(last))])  # a repeat / replay
        elif u < 0.21:
            msgs = []  # a silence of one step
        out.append(msgs)
        last = msgs
    return out


def _recounted_flags(node: ControllerNode, stale: bool) -> int:
    """FaultFlags as counted from the receive counts every step (what the node caches)."""
    from controller.carcontroller import FAULT_COUNTER_ERRORS

    tr = node.rx.trackers.values()
    crc = sum(t.crc_errors for t in tr)
    seq = sum(t.repeated + t.wrong_sequence + t.lost for t in tr)
    return ((FAULT_PLANT_STALE if stale else 0) | (FAULT_CRC_ERRORS if crc else 0)
            | (FAULT_COUNTER_ERRORS if seq else 0) | (FAULT_FALLBACK if node.in_fallback else 0))


def test_batch_entry_and_cached_flags_equal_frame_by_frame(cal: Calibration) -> None:
    import itertools

    codec = Codec()

    def node() -> ControllerNode:  # a codec each: their transmit counters are their own
        ticks = itertools.count(0, 37_000)
        return ControllerNode(cal, "rb", Codec(), dbc_hash=dbc_hash(), step_clock_s=0.1,
                              clock_ns=lambda: next(ticks))

    one, batch = node(), node()
    flags_seen = set()
    for k, msgs in enumerate(_faulty_steps(codec, 3)):
        got = [a for m in msgs for a in one.on_message(m, k * 0.1)]
        assert [bytes(a.data) for a in batch.on_messages(msgs, k * 0.1)] == [
            bytes(a.data) for a in got]
        if got:
            diag = codec.decode(got[1]).signals
            stale = bool(diag["FaultFlags"] & FAULT_PLANT_STALE)
            assert diag["FaultFlags"] == _recounted_flags(one, stale)
            flags_seen.add(diag["FaultFlags"])
    assert one.report() == batch.report()
    assert len(flags_seen) >= 3  # errors, stale data and clean steps all came up
