"""docs/can.md stays in sync with the DBC and the code."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from dbc import doc, load_database
from dbc.codec import Codec

PAGE = Path(__file__).resolve().parents[2] / "docs" / "can.md"
CODEC = Codec(load_database())


@pytest.mark.parametrize(
    "block", [doc.message_table, doc.signal_table, doc.data_id_table, doc.bus_load_table]
)
def test_generated_tables_are_on_the_page(block: Callable[[Codec], str]) -> None:
    text = PAGE.read_text()
    assert block(CODEC) in text, f"docs/can.md is stale: rerun python -m dbc.doc ({block})"


def test_worked_example_frame() -> None:
    msg = CODEC.encode("PLANT_DEMAND", {"Step": 1234, "OutTorqueReq": 250.5, "OutSpeed": 42.0},
                       counter=5)
    assert msg.data.hex(" ") == "e7 05 d2 04 c9 09 48 03"
    assert "`e7 05 d2 04 c9 09 48 03`" in PAGE.read_text()


def test_bus_load_figure_on_the_page() -> None:
    assert "bus load 1.62 % worst case" in PAGE.read_text()
