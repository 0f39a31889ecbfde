"""What the DBC's comments say coded values mean (strategy ids, fault-flag bits).

The DBC has no value tables; the meanings live in the signal comments
(``1 = rule-based, 2 = ECMS``; ``Bit 0 plant data stale, bit 1 ...``). Reading them
from there keeps one source: docs/ecu.md and the conformance suite both use these,
and a strategy added to the DBC comment is known to both without code changes.
"""

from __future__ import annotations

import re

from .codec import Codec
from .errors import DbcFileError

_VALUE = re.compile(r"(\d+)\s*=\s*([^,.;]+)")
_BIT = re.compile(r"\bbit\s+(\d+)\s+([^,.;]+)", re.IGNORECASE)


def _comment(codec: Codec, message: str, signal: str) -> str:
    for s in codec.db.get_message_by_name(message).signals:
        if s.name == signal:
            return str(s.comment or "")
    raise DbcFileError(codec.db, f"{message}.{signal} not in the DBC")


def value_meanings(codec: Codec, message: str, signal: str) -> dict[int, str]:
    """``{value: meaning}`` from a comment like ``... : 1 = rule-based, 2 = ECMS.``"""
    return {int(v): m.strip() for v, m in _VALUE.findall(_comment(codec, message, signal))}


def bit_meanings(codec: Codec, message: str, signal: str) -> dict[int, str]:
    """``{bit: meaning}`` from a comment like ``Bit 0 plant data stale, bit 1 ...``."""
    return {int(b): m.strip() for b, m in _BIT.findall(_comment(codec, message, signal))}


def find_value(meanings: dict[int, str], word: str) -> int:
    """The one value whose meaning contains ``word`` (case-insensitive)."""
    hits = [v for v, m in meanings.items() if word.lower() in m.lower()]
    if len(hits) != 1:
        raise DbcFileError("DBC", f"expected one meaning containing {word!r}, got {meanings}")
    return hits[0]
