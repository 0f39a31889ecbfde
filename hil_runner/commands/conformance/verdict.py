"""What a conformance case returns, and the contract it judges against (from the DBC)."""

from __future__ import annotations

from dataclasses import dataclass, field

from controller.node import HOLD_STEPS
from dbc.codec import Codec
from dbc.meanings import bit_meanings, find_value, value_meanings

from .schedule import Episode
from .trace import Rx, Trace, Window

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
    "handshake.nonce": "every BENCH_CONTROL start is answered by CTRL_HELLO echoing its "
    "BenchSessionNonce, at most once per start sent, never with an older start's nonce after "
    "a newer one was answered, and no start-up hello (nonce 0) after an answer",
    "handshake.wrong_dbc_refused": "after a start with a wrong DBC hash the ECU answers no "
    "plant frame and its hello never claims that hash; the next good start is accepted",
    "handshake.unknown_version": "after a start with an unknown BenchProtocolVersion the ECU "
    "answers no plant frame, and a hello it sends for that start has strategy id 0 (refused)",
    "e2e.crc": "every frame the ECU sends carries the Profile 2 CRC over bytes 1..7 and "
    "the message's Data ID",
    "e2e.counter": "each message's alive counter goes +1 mod 16 per transmission (no "
    "repeat, no jump)",
    "step_echo": "every intact step is answered by exactly one CTRL_COMMAND (CmdStep = Step) "
    "and then one CTRL_DIAG (DiagStep = Step), and nothing echoes another step",
    "deadline": "round trip PLANT_DEMAND -> CTRL_COMMAND within the deadline for at least "
    "99 % of the answered steps (p50, p99, max reported)",
    "command_ranges": "every CRC-valid frame the ECU sends decodes inside the DBC "
    "[min|max] of each signal, 8 bytes, standard id; every ModeReq is a value of its VAL_ "
    "table, and a fixed gear (3-6) only when the bench plant has them",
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
    "xcp.connect": "an ECU whose hello announces XCP (CTRL_HELLO.HelloXcp = 1) answers XCP "
    "CONNECT on XCP_CMD: MAX_CTO and MAX_DTO 8, the DAQ resource (HelloXcp = 0: all four "
    "XCP cases are SKIP and say so)",
    "xcp.upload": "UPLOAD of `tables.batt_voc` at its A2L address equals the calibration "
    "file's raw values",
    "xcp.daq": "a dynamic DAQ list on event 0 (the control step) gives one sample per "
    "answered step, in order",
    "xcp.download": "a DOWNLOAD of `limits.mg_speed_max_rpm` between steps k and k+1 changes "
    "the measured calibration CRC from step k+1 on, once",
}
CASE_NAMES = tuple(CASE_TEXT)


@dataclass(frozen=True)
class CaseResult:
    name: str
    passed: bool
    line: str  #: one line: the verdict and its evidence
    error: bool = False  #: could not be judged (no evidence), which is not a pass either
    output: str = ""  #: measured figures (JUnit system-out)
    skipped: bool = False  #: not applicable to this ECU (passed, and the line says why)

    def text(self) -> str:
        tag = "SKIP" if self.skipped else (
            "PASS" if self.passed else ("ERROR" if self.error else "FAIL"))
        return f"{tag} {self.name}: {self.line}"


@dataclass(frozen=True)
class Contract:
    """What the DBC and docs/ecu.md require, read from the DBC where it says it."""

    ecu_messages: tuple[str, ...]  #: messages the controller sends (DBC sender ECU)
    strategies: dict[int, str]  #: CTRL_HELLO.HelloStrategyId meanings of a session taken
    diag_strategies: dict[int, str]  #: CTRL_DIAG.StrategyId meanings
    safe_id: int
    bit_stale: int
    bit_crc: int
    bit_counter: int
    bit_fallback: int
    deadline_ms: float
    refused_id: int = 0  #: CTRL_HELLO.HelloStrategyId of a refusal
    hold_steps: int = HOLD_STEPS
    #: CTRL_COMMAND.ModeReq meanings (1-2 eCVT, 3-6 fixed gears FG1-FG4)
    modes: dict[int, str] = field(default_factory=dict)
    #: the bench plant has its fixed gears (plant option fixed_gears): ModeReq 3-6 allowed
    fixed_gears: bool = False

    @classmethod
    def from_codec(cls, codec: Codec, deadline_ms: float) -> Contract:
        diag = value_meanings(codec, "CTRL_DIAG", "StrategyId")
        bits = bit_meanings(codec, "CTRL_DIAG", "FaultFlags")
        senders = [
            n for n in codec.message_names if "ECU" in codec.db.get_message_by_name(n).senders
        ]
        hello = value_meanings(codec, "CTRL_HELLO", "HelloStrategyId")
        refused = find_value(hello, "refused")
        return cls(
            ecu_messages=tuple(sorted(senders, key=codec.frame_id)),
            strategies={k: v for k, v in hello.items() if k != refused},
            refused_id=refused,
            diag_strategies=diag,
            safe_id=find_value(diag, "safe"),
            bit_stale=1 << find_value(bits, "stale"),
            bit_crc=1 << find_value(bits, "CRC"),
            bit_counter=1 << find_value(bits, "counter"),
            bit_fallback=1 << find_value(bits, "fallback"),
            deadline_ms=deadline_ms,
            modes=_choices(codec, "CTRL_COMMAND", "ModeReq"),
        )


def _choices(codec: Codec, message: str, signal: str) -> dict[int, str]:
    """``{value: name}`` of a signal's VAL_ table in the DBC."""
    sig = codec.db.get_message_by_name(message).get_signal_by_name(signal)
    return {int(v): str(n) for v, n in (sig.choices or {}).items()}


def ok(name: str, line: str, output: str = "") -> CaseResult:
    return CaseResult(name, True, line, output=output)


def fail(name: str, line: str, output: str = "") -> CaseResult:
    return CaseResult(name, False, line, output=output)


def err(name: str, line: str) -> CaseResult:
    return CaseResult(name, False, line, error=True)


def first_of(problems: list[str], what: str = "") -> str:
    more = f" (+{len(problems) - 1} more)" if len(problems) > 1 else ""
    return f"{what}{problems[0]}{more}"


def is_answer(r: Rx | None) -> bool:
    return r is not None and r.name in ("CTRL_COMMAND", "CTRL_DIAG")


def episode_windows(trace: Trace, schedule: tuple[Episode, ...], kind: str) -> list[Window] | str:
    """The windows of the ``kind`` episode, or why there are none."""
    ep = next((e for e in schedule if e.kind == kind), None)
    if ep is None:
        return f"the schedule has no {kind} episode"
    ws = [w for w in trace.windows if ep.start <= w.step < ep.end]
    if len(ws) < ep.steps:
        why = trace.aborted or "no windows recorded"
        return f"the schedule stopped before the {kind} episode ended: {why}"
    return ws


def strategy_name(c: Contract, sid: int) -> str:
    return c.diag_strategies.get(sid, f"unknown id {sid}")


def is_safe_command(cmd: Rx) -> bool:
    return all(float(cmd.signal(k)) == v for k, v in SAFE_COMMAND.items())

