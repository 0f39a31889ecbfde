"""The conformance checks: each a pure function of a :class:`~.trace.Trace`, one verdict line.

A case with nothing to judge (the schedule stopped early, no usable frame) is an
*error*, never a pass: a check passes only on evidence. Each case judges one property,
so one fault fails the case that names it: the counter case judges the sequence of
every CRC-valid frame, the other cases do not look at counters; the echo case judges
CmdStep / DiagStep, the others take a step's answer as the first usable CTRL_COMMAND
and CTRL_DIAG that arrived in that step's window, whatever they echo. Content is only
trusted with a good CRC, so a controller with wrong CRCs fails every content case too.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable

import numpy as np

from .reactions import (
    reaction_corrupted,
    reaction_missing,
    reaction_silent,
    reaction_stale,
    recovery,
)
from .schedule import RECOVERY_STEPS, SILENT, Episode
from .trace import Rx, Trace, first_hello
from .verdict import (
    CASE_NAMES,
    LATE_SHARE_MAX,
    STEP_MODULO,
    CaseResult,
    Contract,
    err,
    fail,
    first_of,
    is_answer,
    ok,
)
from .xcp import XCP_CASES

HELLO_DBC_MASK = 0xFFFFFF  #: CTRL_HELLO carries the low 24 bits of the DBC hash


def _hellos(rx: list[Rx]) -> list[Rx]:
    return [r for r in rx if r.name == "CTRL_HELLO" and r.decoded is not None]


def _nonce(r: Rx) -> int:
    return int(r.signal("HelloSessionNonce"))


def handshake_hello(trace: Trace, c: Contract, schedule: tuple[Episode, ...]) -> CaseResult:
    name = "handshake.hello"
    h = trace.hello()
    bench = trace.bench_dbc_hash & HELLO_DBC_MASK
    if h is None:
        heard = Counter(f"{r.name} nonce {_nonce(r):02x}" if r.decoded is not None
                        and r.name == "CTRL_HELLO" else r.name for r in trace.hello_rx)
        return fail(
            name,
            f"no valid CTRL_HELLO echoing nonce {trace.nonces.get('hello', 0):02x} within "
            f"{trace.hello_timeout_s:g} s of BENCH_CONTROL start (DBC {bench:06x}) on "
            f"{trace.bus}; heard {dict(heard) or 'nothing'}",
        )
    dbc = int(h.signal("HelloDbcHash"))
    sid = int(h.signal("HelloStrategyId"))
    cal = int(h.signal("HelloCalibrationHash"))
    if dbc != bench:
        return fail(name, f"CTRL_HELLO names DBC {dbc:06x}, the bench runs {bench:06x}")
    if sid not in c.strategies:
        return fail(name, f"CTRL_HELLO strategy id {sid} is none of the DBC's "
                          f"{c.strategies}")
    return ok(name, f"CTRL_HELLO: strategy {sid} ({c.strategies[sid]}), DBC {dbc:06x} = "
                    f"bench, calibration {cal:04x} (the ECU's own)")


def handshake_nonce(trace: Trace, c: Contract, schedule: tuple[Episode, ...]) -> CaseResult:
    """Each start answered by hellos echoing its nonce, once per start sent, never stale."""
    name = "handshake.nonce"
    n = trace.nonces
    if "hello" not in n:
        return err(name, f"no start was sent: {trace.aborted or 'unknown'}")
    problems: list[str] = []
    for phase, rx in (("hello", trace.hello_rx), ("rehello", trace.rehello_rx)):
        if phase in n and first_hello(rx, n[phase]) is None:
            heard = sorted({f"{_nonce(r):02x}" for r in _hellos(rx)})
            problems.append(f"no CTRL_HELLO echoes the {phase} start's nonce {n[phase]:02x} "
                            f"(nonces heard: {', '.join(heard) or 'none'})")
    sent = {v: k for k, v in n.items()}
    answered: set[int] = set()
    count: Counter[int] = Counter()
    for r in _hellos(trace.all_rx()):
        got = _nonce(r)
        if got == 0:
            if answered:
                problems.append("a start-up CTRL_HELLO (nonce 00) after answering a start")
            continue
        if got not in sent:
            problems.append(f"CTRL_HELLO nonce {got:02x} answers no start sent "
                            f"({', '.join(f'{k} {v:02x}' for k, v in n.items())})")
            continue
        order = list(n.values())
        newer = [a for a in answered if order.index(a) > order.index(got)]
        if newer:
            problems.append(f"CTRL_HELLO echoes the {sent[got]} start's nonce {got:02x} after "
                            f"answering the newer {sent[newer[0]]} start")
        answered.add(got)
        count[got] += 1
    for got, k in count.items():
        if k > trace.starts.get(got, 0):
            problems.append(f"{k} CTRL_HELLO for the {trace.starts.get(got, 0)} {sent[got]} "
                            f"start(s) of nonce {got:02x} (one answer per start)")
    if problems:
        return fail(name, first_of(problems))
    return ok(name, f"every start answered with its nonce, once per start "
                    f"({', '.join(f'{sent[g]} {g:02x} x{k}' for g, k in count.items())})")


def unknown_version_refused(trace: Trace, c: Contract,
                            schedule: tuple[Episode, ...]) -> CaseResult:
    name = "handshake.unknown_version"
    if not trace.version_sent:
        return err(name, f"the probe did not run: {trace.aborted or 'unknown'}")
    answered = [r for r in trace.version_rx if is_answer(r)]
    nonce = trace.nonces.get("version", -1)
    ours = [r for r in _hellos(trace.version_rx) if _nonce(r) == nonce]
    taken = [r for r in ours if int(r.signal("HelloStrategyId")) != c.refused_id]
    if taken:
        return fail(name, f"CTRL_HELLO strategy {int(taken[0].signal('HelloStrategyId'))} "
                          f"accepts a start with an unknown BenchProtocolVersion (want "
                          f"{c.refused_id}: refused)")
    if answered:
        return fail(name, f"after a start with an unknown BenchProtocolVersion the controller "
                          f"answered plant frames ({len(answered)} CTRL_COMMAND/CTRL_DIAG)")
    said = f"refused with {len(ours)} CTRL_HELLO of strategy {c.refused_id}" if ours else (
        "no hello")
    return ok(name, f"start with an unknown BenchProtocolVersion: {said}, no answer to the "
                    "plant frames")


def wrong_dbc_refused(trace: Trace, c: Contract, schedule: tuple[Episode, ...]) -> CaseResult:
    name = "handshake.wrong_dbc_refused"
    if not trace.probe_sent:
        return err(name, f"the probe did not run: {trace.aborted or 'unknown'}")
    answered = [r for r in trace.probe_rx if is_answer(r)]
    wrong = trace.wrong_hash & HELLO_DBC_MASK
    claims = [r for r in _hellos(trace.probe_rx) if int(r.signal("HelloDbcHash")) == wrong]
    if claims:
        return fail(name, f"CTRL_HELLO accepted the bench's wrong DBC {wrong:06x}")
    if answered:
        return fail(name, f"after a start with DBC {trace.wrong_hash:08x} the controller "
                          f"answered plant frames ({len(answered)} CTRL_COMMAND/CTRL_DIAG)")
    again = first_hello(trace.rehello_rx, trace.nonces.get("rehello"))
    if again is None or int(again.signal("HelloDbcHash")) != trace.bench_dbc_hash & HELLO_DBC_MASK:
        return fail(name, "no CTRL_HELLO with the bench's DBC for the good start after the "
                          "refused one (the session must be possible again)")
    own = first_hello(trace.probe_rx)
    extra = f"; its hello names its own DBC {int(own.signal('HelloDbcHash')):06x}" if own else ""
    return ok(name, f"start with DBC {trace.wrong_hash:08x} refused: no answer to the "
                    f"plant frames{extra}; the next good start accepted")


def _ecu_frames(trace: Trace, c: Contract) -> list[Rx]:
    return [r for r in trace.all_rx() if r.name in c.ecu_messages]


def e2e_crc(trace: Trace, c: Contract, schedule: tuple[Episode, ...]) -> CaseResult:
    name = "e2e.crc"
    frames = _ecu_frames(trace, c)
    if not frames:
        return err(name, f"no frame from the controller on {trace.bus}")
    bad = [r for r in frames if not r.crc_ok]
    per = dict(Counter(r.name for r in frames))
    if bad:
        b = bad[0]
        return fail(name, f"{len(bad)} of {len(frames)} frames with a wrong E2E CRC "
                          f"(first: {b.name} {b.data.hex(' ')})")
    return ok(name, f"{len(frames)} frames {per}: CRC-8H2F over bytes 1..7 + Data ID good")


def e2e_counter(trace: Trace, c: Contract, schedule: tuple[Episode, ...]) -> CaseResult:
    name = "e2e.counter"
    frames = [r for r in _ecu_frames(trace, c) if r.crc_ok]
    problems: list[str] = []
    judged: dict[str, int] = {}
    for msg in c.ecu_messages:
        seq = [r.data[1] & 0x0F for r in frames if r.name == msg]
        judged[msg] = len(seq)
        for a, b in zip(seq, seq[1:], strict=False):
            delta = (b - a) % 16
            if delta != 1:
                what = "repeated" if delta == 0 else f"jumped by {delta}"
                problems.append(f"{msg} counter {a} -> {b} ({what})")
    if judged.get("CTRL_COMMAND", 0) < 2:
        return err(name, f"fewer than two CRC-valid CTRL_COMMAND frames to judge ({judged})")
    if problems:
        return fail(name, first_of(problems, f"{len(problems)} breaks of +1 mod 16: "))
    return ok(name, f"alive counter +1 mod 16 per transmission in {judged}")


def _silent_end(schedule: tuple[Episode, ...]) -> set[int]:
    """Steps right after a silence, in which a dropped first demand is allowed."""
    out: set[int] = set()
    for ep in schedule:
        if ep.kind == SILENT:
            out.update(range(ep.end, ep.end + RECOVERY_STEPS))
    return out


def step_echo(trace: Trace, c: Contract, schedule: tuple[Episode, ...]) -> CaseResult:
    name = "step_echo"
    problems: list[str] = []
    excused = _silent_end(schedule)
    answered = 0
    for w in trace.windows:
        want = w.step % STEP_MODULO
        cmds, diags = w.valid("CTRL_COMMAND"), w.valid("CTRL_DIAG")
        for r, key in [(r, "CmdStep") for r in cmds] + [(r, "DiagStep") for r in diags]:
            got = int(r.signal(key))
            if got != want:
                problems.append(f"step {w.step}: {r.name}.{key} = {got}")
        if not w.demand_intact or (w.step in excused and not cmds):
            continue
        if len(cmds) != 1 or len(diags) != 1:
            problems.append(f"step {w.step}: {len(cmds)} CTRL_COMMAND, {len(diags)} CTRL_DIAG "
                            "(want one each)")
        elif diags[0].t_s < cmds[0].t_s:
            problems.append(f"step {w.step}: CTRL_DIAG before its CTRL_COMMAND")
        else:
            answered += 1
    if not trace.windows:
        return err(name, f"no step ran: {trace.aborted or 'unknown'}")
    if problems:
        return fail(name, first_of(problems))
    return ok(name, f"{answered} steps answered by one CTRL_COMMAND and one CTRL_DIAG "
                    "echoing PLANT_DEMAND.Step")


def deadline(trace: Trace, c: Contract, schedule: tuple[Episode, ...]) -> CaseResult:
    name = "deadline"
    rtt: list[float] = []
    exec_us: list[float] = []
    for w in trace.windows:
        cmd = w.command()
        if w.demand_intact and cmd is not None and w.t_demand_s is not None:
            rtt.append((cmd.t_s - w.t_demand_s) * 1000.0)
        d = w.diag()
        if d is not None:
            exec_us.append(float(d.signal("ExecTime")))
    if not rtt:
        return fail(name, f"no step answered by a usable CTRL_COMMAND on {trace.bus}")
    a = np.asarray(rtt)
    late = int((a > c.deadline_ms).sum())
    allowed = math.ceil(LATE_SHARE_MAX * a.size)
    p50, p99 = np.percentile(a, [50, 99])
    ex = f"{np.percentile(exec_us, 99) / 1000:.3f} ms" if exec_us else "n/a"
    stats = (f"round trip PLANT_DEMAND -> CTRL_COMMAND on {trace.bus} "
             f"({'realtime' if trace.realtime else 'lock-step'}): n {a.size}, p50 {p50:.2f} ms, "
             f"p99 {p99:.2f} ms, max {a.max():.2f} ms; {late} over the {c.deadline_ms:g} ms "
             f"deadline (at most {allowed} allowed); CTRL_DIAG ExecTime p99 {ex}")
    return (ok if late <= allowed else fail)(name, stats)


def command_ranges(trace: Trace, c: Contract, schedule: tuple[Episode, ...]) -> CaseResult:
    name = "command_ranges"
    frames = [r for r in _ecu_frames(trace, c) if r.crc_ok]
    bad = [r for r in frames if r.decoded is None]
    n_cmd = sum(r.name == "CTRL_COMMAND" for r in frames)
    if n_cmd == 0:
        return err(name, "no CRC-valid CTRL_COMMAND to judge")
    if bad:
        return fail(name, f"{len(bad)} of {len(frames)} CRC-valid frames outside the DBC "
                          f"(first: {bad[0].error})")
    modes = Counter(int(r.decoded.signals["ModeReq"]) for r in frames
                    if r.name == "CTRL_COMMAND" and r.decoded is not None)
    seen = ", ".join(f"{m} {c.modes.get(m, '?')} x{n}" for m, n in sorted(modes.items()))
    unnamed = sorted(m for m in modes if m not in c.modes)
    if unnamed:
        return fail(name, f"ModeReq {unnamed[0]} has no meaning in the DBC VAL_ table "
                          f"(seen: {seen})")
    gears = sorted(m for m in modes if m > 2)
    if gears and not c.fixed_gears:
        return fail(name, f"ModeReq {gears[0]} ({c.modes[gears[0]]}) commanded, but the bench "
                          f"plant runs without fixed gears (seen: {seen})")
    return ok(name, f"{len(frames)} CRC-valid frames ({n_cmd} CTRL_COMMAND), every value "
                    f"inside its DBC [min|max], 8 bytes, standard id; ModeReq seen: {seen}")


def shutdown(trace: Trace, c: Contract, schedule: tuple[Episode, ...]) -> CaseResult:
    name = "shutdown"
    if not trace.shutdown_sent:
        return err(name, f"no shutdown was sent: {trace.aborted or 'unknown'}")
    answered = [r for r in trace.shutdown_rx if is_answer(r)]
    if answered:
        return fail(name, f"{len(answered)} CTRL_COMMAND/CTRL_DIAG after BENCH_CONTROL "
                          "shutdown")
    line = "no answer to plant frames after BENCH_CONTROL shutdown"
    if trace.exit_known:
        code = trace.exit_code
        if code != 0:
            how = "still runs" if code is None else f"exited with code {code}"
            return fail(name, f"{line}, but the process {how}")
        line += "; the process exited with code 0"
    return ok(name, line)


CASES: tuple[Callable[[Trace, Contract, tuple[Episode, ...]], CaseResult], ...] = (
    handshake_hello,
    handshake_nonce,
    wrong_dbc_refused,
    unknown_version_refused,
    e2e_crc,
    e2e_counter,
    step_echo,
    deadline,
    command_ranges,
    reaction_stale,
    reaction_corrupted,
    reaction_missing,
    reaction_silent,
    recovery,
    shutdown,
    *XCP_CASES,
)


def judge(trace: Trace, contract: Contract, schedule: tuple[Episode, ...]) -> list[CaseResult]:
    """Every case, in the order of CASE_NAMES."""
    out = [case(trace, contract, schedule) for case in CASES]
    assert tuple(r.name for r in out) == CASE_NAMES
    return out
