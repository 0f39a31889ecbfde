"""A controller the runner did not start: a real ECU, a firmware build, a hand-started process.

The runner opens the bus, announces the session and waits a bounded time for the hello
(:func:`~hil_runner.loop.handshake.start_session`); from then on a run is the same as with a
spawned controller. What differs is what the runner can know: no process to watch, kill
or measure (faults ``kill``/``freeze``, peak RSS and controller.log are absent), and the
calibration is the ECU's own.

Calibration rule: a real ECU carries its own calibration, so by default a
HelloCalibrationHash other than the bench's is recorded (``controller.calibration_match:
false`` in the summary) and printed, not refused; ``expect_calibration_hash`` (the CLI's
``--expect-calibration-hash HEX``) makes anything else an error, e.g. for an ECU flashed
with the output of ``hil-run calibrate``. The strategy is the one the hello announces; a
run that names another strategy is refused (its offline twin would be a different run).
A third-party strategy announces id 5 (DBC: "other") and its runs are labelled ``other``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import can

from controller.carcontroller import OTHER_ID, STRATEGY_IDS
from dbc.codec import Codec

from ..errors import ControllerStartError
from .guard import SessionStart
from .handshake import Hello, Record, send_shutdown, start_session

#: the runner's names of the HelloStrategyId values a run can be labelled with
STRATEGY_NAMES = {**{v: k for k, v in STRATEGY_IDS.items()}, OTHER_ID: "other"}


def strategy_of(hello: Hello) -> str | None:
    """The runner's name of the strategy a hello announces (None: not one the bench knows)."""
    name = STRATEGY_NAMES.get(hello.strategy_id)
    return None if name in (None, "safe") else name


@dataclass
class ExternalController:
    hello_timeout_s: float = 10.0
    expect_calibration_hash: int | None = None  #: low 16 bits that must match (None: record)
    hellos: list[Hello] = field(default_factory=list)
    session: SessionStart | None = None  #: the current session's, for the run's guard
    needs_xcp: bool = False  #: the run calibrates it over XCP (--xcp-set): its hello must say XCP

    def begin(self, bus: can.BusABC, codec: Codec, dbc_hash: int, *, label: str,
              strategy: str | None, calibration_hash: int, record: Record | None = None
              ) -> Hello:
        """Start a session; refuse a hello whose strategy or (if asked) calibration differ."""
        hello, self.session = start_session(bus, codec, dbc_hash, label=label,
                                            timeout_s=self.hello_timeout_s, record=record)
        runs = strategy_of(hello)
        if runs is None:
            raise ControllerStartError(
                f"the external controller on {label} announces strategy id {hello.strategy_id}, "
                f"which the bench does not know ({dict(STRATEGY_NAMES)})"
            )
        if strategy is not None and strategy != runs:
            raise ControllerStartError(
                f"the external controller on {label} runs {runs} (CTRL_HELLO strategy id "
                f"{hello.strategy_id}), the run asks for {strategy}"
            )
        want = self.expect_calibration_hash
        if want is not None and hello.calibration_hash != want & 0xFFFF:
            raise ControllerStartError(
                f"the external controller on {label} carries calibration "
                f"{hello.calibration_hash:04x}, expected {want & 0xFFFF:04x} "
                "(--expect-calibration-hash)"
            )
        if self.needs_xcp and not hello.xcp:
            raise ControllerStartError(
                f"the external controller on {label} announces no XCP (CTRL_HELLO.HelloXcp "
                "= 0); --xcp-set needs an ECU that serves it (start it with its --xcp)"
            )
        self.hellos.append(hello)
        return hello

    def end(self, bus: can.BusABC, codec: Codec, dbc_hash: int,
            record: Record | None = None) -> None:
        """The session is over (the ECU stays up; ``python -m controller`` exits unless --serve)."""
        send_shutdown(bus, codec, dbc_hash, record,
                      self.session.nonce if self.session is not None else 0)

    def summary(self, bench_calibration_hash: int) -> dict[str, Any]:
        """The summary's ``controller`` section: what the ECU said, what the runner cannot see."""
        h = self.hellos[-1] if self.hellos else None
        out: dict[str, Any] = {
            "kind": "external",
            "started_by_runner": False,
            "peak_rss_mb": None,
            "log": None,
            "absent": "peak RSS and controller.log: the runner did not start this controller",
            "calibration_rule": "the ECU's own; recorded, refused only with "
            "--expect-calibration-hash",
        }
        if h is not None:
            out.update({
                "strategy_id": h.strategy_id,
                "strategy": strategy_of(h),
                "dbc_hash": f"{h.dbc_hash:06x}",  # the low 24 bits the hello carries
                "calibration_hash": f"{h.calibration_hash:04x}",
                "calibration_match": h.calibration_hash == bench_calibration_hash & 0xFFFF,
                "xcp": h.xcp,
            })
        return out
