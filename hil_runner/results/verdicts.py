"""Timing verdicts: limits a CI job sets on a run's timing, judged from its summary.

The run's physics never depend on these (lock-step measures timing and judges it);
a broken limit changes only the exit code (3) and the JUnit report. The same
:func:`judge` serves ``hil-run cycle/paper --max-...`` at the end of a run and
``hil-run timing RUN_DIR`` on a finished run folder.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from ..errors import RunnerError

#: (field, CLI option, summary ``timing`` key, what the number is, unit)
LIMITS: tuple[tuple[str, str, str, str, str], ...] = (
    ("max_misses", "--max-misses", "misses", "deadline misses", ""),
    ("max_held", "--max-held", "commands_held", "commands lost (held)", ""),
    ("max_exec_p99_ms", "--max-exec-p99-ms", "exec_p99_ms", "controller exec p99", " ms"),
    ("max_exec_max_ms", "--max-exec-max-ms", "exec_max_ms", "controller exec max", " ms"),
    ("max_rtt_p99_ms", "--max-rtt-p99-ms", "rtt_p99_ms", "round trip p99", " ms"),
    ("max_rtt_max_ms", "--max-rtt-max-ms", "rtt_max_ms", "round trip max", " ms"),
    ("max_period_p99_ms", "--max-period-p99-ms", "period_p99_ms", "realtime step period p99",
     " ms"),
    ("max_lateness_ms", "--max-lateness-ms", "lateness_max_ms", "realtime lateness max", " ms"),
)


#: limits that count steps (integers); the others are milliseconds
INT_LIMITS = frozenset({"max_misses", "max_held"})


class LimitError(RunnerError, ValueError):
    """A limit that is not a finite number >= 0 (one line, names the option)."""


@dataclass(frozen=True)
class TimingLimits:
    """Upper bounds on a run's timing; ``None`` = not checked."""

    max_misses: int | None = None
    max_held: int | None = None
    max_exec_p99_ms: float | None = None
    max_exec_max_ms: float | None = None
    max_rtt_p99_ms: float | None = None
    max_rtt_max_ms: float | None = None
    max_period_p99_ms: float | None = None
    max_lateness_ms: float | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if v is not None and not (math.isfinite(v) and v >= 0):
                raise LimitError(f"{_option(f.name)} {v!r}: expected a number >= 0")

    @property
    def empty(self) -> bool:
        return all(getattr(self, f.name) is None for f in fields(self))

    @classmethod
    def from_args(cls, args: Any) -> TimingLimits:
        """From an argparse namespace carrying the ``--max-...`` options (missing = None)."""
        return cls(**{f.name: getattr(args, f.name, None) for f in fields(cls)})

    def as_dict(self) -> dict[str, float | int]:
        return {f.name: v for f in fields(self) if (v := getattr(self, f.name)) is not None}


@dataclass(frozen=True)
class Verdict:
    run: str  #: run name, e.g. ftp75_rb
    option: str  #: e.g. --max-misses
    what: str
    limit: float
    measured: float | None  #: None: the run does not measure it (e.g. rtt offline)
    unit: str = ""

    @property
    def status(self) -> str:
        """``pass``, ``fail`` or ``skip`` (not measured on this run)."""
        if self.measured is None:
            return "skip"
        return "pass" if self.measured <= self.limit else "fail"

    def line(self, where: str = "") -> str:
        """One line: the limit, the measured value and the run."""
        at = f" ({where})" if where else ""
        if self.measured is None:
            return (
                f"{self.option} {_num(self.limit)}: {self.what} not measured in run "
                f"{self.run}{at}"
            )
        verb = "broken" if self.status == "fail" else "met"
        return (
            f"timing limit {verb}: {self.option} {_num(self.limit)}{self.unit}, measured "
            f"{self.what} {_num(self.measured)}{self.unit} in run {self.run}{at}"
        )


def judge(run: str, summary: Mapping[str, Any], limits: TimingLimits) -> list[Verdict]:
    """One verdict per set limit, from a run summary's ``timing`` section (run.json)."""
    timing = summary.get("timing") or {}
    out = []
    for name, option, key, what, unit in LIMITS:
        limit = getattr(limits, name)
        if limit is None:
            continue
        raw = timing.get(key)
        measured = None if raw is None else float(raw)
        out.append(Verdict(run, option, what, float(limit), measured, unit))
    return out


def broken(verdicts: list[Verdict]) -> list[Verdict]:
    return [v for v in verdicts if v.status == "fail"]


def _option(field_name: str) -> str:
    return next(o for f, o, *_ in LIMITS if f == field_name)


def _num(x: float) -> str:
    return f"{x:.0f}" if float(x).is_integer() else f"{x:.3g}"
