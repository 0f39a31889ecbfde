"""The conformance verdicts on hand-made records: evidence needed, limits where they are."""

from __future__ import annotations

import can
import pytest

from dbc import dbc_hash
from dbc.codec import Codec
from hil_runner.commands.conformance import tester
from hil_runner.commands.conformance.cases import (
    deadline,
    e2e_counter,
    handshake_hello,
    handshake_nonce,
    judge,
    step_echo,
)
from hil_runner.commands.conformance.reactions import reaction_missing, recovery
from hil_runner.commands.conformance.schedule import MISSING, Episode
from hil_runner.commands.conformance.tester import ConformanceConfig, ConformanceSession
from hil_runner.commands.conformance.trace import Rx, Trace, Window
from hil_runner.commands.conformance.verdict import CASE_NAMES, Contract

CODEC = Codec()
C = Contract.from_codec(CODEC, 10.0)
SAFE = {"EngineOnReq": 0, "ModeReq": 1, "EngSpeedReq": 0.0, "EngTorqueReq": 0.0}
RUN = {"EngineOnReq": 1, "ModeReq": 1, "EngSpeedReq": 1500.0, "EngTorqueReq": 80.0}


def rx(name: str, signals: dict, t: float, counter: int) -> Rx:
    msg = CODEC.encode(name, signals, counter=counter)
    return Rx(t, name, bytes(msg.data), CODEC.decode(msg))


def window(k: int, *, rtt_ms: float = 1.0, sid: int = 1, flags: int = 0,
           echo: int | None = None) -> Window:
    t0 = float(k)
    cmd = SAFE if sid == C.safe_id else RUN
    w = Window(k, "clean", True, t0)
    w.rx.append(rx("CTRL_COMMAND", {**cmd, "CmdStep": k if echo is None else echo},
                   t0 + rtt_ms / 1000, k))
    w.rx.append(rx("CTRL_DIAG", {"StrategyId": sid, "DiagStep": k if echo is None else echo,
                                 "ExecTime": 500, "OverrunCount": 0, "FaultFlags": flags},
                   t0 + rtt_ms / 1000 + 1e-4, k))
    return w


def hello(nonce: int, t: float, counter: int, sid: int = 1) -> Rx:
    return rx("CTRL_HELLO", {"HelloStrategyId": sid, "HelloXcp": 0,
                             "HelloDbcHash": dbc_hash() & 0xFFFFFF,
                             "HelloSessionNonce": nonce, "HelloCalibrationHash": 1}, t, counter)


def trace(windows: list[Window]) -> Trace:
    tr = Trace("test", dbc_hash(), 10.0, False, windows=windows)
    tr.nonces["hello"] = 0x21
    tr.starts[0x21] = 1
    tr.hello_rx.append(hello(0x21, 0.0, 0))
    return tr


def nonce_trace(*, answers: dict[str, list[int]]) -> Trace:
    """A session whose phases heard hellos with the given nonces (one start per phase)."""
    tr = Trace("test", dbc_hash(), 10.0, False)
    tr.nonces.update({"hello": 0x21, "probe": 0x22, "version": 0x23, "rehello": 0x24})
    tr.starts.update({n: 1 for n in tr.nonces.values()})
    sinks = {"hello": tr.hello_rx, "probe": tr.probe_rx, "version": tr.version_rx,
             "rehello": tr.rehello_rx}
    c = 0
    for phase, nonces in answers.items():
        for n in nonces:
            sinks[phase].append(hello(n, float(c), c))
            c += 1
    return tr


def test_nonce_case_passes_answers_that_echo_their_start() -> None:
    tr = nonce_trace(answers={"hello": [0, 0x21], "probe": [0x22], "rehello": [0x24]})
    res = handshake_nonce(tr, C, ())
    assert res.passed, res.line
    assert handshake_hello(tr, C, ()).passed


@pytest.mark.parametrize(("answers", "why"), [
    ({"hello": [0x21], "probe": [0x21], "rehello": [0x21]}, "no CTRL_HELLO echoes the rehello"),
    ({"hello": [0x21, 0x21], "rehello": [0x24]}, "2 CTRL_HELLO for the 1 hello start"),
    ({"hello": [0x21], "rehello": [0x24, 0x22]}, "after answering the newer rehello"),
    ({"hello": [0x21], "rehello": [0x24, 0x99]}, "nonce 99 answers no start"),
    ({"hello": [0x21], "rehello": [0x24, 0]}, "start-up CTRL_HELLO (nonce 00) after"),
])
def test_nonce_case_fails_an_answer_that_is_not_this_starts(
    answers: dict[str, list[int]], why: str
) -> None:
    res = handshake_nonce(nonce_trace(answers=answers), C, ())
    assert not res.passed and why in res.line, res.line


def test_a_start_up_hello_is_no_answer_to_the_first_start() -> None:
    """The issue's bug: the ECU's own hello at start-up passed handshake.hello."""
    res = handshake_hello(nonce_trace(answers={"hello": [0]}), C, ())
    assert not res.passed and "echoing nonce 21" in res.line


def test_nothing_recorded_passes_nothing() -> None:
    results = judge(Trace("test", dbc_hash(), 10.0, False), C, ())
    assert [r.name for r in results] == list(CASE_NAMES)
    assert not any(r.passed for r in results)


def test_deadline_allows_one_percent_late_rounded_up() -> None:
    ws = [window(k, rtt_ms=12.0 if k == 5 else 1.0) for k in range(99)]
    assert deadline(trace(ws), C, ()).passed
    ws[6] = window(6, rtt_ms=30.0)
    res = deadline(trace(ws), C, ())
    assert not res.passed and "2 over the 10 ms deadline (at most 1 allowed)" in res.line


def test_echo_and_counter_judge_their_own_property() -> None:
    ws = [window(k) for k in range(10)]
    ws[4] = window(4, echo=3)
    assert not step_echo(trace(ws), C, ()).passed
    assert e2e_counter(trace(ws), C, ()).passed  # counters still +1
    ws[4] = window(4)
    ws[5].rx[0] = rx("CTRL_COMMAND", {**RUN, "CmdStep": 5}, 5.001, 4)  # repeated counter 4
    res = e2e_counter(trace(ws), C, ())
    assert not res.passed and "CTRL_COMMAND counter 4 -> 4 (repeated)" in res.line
    assert step_echo(trace(ws), C, ()).passed


@pytest.mark.parametrize(("first_safe", "ok"), [(10, True), (11, True), (13, True), (14, False)])
def test_missing_frame_needs_the_safe_strategy_by_the_fourth_step(first_safe: int, ok: bool
                                                                    ) -> None:
    sched = (Episode(MISSING, 10, 6, "PLANT_MG"),)
    ws = [window(k) for k in range(10)]
    for k in range(10, 16):
        safe = k >= first_safe
        ws.append(window(k, sid=C.safe_id if safe else 1,
                         flags=C.bit_stale | (C.bit_fallback if safe else 0)))
    res = reaction_missing(trace(ws), C, sched)
    # the first stale step must be a hold, so falling back at once is not conformant either
    assert res.passed is (ok and first_safe > 10), res.line


def test_recovery_allows_two_degraded_steps_then_needs_the_normal_strategy() -> None:
    sched = (Episode(MISSING, 10, 6, "PLANT_MG"),)
    degraded = {"sid": C.safe_id, "flags": C.bit_stale | C.bit_fallback}
    ws = [window(k) for k in range(16)] + [window(16, **degraded), window(17, **degraded)]
    ws += [window(k) for k in range(18, 24)]
    assert recovery(trace(ws), C, sched).passed
    ws[18] = window(18, **degraded)
    res = recovery(trace(ws), C, sched)
    assert not res.passed and "step 18" in res.line


def _mode_windows(modes: list[int]) -> list[Window]:
    out = []
    for k, m in enumerate(modes):
        w = Window(k, "clean", True, float(k))
        w.rx.append(rx("CTRL_COMMAND", {**RUN, "ModeReq": m, "CmdStep": k}, k + 1e-3, k))
        out.append(w)
    return out


@pytest.mark.parametrize("fixed_gears, expect", [(False, False), (True, True)])
def test_command_ranges_judges_fixed_gear_modes_against_the_bench_plant(
    fixed_gears: bool, expect: bool
) -> None:
    from dataclasses import replace

    from hil_runner.commands.conformance.cases import command_ranges

    assert C.modes[5] == "FG3" and C.fixed_gears is False
    contract = replace(C, fixed_gears=fixed_gears)
    res = command_ranges(trace(_mode_windows([1, 2, 5, 2])), contract, ())
    assert res.passed is expect, res.line
    assert "5 FG3 x1" in res.line
    assert command_ranges(trace(_mode_windows([1, 2])), C, ()).passed


def test_a_sessions_phases_never_share_a_nonce(monkeypatch: pytest.MonkeyPatch) -> None:
    """The source only avoids the last nonce; a session's four phases must all differ, or
    the nonce case mistakes one phase's answer for another's."""
    drawn = iter([0x21, 0x22, 0x21, 0x22, 0x23, 0x21, 0x22, 0x23, 0x24])
    monkeypatch.setattr(tester.NONCES, "next", lambda: next(drawn))
    with can.Bus(interface="virtual", channel="nonce-test", receive_own_messages=False) as bus:
        s = ConformanceSession(bus, "t", ConformanceConfig())
        got = [s._nonce(p) for p in ("hello", "probe", "version", "rehello")]
    assert got == [0x21, 0x22, 0x23, 0x24]
