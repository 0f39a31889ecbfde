"""The node's one-go step (``on_messages`` of a step's four state frames) against the same
frames fed one by one: the same answers, counts and receive state after every step, and the
one-go way taken only where the frame-by-frame way would accept every frame in sequence."""

from __future__ import annotations

import itertools
import random
from collections.abc import Callable
from typing import Any

import can
import pytest

from controller.calibration import Calibration
from controller.carstate import CarState
from controller.interface import Inputs
from controller.node import ControllerNode
from dbc import dbc_hash
from dbc.codec import Codec
from tests.controller.test_node import _start, frames

Steps = list[list[can.Message]]


@pytest.fixture(scope="module")
def cal() -> Calibration:
    return Calibration.load_default()


def _node(cal: Calibration, strategy: str = "rb", *, step_clock_s: float | None = 0.1,
          compiled: bool = True, **kw: Any) -> ControllerNode:
    ticks = itertools.count(0, 37_000)  # one tick a call: ExecTime is 37 us both ways
    return ControllerNode(cal, strategy, Codec(compiled=compiled), dbc_hash=dbc_hash(),
                          step_clock_s=step_clock_s, clock_ns=lambda: next(ticks), **kw)


def _frame(m: can.Message) -> tuple[object, ...]:
    return (m.arbitration_id, bytes(m.data), m.dlc, m.is_extended_id, m.is_remote_frame,
            m.is_error_frame, m.is_fd, m.channel, m.timestamp)


def _state(node: ControllerNode) -> dict[str, object]:
    """Everything the steps leave behind that a later step or the report reads."""
    st: CarState = node._state
    trackers = {
        n: ({k: getattr(tr, k) for k in tr.__slots__ if k != "receiver"},
            {k: getattr(tr.receiver, k) for k in tr.receiver.__slots__})
        for n, tr in node.rx.trackers.items()
    }
    return {
        "report": node.report(), "trackers": trackers, "valid": dict(node.rx._valid),
        "long_judged": node.rx.long_judged,
        "carstate": (st._latest, st._new, st._data_step, st._last_step, st.old_demands),
        "clock_step": node._clock_step, "in_fallback": node.in_fallback,
        "memory": node._memory, "flags": (node._error_flags, node._flags_judged),
        "refusal": node.refusal, "shutdown": node.shutdown_requested,
    }


def _compare(cal: Calibration, steps: Steps, *, dt: float = 0.1,
             make: Callable[[], ControllerNode] | None = None) -> int:
    """Feed ``steps`` to two nodes, one frame at a time and a step at a time; assert equal
    after each step. The number of steps the one-go way took."""
    make = make or (lambda: _node(cal))
    one, batch = make(), make()
    taken = 0
    in_step = batch._in_step

    def spy(msgs: list[can.Message], now_s: float) -> list[can.Message] | None:
        nonlocal taken
        out = in_step(msgs, now_s)
        taken += out is not None
        return out

    batch._in_step = spy  # type: ignore[method-assign]
    for k, msgs in enumerate(steps):
        want = [a for m in msgs for a in one.on_message(m, k * dt)]
        got = batch.on_messages(msgs, k * dt)
        assert [_frame(a) for a in got] == [_frame(a) for a in want], k
        assert _state(batch) == _state(one), k
    return taken


def _clean(codec: Codec, n: int, first: int = 0) -> Steps:
    rng = random.Random(first)
    return [list(frames(codec, k % (1 << 16), torque=rng.uniform(-200, 400),
                        speed=rng.uniform(0, 300)).values()) for k in range(first, first + n)]


def test_clean_steps_go_in_one_go_after_the_first_and_equal_frame_by_frame(
    cal: Calibration,
) -> None:
    codec = Codec()
    # the first step is INITIAL for every tracker; on the wall clock the 16-bit step wraps
    # on the way (the step clock starts at step 0, as the plant does)
    for strategy, (clock, first) in itertools.product(("rb", "ecms"),
                                                      ((0.1, 0), (None, 65_500))):
        steps = _clean(codec, 60, first)
        taken = _compare(cal, steps, dt=0.1 if first else 0.25,
                         make=lambda s=strategy, c=clock: _node(cal, s, step_clock_s=c))  # type: ignore[misc]
        assert taken == len(steps) - 1, (strategy, clock)


@pytest.mark.parametrize("fault", ["drop", "crc", "order", "replay", "counter", "extended",
                                   "remote", "range", "silence", "old_demand"])
def test_a_step_the_one_go_way_must_not_take_goes_frame_by_frame(
    cal: Calibration, fault: str,
) -> None:
    codec = Codec()
    steps = _clean(codec, 12)
    bad = steps[5]
    if fault == "drop":
        bad.pop(1)
    elif fault == "crc":
        bad[2].data[4] ^= 0x01
    elif fault == "order":
        bad[0], bad[1] = bad[1], bad[0]
    elif fault == "replay":  # last step's battery frame in place of this step's
        bad[0] = steps[4][0]
    elif fault == "counter":  # in-range E2E but the next counter skipped
        bad[1] = frames(codec, 6)["PLANT_POWERTRAIN"]
    elif fault == "extended":
        bad[3] = can.Message(arbitration_id=bad[3].arbitration_id, data=bad[3].data,
                             is_extended_id=True)
    elif fault == "remote":
        bad[0] = can.Message(arbitration_id=bad[0].arbitration_id, is_remote_frame=True,
                             dlc=8, is_extended_id=False)
    elif fault == "range":  # a good CRC over a raw value outside the DBC range
        from tests.dbc.test_dbc_compiled import _frame as raw_frame

        bad[2] = raw_frame("PLANT_MG", {"GearActual": 7})
    elif fault == "silence":
        steps[5] = []
        steps[6] = []
    elif fault == "old_demand":  # the demand of two steps ago, with this step's counter
        bad[3] = codec.encode("PLANT_DEMAND", {"Step": 3, "OutTorqueReq": 10.0,
                                               "OutSpeed": 5.0}, counter=5)
    taken = _compare(cal, steps)
    assert 6 <= taken < len(steps) - 1  # the faulty step and the recovering ones went long


def test_stale_data_and_the_safe_fallback_are_judged_frame_by_frame(cal: Calibration) -> None:
    codec = Codec()
    steps = _clean(codec, 20)
    for k in range(4, 11):  # PLANT_BATTERY silent past the hold: safe strategy, then back
        steps[k] = [m for m in steps[k] if m.arbitration_id != codec.frame_id("PLANT_BATTERY")]
    one = _node(cal)
    for k, msgs in enumerate(steps):
        for m in msgs:
            one.on_message(m, k * 0.1)
    assert one.stats.fallback_entries == 1 and one.stats.stale_steps > 0
    taken = _compare(cal, steps)
    assert 0 < taken < len(steps) - 7


def test_random_faults_on_the_wall_clock_and_the_step_clock(cal: Calibration) -> None:
    from tests.controller.test_node import _faulty_steps

    codec = Codec()
    for seed, clock in itertools.product((3, 11), (0.1, None)):
        steps = _faulty_steps(codec, seed)
        taken = _compare(cal, steps, make=lambda c=clock: _node(cal, step_clock_s=c))  # type: ignore[misc]
        assert 0.3 * len(steps) < taken < len(steps)


def test_sessions_starts_refusals_and_shutdown_between_steps(cal: Calibration) -> None:
    codec = Codec()
    start, refused = _start(codec, dbc_hash(), nonce=0x11), _start(codec, dbc_hash() ^ 1)
    shutdown = codec.encode("BENCH_CONTROL", {"BenchCommand": 2, "BenchDbcHash": dbc_hash(),
                                              "BenchProtocolVersion": 2,
                                              "BenchSessionNonce": 0x11})
    steps = _clean(codec, 8)
    steps[3] = [refused, *steps[3]]
    steps[5] = [start]
    steps += [[shutdown]] + _clean(codec, 3, first=8) + [[start]] + _clean(codec, 6)
    assert _compare(cal, steps) > 0


def test_no_one_go_way_with_xcp_or_the_generic_codec(cal: Calibration) -> None:
    from controller.xcp.endpoint import CMD_MESSAGE, RES_MESSAGE, XcpEndpoint

    codec = Codec()
    get = codec.db.get_message_by_name

    def with_xcp() -> ControllerNode:
        xcp = XcpEndpoint(cal, get(CMD_MESSAGE).frame_id, get(RES_MESSAGE).frame_id)
        return _node(cal, xcp=xcp)

    steps = _clean(codec, 10)
    assert _compare(cal, steps, make=with_xcp) == 0
    assert _compare(cal, steps, make=lambda: _node(cal, compiled=False)) == 0


def test_carstate_step_in_one_go_equals_update_frame_by_frame() -> None:
    codec = Codec()
    one, go = CarState(), CarState()
    assert go.next_step(0) is None  # the first demand is update's own
    for k in range(3):
        for d in map(codec.decode, frames(codec, k).values()):
            one.update(d)
            go.update(d)
    decoded = [codec.decode(m) for m in frames(codec, 3).values()]
    go._new["PLANT_MG"] = decoded[2]  # a frame left over from before is replaced as well
    step = go.next_step(int(decoded[3].signals["Step"]))
    assert step == 3 and go.next_step(2) is None and go.next_step(3 + (1 << 15) + 1) is None
    for d in decoded[:3]:
        one.update(d)
    want = one.update(decoded[3])
    inputs = go.update_in_step(*decoded, 3, step)
    assert want is not None and not want.stale and inputs == want.inputs
    assert list(vars(inputs).items()) == list(vars(want.inputs).items())  # types, order too
    assert (go._latest, go._new, go._data_step, go._last_step) == (
        one._latest, one._new, one._data_step, one._last_step)
    # and as the dataclass itself builds it: the same fields, values, types and order
    made = Inputs(**vars(inputs))
    assert made == inputs and hash(made) == hash(inputs) and repr(made) == repr(inputs)
    assert [(k, type(v)) for k, v in vars(made).items()] == [
        (k, type(v)) for k, v in vars(inputs).items()]


def test_a_replaced_on_message_gets_every_frame(cal: Calibration) -> None:
    seen: list[int] = []

    class Counting(ControllerNode):
        def on_message(self, msg: can.Message, now_s: float) -> list[can.Message]:
            seen.append(msg.arbitration_id)
            return super().on_message(msg, now_s)

    codec = Codec()
    node = Counting(cal, "rb", Codec(), dbc_hash=dbc_hash(), step_clock_s=0.1)
    answers = [node.on_messages(s, k * 0.1) for k, s in enumerate(_clean(codec, 5))]
    assert len(seen) == 20 and all(len(a) == 2 for a in answers)
