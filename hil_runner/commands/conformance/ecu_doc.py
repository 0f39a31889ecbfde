"""The generated parts of docs/ecu.md: from the DBC, the node constants and the suite itself.

``python -m hil_runner.commands.conformance.ecu_doc`` rewrites every block between
``<!-- BEGIN GENERATED: name -->`` and ``<!-- END GENERATED -->`` in docs/ecu.md and
leaves the hand-written text around them alone; ``--check`` only says whether the page
is in sync (tests/hil_runner/commands/test_ecu_doc.py runs the same check).
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable
from pathlib import Path

from controller.node import HOLD_STEPS
from dbc import doc
from dbc.codec import Codec
from dbc.e2e import DEFAULT_MAX_DELTA_COUNTER
from dbc.meanings import bit_meanings, value_meanings
from plant.node import COMMAND_HOLD_STEPS

from ...loop.spec import RunSpec
from .schedule import RECOVERY_STEPS, default_schedule, total_steps
from .tester import WRONG_NONCE_GIVE_UP, ConformanceConfig
from .verdict import CASE_TEXT, LATE_SHARE_MAX, SAFE_COMMAND

PAGE = Path(__file__).resolve().parents[3] / "docs" / "ecu.md"
_BLOCK = re.compile(
    r"(<!-- BEGIN GENERATED: (?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- END GENERATED -->)",
    re.DOTALL,
)

#: The worked examples: message, payload, counter.
EXAMPLES = (
    ("BENCH_CONTROL", {"BenchCommand": 1, "BenchDbcHash": 0x12345678,
                       "BenchProtocolVersion": 2, "BenchSessionNonce": 0xA7}, 3),
    ("CTRL_HELLO", {"HelloStrategyId": 2, "HelloXcp": 1, "HelloDbcHash": 0x345678,
                    "HelloSessionNonce": 0xA7, "HelloCalibrationHash": 0xBEEF}, 0),
    ("CTRL_COMMAND", {"EngineOnReq": 1, "ModeReq": 2, "CmdStep": 1234, "EngSpeedReq": 1500.0,
                      "EngTorqueReq": 120.5}, 7),
    ("CTRL_DIAG", {"StrategyId": 3, "DiagStep": 1234, "ExecTime": 850, "OverrunCount": 0,
                   "FaultFlags": 0x09}, 7),
)


def values_block(codec: Codec) -> str:
    rows = ["| signal | value | meaning |", "|---|---|---|"]
    for msg, sig in (("BENCH_CONTROL", "BenchCommand"),
                     ("BENCH_CONTROL", "BenchProtocolVersion"),
                     ("CTRL_HELLO", "HelloStrategyId"), ("CTRL_HELLO", "HelloXcp"),
                     ("CTRL_DIAG", "StrategyId")):
        for v, m in value_meanings(codec, msg, sig).items():
            rows.append(f"| {msg}.{sig} | {v} | {m} |")
    for b, m in bit_meanings(codec, "CTRL_DIAG", "FaultFlags").items():
        rows.append(f"| CTRL_DIAG.FaultFlags | bit {b} (0x{1 << b:02x}) | {m} |")
    return "\n".join(rows)


def examples_block(codec: Codec) -> str:
    out: list[str] = []
    for name, signals, counter in EXAMPLES:
        msg = codec.encode(name, signals, counter=counter)
        data = bytes(msg.data)
        raws = []
        for s in codec.signals(name):
            raw = round((signals[s.name] - s.offset) / s.scale) & ((1 << s.length) - 1)
            v = signals[s.name]
            shown = str(v) if isinstance(v, int) else f"{v:g}"
            raws.append(f"{s.name} {shown} -> raw {raw} (0x{raw:X})")
        did = codec.data_id_list(name)[counter]
        out.append(
            f"- **{name}** (0x{codec.frame_id(name):03X}), counter {counter}: "
            + "; ".join(raws)
            + f". Bytes 1..7 = `{data[1:].hex(' ')}`, DataIDList[{counter}] = 0x{did:02x}, "
            f"CRC-8H2F(`{data[1:].hex(' ')} {did:02x}`) = 0x{data[0]:02x}: frame "
            f"`{data.hex(' ')}`."
        )
    return "\n".join(out)


def timing_block(codec: Codec) -> str:
    cfg = ConformanceConfig()
    period = codec.cycle_time_s("PLANT_DEMAND") or 0.1
    safe = ", ".join(f"{k} {v:g}" for k, v in SAFE_COMMAND.items())
    rows = [
        "| what | value | source |",
        "|---|---|---|",
        f"| control period | {period * 1000:g} ms | DBC GenMsgCycleTime of PLANT_DEMAND |",
        f"| deadline (PLANT_DEMAND sent -> CTRL_COMMAND received) | {cfg.deadline_ms:g} ms "
        "default | `--deadline-ms` |",
        f"| late answers the conformance suite tolerates | {LATE_SHARE_MAX:.0%} of the steps "
        "(rounded up) | `deadline` case |",
        f"| lock-step: plant's wait for a command (liveness timeout) | "
        f"{RunSpec.liveness_timeout_ms:g} ms default | `--liveness-timeout-ms` |",
        f"| ECU: longest hold of stale plant data | {HOLD_STEPS} steps in lock-step; "
        f"realtime also ({HOLD_STEPS} + 0.5) x 100 ms = {(HOLD_STEPS + 0.5) * period:g} s on "
        "your clock | \"Stale, corrupted or missing plant frames\" below |",
        f"| ECU: safe command | {safe} | = the plant's safe command |",
        f"| plant: longest hold of the last valid command | {COMMAND_HOLD_STEPS} steps, then "
        "its safe state | `plant.node.COMMAND_HOLD_STEPS` |",
        f"| E2E receiver MaxDeltaCounter | {DEFAULT_MAX_DELTA_COUNTER} | `dbc.e2e` |",
        f"| steps after a fault in which the ECU may still be degraded | {RECOVERY_STEPS} | "
        "`recovery` case |",
        f"| conformance: longest wait for a step's answer (lock-step) | {cfg.window_s:g} s "
        "(a later answer is a missing one) | `ConformanceConfig.window_s` |",
        f"| bench wait for CTRL_HELLO | {cfg.hello_timeout_s:g} s, START repeated every "
        "0.25 s | conformance, `--controller external` |",
        f"| conformance: stop waiting for an answer after | {WRONG_NONCE_GIVE_UP} hellos "
        "without the start's nonce | `handshake.nonce` case |",
    ]
    return "\n".join(rows)


def cases_block(codec: Codec) -> str:
    rows = ["| case | passes when |", "|---|---|"]
    rows += [f"| `{n}` | {t} |" for n, t in CASE_TEXT.items()]
    return "\n".join(rows)


def schedule_block(codec: Codec) -> str:
    sched = default_schedule()
    rows = ["| steps | plant does | message |", "|---|---|---|",
            f"| 0..{sched[0].start - 1} | clean | |"]
    for ep, nxt in zip(sched, [*sched[1:], None], strict=True):
        rows.append(f"| {ep.start}..{ep.end - 1} | {ep.kind} | {ep.message or 'all'} |")
        stop = nxt.start if nxt is not None else total_steps(sched)
        rows.append(f"| {ep.end}..{stop - 1} | clean (recovery) | |")
    return "\n".join(rows)


BLOCKS: dict[str, Callable[[Codec], str]] = {
    "messages": doc.message_table,
    "signals": doc.signal_table,
    "data-ids": doc.data_id_table,
    "values": values_block,
    "examples": examples_block,
    "timing": timing_block,
    "cases": cases_block,
    "schedule": schedule_block,
}


def render(text: str, codec: Codec) -> str:
    """``text`` with every generated block rewritten; an unknown block name is an error."""

    def one(m: re.Match[str]) -> str:
        name = m.group("name")
        if name not in BLOCKS:
            raise KeyError(f"docs/ecu.md: unknown generated block {name!r}; known: "
                           f"{', '.join(BLOCKS)}")
        return f"{m.group(1)}{BLOCKS[name](codec)}\n{m.group(4)}"

    return _BLOCK.sub(one, text)


def block_names(text: str) -> list[str]:
    return [m.group("name") for m in _BLOCK.finditer(text)]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil_runner.commands.conformance.ecu_doc")
    p.add_argument("--check", action="store_true", help="only report whether it is in sync")
    p.add_argument("--page", type=Path, default=PAGE)
    a = p.parse_args(argv)
    text = a.page.read_text(encoding="utf-8")
    new = render(text, Codec())
    if a.check:
        if new != text:
            print(f"{a.page}: generated blocks are stale; run python -m "
                  "hil_runner.commands.conformance.ecu_doc", file=sys.stderr)
            return 1
        return 0
    if new != text:
        a.page.write_text(new, encoding="utf-8")
        print(f"rewrote {a.page}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
