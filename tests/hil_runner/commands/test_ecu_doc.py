"""docs/ecu.md: the generated blocks are in sync and the hand-written text names what it must."""

from __future__ import annotations

import re

import can
import pytest

from dbc.codec import Codec
from hil_runner.commands.conformance import ecu_doc
from hil_runner.commands.conformance.verdict import CASE_NAMES

CODEC = Codec()


def test_generated_blocks_are_in_sync() -> None:
    text = ecu_doc.PAGE.read_text()
    assert ecu_doc.render(text, CODEC) == text, (
        "docs/ecu.md is stale: run python -m hil_runner.commands.conformance.ecu_doc")
    assert sorted(ecu_doc.block_names(text)) == sorted(ecu_doc.BLOCKS)


def test_render_keeps_hand_written_text_and_fills_blocks() -> None:
    page = ("# Title\nmine\n<!-- BEGIN GENERATED: values -->\nold\n<!-- END GENERATED -->\n"
            "## Porting to an MCU\nalso mine\n")
    out = ecu_doc.render(page, CODEC)
    assert out.startswith("# Title\nmine\n") and out.endswith("## Porting to an MCU\nalso mine\n")
    assert "old" not in out and "| CTRL_DIAG.StrategyId | 3 | safe fallback |" in out
    with pytest.raises(KeyError, match="unknown generated block 'nope'"):
        ecu_doc.render("<!-- BEGIN GENERATED: nope -->\n<!-- END GENERATED -->", CODEC)


def test_worked_example_frames_decode_back() -> None:
    text = ecu_doc.PAGE.read_text()
    for name, signals, counter in ecu_doc.EXAMPLES:
        line = next(ln for ln in text.splitlines() if ln.startswith(f"- **{name}**"))
        frame = re.findall(r"frame `([0-9a-f ]+)`", line)[0]
        msg = can.Message(arbitration_id=CODEC.frame_id(name), data=bytes.fromhex(frame),
                          is_extended_id=False)
        d = CODEC.decode(msg)
        assert d.counter == counter and d.signals == pytest.approx(signals)


def test_page_covers_every_message_case_and_the_sequence_diagram() -> None:
    text = ecu_doc.PAGE.read_text()
    diagram = text.split("```mermaid", 1)[1].split("```", 1)[0]
    assert "sequenceDiagram" in diagram
    for name in CODEC.message_names:
        assert name in diagram, name
    for case in CASE_NAMES:
        assert f"`{case}`" in text, case
