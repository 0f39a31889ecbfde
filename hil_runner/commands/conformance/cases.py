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
from dataclasses import dataclass

import numpy as np

from controller.node import HOLD_STEPS
from dbc.codec import Codec
from dbc.meanings import bit_meanings, find_value, value_meanings

from .schedule import (
    CORRUPTED,
    CORRUPTED_DEMAND,
    MISSING,
    RECOVERY_STEPS,
    SILENT,
    STALE,
    Episode,
)
from .trace import Rx, Trace, Window, first_hello

STEP_MODULO = 1 << 16
#: Share of answered steps that may come back later than the deadline (noise on a shared
#: host); a controller that is late by design exceeds it at once.
LATE_SHARE_MAX = 0.01
#: The safe strategy's command (docs/ecu.md), as the plant's own safe command.
SAFE_COMMAND = {"EngineOnReq": 0, "ModeReq": 1, "EngSpeedReq": 0.0, "EngTorqueReq": 0.0}
#: Every case, in order, with what it requires (docs/ecu.md generates its table from this).
CASE_TEXT = {
    "handshake.hello": "BENCH_CONTROL start with the bench's DBC hash is answered by a "
    "CTRL_HELLO naming the same DBC hash and a strategy id the DBC lists",
    "handshake.wrong_dbc_refused": "after a start with a wrong DBC hash the ECU answers no "
    "plant frame and its hello never claims that hash; the next good start is accepted",
    "e2e.crc": "every frame the ECU sends carries the Profile 2 CRC over bytes 1..7 and "
    "the message's Data ID",
    "e2e.counter": "each message's alive counter goes +1 mod 16 per transmission (no "
    "repeat, no jump)",
    "step_echo": "every intact step is answered by exactly one CTRL_COMMAND (CmdStep = Step) "
    "and then one CTRL_DIAG (DiagStep = Step), and nothing echoes another step",
    "deadline": "round trip PLANT_DEMAND -> CTRL_COMMAND within the deadline for at least "
    "99 % of the answered steps (p50, p99, max reported)",
    "command_ranges": "every CRC-valid frame the ECU sends decodes inside the DBC "
    "[min|max] of each signal, 8 bytes, standard id",
    "reaction.stale_frame": "a state message repeating its last frame (old counter): held "
    "with FaultFlags stale + counter errors, then the safe strategy by the 4th step",
    "reaction.corrupted_frame": "a state message with a bad CRC: held with FaultFlags stale "
    "+ CRC errors, then the safe strategy by the 4th step; a PLANT_DEMAND with a bad CRC "
    "gets no command",
    "reaction.missing_frame": "a state message not sent: held with FaultFlags stale, then "
    "the safe strategy by the 4th step",
    "reaction.silent_plant": "no plant frame for 1 s: no command without a demand (or only "
    "the flagged safe command)",
    "recovery": "after each fault the ECU is back on its strategy with the stale and "
    "fallback flags clear within 2 steps, and stays there",
    "shutdown": "after BENCH_CONTROL shutdown no plant frame is answered (a spawned "
    "controller also exits with code 0)",
}
CASE_NAMES = tuple(CASE_TEXT)


@dataclass(frozen=True)
class CaseResult:
    name: str
    passed: bool
    line: str  #: one line: the verdict and its evidence
    error: bool = False  #: could not be judged (no evidence), which is not a pass either
    output: str = ""  #: measured figures (JUnit system-out)

    def text(self) -> str:
        tag = "PASS" if self.passed else ("ERROR" if self.error else "FAIL")
        return f"{tag} {self.name}: {self.line}"


@dataclass(frozen=True)
class Contract:
    """What the DBC and docs/ecu.md require, read from the DBC where it says it."""

    ecu_messages: tuple[str, ...]  #: messages the controller sends (DBC sender ECU)
    strategies: dict[int, str]  #: CTRL_HELLO.HelloStrategyId meanings
    diag_strategies: dict[int, str]  #: CTRL_DIAG.StrategyId meanings
    safe_id: int
    bit_stale: int
    bit_crc: int
    bit_counter: int
    bit_fallback: int
    deadline_ms: float
    hold_steps: int = HOLD_STEPS

    @classmethod
    def from_codec(cls, codec: Codec, deadline_ms: float) -> Contract:
        diag = value_meanings(codec, "CTRL_DIAG", "StrategyId")
        bits = bit_meanings(codec, "CTRL_DIAG", "FaultFlags")
        senders = [
            n for n in codec.message_names if "ECU" in codec.db.get_message_by_name(n).senders
        ]
        return cls(
            ecu_messages=tuple(sorted(senders, key=codec.frame_id)),
            strategies=value_meanings(codec, "CTRL_HELLO", "HelloStrategyId"),
            diag_strategies=diag,
            safe_id=find_value(diag, "safe"),
            bit_stale=1 << find_value(bits, "stale"),
            bit_crc=1 << find_value(bits, "CRC"),
            bit_counter=1 << find_value(bits, "counter"),
            bit_fallback=1 << find_value(bits, "fallback"),
            deadline_ms=deadline_ms,
        )


def _ok(name: str, line: str, output: str = "") -> CaseResult:
    return CaseResult(name, True, line, output=output)


def _fail(name: str, line: str, output: str = "") -> CaseResult:
    return CaseResult(name, False, line, output=output)


def _error(name: str, line: str) -> CaseResult:
    return CaseResult(name, False, line, error=True)


def _first(problems: list[str], what: str = "") -> str:
    more = f" (+{len(problems) - 1} more)" if len(problems) > 1 else ""
    return f"{what}{problems[0]}{more}"


def _answers(r: Rx | None) -> bool:
    return r is not None and r.name in ("CTRL_COMMAND", "CTRL_DIAG")


def _episode(trace: Trace, schedule: tuple[Episode, ...], kind: str) -> list[Window] | str:
    """The windows of the ``kind`` episode, or why there are none."""
    ep = next((e for e in schedule if e.kind == kind), None)
    if ep is None:
        return f"the schedule has no {kind} episode"
    ws = [w for w in trace.windows if ep.start <= w.step < ep.end]
    if len(ws) < ep.steps:
        why = trace.aborted or "no windows recorded"
        return f"the schedule stopped before the {kind} episode ended: {why}"
    return ws


def _strategy_name(c: Contract, sid: int) -> str:
    return c.diag_strategies.get(sid, f"unknown id {sid}")


def _is_safe_command(cmd: Rx) -> bool:
    return all(float(cmd.signal(k)) == v for k, v in SAFE_COMMAND.items())


def handshake_hello(trace: Trace, c: Contract, schedule: tuple[Episode, ...]) -> CaseResult:
    name = "handshake.hello"
    h = trace.hello()
    if h is None:
        heard = Counter(r.name for r in trace.hello_rx)
        return _fail(
            name,
            f"no valid CTRL_HELLO within {trace.hello_timeout_s:g} s of BENCH_CONTROL start "
            f"(DBC {trace.bench_dbc_hash:08x}) on {trace.bus}; heard "
            f"{dict(heard) or 'nothing'}",
        )
    dbc = int(h.signal("HelloDbcHash"))
    sid = int(h.signal("HelloStrategyId"))
    cal = int(h.signal("HelloCalibrationHash"))
    if dbc != trace.bench_dbc_hash:
        return _fail(name, f"CTRL_HELLO names DBC {dbc:08x}, the bench runs "
                           f"{trace.bench_dbc_hash:08x}")
    if sid not in c.strategies:
        return _fail(name, f"CTRL_HELLO strategy id {sid} is none of the DBC's "
                           f"{c.strategies}")
    return _ok(name, f"CTRL_HELLO: strategy {sid} ({c.strategies[sid]}), DBC {dbc:08x} = "
                     f"bench, calibration {cal:04x} (the ECU's own)")


def wrong_dbc_refused(trace: Trace, c: Contract, schedule: tuple[Episode, ...]) -> CaseResult:
    name = "handshake.wrong_dbc_refused"
    if not trace.probe_sent:
        return _error(name, f"the probe did not run: {trace.aborted or 'unknown'}")
    answered = [r for r in trace.probe_rx if _answers(r)]
    claims = [
        r for r in trace.probe_rx
        if r.name == "CTRL_HELLO" and r.decoded is not None
        and int(r.signal("HelloDbcHash")) == trace.wrong_hash
    ]
    if claims:
        return _fail(name, f"CTRL_HELLO accepted the bench's wrong DBC {trace.wrong_hash:08x}")
    if answered:
        return _fail(name, f"after a start with DBC {trace.wrong_hash:08x} the controller "
                           f"answered plant frames ({len(answered)} CTRL_COMMAND/CTRL_DIAG)")
    again = first_hello(trace.rehello_rx)
    if again is None or int(again.signal("HelloDbcHash")) != trace.bench_dbc_hash:
        return _fail(name, "no CTRL_HELLO with the bench's DBC for the good start after the "
                           "refused one (the session must be possible again)")
    own = first_hello(trace.probe_rx)
    extra = f"; its hello names its own DBC {int(own.signal('HelloDbcHash')):08x}" if own else ""
    return _ok(name, f"start with DBC {trace.wrong_hash:08x} refused: no answer to the "
                     f"plant frames{extra}; the next good start accepted")


def _ecu_frames(trace: Trace, c: Contract) -> list[Rx]:
    return [r for r in trace.all_rx() if r.name in c.ecu_messages]


def e2e_crc(trace: Trace, c: Contract, schedule: tuple[Episode, ...]) -> CaseResult:
    name = "e2e.crc"
    frames = _ecu_frames(trace, c)
    if not frames:
        return _error(name, f"no frame from the controller on {trace.bus}")
    bad = [r for r in frames if not r.crc_ok]
    per = dict(Counter(r.name for r in frames))
    if bad:
        b = bad[0]
        return _fail(name, f"{len(bad)} of {len(frames)} frames with a wrong E2E CRC "
                           f"(first: {b.name} {b.data.hex(' ')})")
    return _ok(name, f"{len(frames)} frames {per}: CRC-8H2F over bytes 1..7 + Data ID good")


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
        return _error(name, f"fewer than two CRC-valid CTRL_COMMAND frames to judge ({judged})")
    if problems:
        return _fail(name, _first(problems, f"{len(problems)} breaks of +1 mod 16: "))
    return _ok(name, f"alive counter +1 mod 16 per transmission in {judged}")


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
        return _error(name, f"no step ran: {trace.aborted or 'unknown'}")
    if problems:
        return _fail(name, _first(problems))
    return _ok(name, f"{answered} steps answered by one CTRL_COMMAND and one CTRL_DIAG "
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
        return _fail(name, f"no step answered by a usable CTRL_COMMAND on {trace.bus}")
    a = np.asarray(rtt)
    late = int((a > c.deadline_ms).sum())
    allowed = math.ceil(LATE_SHARE_MAX * a.size)
    p50, p99 = np.percentile(a, [50, 99])
    ex = f"{np.percentile(exec_us, 99) / 1000:.3f} ms" if exec_us else "n/a"
    stats = (f"round trip PLANT_DEMAND -> CTRL_COMMAND on {trace.bus} "
             f"({'realtime' if trace.realtime else 'lock-step'}): n {a.size}, p50 {p50:.2f} ms, "
             f"p99 {p99:.2f} ms, max {a.max():.2f} ms; {late} over the {c.deadline_ms:g} ms "
             f"deadline (at most {allowed} allowed); CTRL_DIAG ExecTime p99 {ex}")
    return (_ok if late <= allowed else _fail)(name, stats)


def command_ranges(trace: Trace, c: Contract, schedule: tuple[Episode, ...]) -> CaseResult:
    name = "command_ranges"
    frames = [r for r in _ecu_frames(trace, c) if r.crc_ok]
    bad = [r for r in frames if r.decoded is None]
    n_cmd = sum(r.name == "CTRL_COMMAND" for r in frames)
    if n_cmd == 0:
        return _error(name, "no CRC-valid CTRL_COMMAND to judge")
    if bad:
        return _fail(name, f"{len(bad)} of {len(frames)} CRC-valid frames outside the DBC "
                           f"(first: {bad[0].error})")
    return _ok(name, f"{len(frames)} CRC-valid frames ({n_cmd} CTRL_COMMAND), every value "
                     "inside its DBC [min|max], 8 bytes, standard id")


def _reaction(trace: Trace, c: Contract, schedule: tuple[Episode, ...], kind: str,
              name: str, extra_bit: int = 0) -> CaseResult:
    ws = _episode(trace, schedule, kind)
    if isinstance(ws, str):
        return _error(name, ws)
    ep = next(e for e in schedule if e.kind == kind)
    hello = trace.hello()
    normal = int(hello.signal("HelloStrategyId")) if hello is not None else None
    problems: list[str] = []
    first_safe: int | None = None
    for w in ws:
        cmd, diag = w.command(), w.diag()
        if cmd is None or diag is None:
            problems.append(f"step {w.step}: not answered (its PLANT_DEMAND was intact)")
            continue
        flags, sid = int(diag.signal("FaultFlags")), int(diag.signal("StrategyId"))
        need = c.bit_stale | extra_bit
        if flags & need != need:
            problems.append(f"step {w.step}: FaultFlags 0x{flags:02x} lacks 0x{need:02x}")
        if w.step == ep.start and sid != normal:
            problems.append(f"step {w.step}: strategy {sid} on the first stale step, "
                            f"expected the hold ({normal})")
        if sid == c.safe_id:
            first_safe = w.step if first_safe is None else first_safe
            if not flags & c.bit_fallback or not _is_safe_command(cmd):
                problems.append(f"step {w.step}: safe strategy without the fallback flag and "
                                "the safe command (engine off, mode 1, zero set-points)")
        elif first_safe is not None:
            problems.append(f"step {w.step}: left the safe strategy while data still stale")
    latest = ep.start + c.hold_steps
    if first_safe is None or first_safe > latest:
        problems.append(f"no safe strategy (StrategyId {c.safe_id}) by step {latest} "
                        f"({c.hold_steps} held steps at most)")
    if problems:
        return _fail(name, _first(problems, f"{ep.message} {kind}: "))
    held = first_safe - ep.start if first_safe is not None else 0
    return _ok(name, f"{ep.message} {kind} from step {ep.start}: held {held} steps flagged "
                     f"stale, then safe strategy {c.safe_id} flagged in CTRL_DIAG")


def reaction_stale(trace: Trace, c: Contract, schedule: tuple[Episode, ...]) -> CaseResult:
    return _reaction(trace, c, schedule, STALE, "reaction.stale_frame", c.bit_counter)


def reaction_corrupted(trace: Trace, c: Contract, schedule: tuple[Episode, ...]) -> CaseResult:
    name = "reaction.corrupted_frame"
    res = _reaction(trace, c, schedule, CORRUPTED, name, c.bit_crc)
    ws = _episode(trace, schedule, CORRUPTED_DEMAND)
    if isinstance(ws, str):
        return _error(name, ws) if res.passed else res
    answered = [w.step for w in ws if w.command() is not None]
    if answered:
        return _fail(name, f"step {answered[0]}: a command answered a PLANT_DEMAND with a "
                           "bad CRC")
    if not res.passed:
        return res
    return _ok(name, res.line + f"; no command for the corrupted PLANT_DEMAND of step "
                                f"{ws[0].step}")


def reaction_missing(trace: Trace, c: Contract, schedule: tuple[Episode, ...]) -> CaseResult:
    return _reaction(trace, c, schedule, MISSING, "reaction.missing_frame")


def reaction_silent(trace: Trace, c: Contract, schedule: tuple[Episode, ...]) -> CaseResult:
    name = "reaction.silent_plant"
    ws = _episode(trace, schedule, SILENT)
    if isinstance(ws, str):
        return _error(name, ws)
    problems: list[str] = []
    sent = 0
    for w in ws:
        for r in w.valid("CTRL_COMMAND"):
            sent += 1
            d = w.diag()
            flags = int(d.signal("FaultFlags")) if d is not None else 0
            safe = d is not None and int(d.signal("StrategyId")) == c.safe_id
            if not (safe and _is_safe_command(r) and flags & c.bit_fallback):
                problems.append(f"step {w.step}: a command without a demand that is not the "
                                "flagged safe command")
    if problems:
        return _fail(name, _first(problems))
    how = "no command without a demand" if not sent else f"{sent} safe commands, flagged"
    return _ok(name, f"plant silent {len(ws)} steps from step {ws[0].step}: {how}")


def recovery(trace: Trace, c: Contract, schedule: tuple[Episode, ...]) -> CaseResult:
    name = "recovery"
    hello = trace.hello()
    if hello is None:
        return _error(name, "no hello: the normal strategy is unknown")
    normal = int(hello.signal("HelloStrategyId"))
    problems: list[str] = []
    took: list[int] = []
    ends = [(ep, nxt.start if nxt else None)
            for ep, nxt in zip(schedule, [*schedule[1:], None], strict=True)]
    for ep, stop in ends:
        ws = [w for w in trace.windows if w.step >= ep.end and (stop is None or w.step < stop)]
        if len(ws) <= RECOVERY_STEPS:
            return _error(name, f"the schedule stopped before recovery from {ep.kind}: "
                                f"{trace.aborted or 'unknown'}")
        back: int | None = None
        for w in ws:
            d = w.diag()
            good = (
                w.command() is not None and d is not None
                and int(d.signal("StrategyId")) == normal
                and not int(d.signal("FaultFlags")) & (c.bit_stale | c.bit_fallback)
            )
            if good and back is None:
                back = w.step - ep.end
            if not good and w.step - ep.end >= RECOVERY_STEPS:
                problems.append(f"step {w.step} ({w.step - ep.end} after the {ep.kind} "
                                f"episode): not back to strategy {normal} with stale/fallback "
                                "flags clear")
                break
        took.append(back if back is not None else len(ws))
    if problems:
        return _fail(name, _first(problems))
    return _ok(name, f"back to strategy {normal} ({_strategy_name(c, normal)}), flags clear, "
                     f"after each of {len(took)} episodes within {max(took)} steps "
                     f"(at most {RECOVERY_STEPS} allowed)")


def shutdown(trace: Trace, c: Contract, schedule: tuple[Episode, ...]) -> CaseResult:
    name = "shutdown"
    if not trace.shutdown_sent:
        return _error(name, f"no shutdown was sent: {trace.aborted or 'unknown'}")
    answered = [r for r in trace.shutdown_rx if _answers(r)]
    if answered:
        return _fail(name, f"{len(answered)} CTRL_COMMAND/CTRL_DIAG after BENCH_CONTROL "
                           "shutdown")
    line = "no answer to plant frames after BENCH_CONTROL shutdown"
    if trace.exit_known:
        code = trace.exit_code
        if code != 0:
            how = "still runs" if code is None else f"exited with code {code}"
            return _fail(name, f"{line}, but the process {how}")
        line += "; the process exited with code 0"
    return _ok(name, line)


CASES: tuple[Callable[[Trace, Contract, tuple[Episode, ...]], CaseResult], ...] = (
    handshake_hello,
    wrong_dbc_refused,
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
)


def judge(trace: Trace, contract: Contract, schedule: tuple[Episode, ...]) -> list[CaseResult]:
    """Every case, in the order of CASE_NAMES."""
    out = [case(trace, contract, schedule) for case in CASES]
    assert tuple(r.name for r in out) == CASE_NAMES
    return out
