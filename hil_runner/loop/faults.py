"""Fault injection on the bench's CAN wire: a seeded layer inside the transports.

Grammar of one ``--fault SPEC`` (repeatable; docs/reliability.md)::

    SPEC   := HEAD ("," OPTION)*
    HEAD   := drop=RATE | corrupt=RATE | dup=RATE | replay=RATE | dlc=RATE
            | delay=DUR[..DUR]              fixed, or uniform random per frame
            | silence=DUR@STEP              no frame passes for DUR of bus time from STEP
            | kill@STEP | freeze@STEP | freeze=DUR@STEP     (bus runs: a controller process)
    OPTION := dir=p2c|c2p|both              plant->controller, controller->plant (default both)
            | msg=NAME                      only this DBC message (e.g. msg=PLANT_BATTERY)
            | rate=RATE                     delay only: fraction of frames delayed (default 1)
    RATE   := 0.01 | 1%                     probability per frame, 0..1
    DUR    := NUMBER ms | NUMBER s

``drop`` loses the frame; ``corrupt`` flips 1..3 bits so the E2E CRC fails; ``dup`` sends
the frame twice; ``replay`` sends an old frame of the same id (2..8 transmissions back)
before the current one; ``dlc`` truncates the frame to a wrong DLC. ``silence`` is measured
in bus time = control steps x period (so it means the same offline, lock-step and realtime).
Every decision comes from a :class:`random.Random` per direction seeded from ``--seed``, so
a run is reproducible whatever the bus timing.
"""

from __future__ import annotations

import math
import random
import re
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import can

from dbc.codec import Codec, DecodeError

from ..errors import RunnerError

P2C = "p2c"
C2P = "c2p"
DIRECTIONS = (P2C, C2P)
RATE_KINDS = ("drop", "corrupt", "dup", "replay", "dlc")
PROCESS_KINDS = ("kill", "freeze")
FRAME_KINDS = (*RATE_KINDS, "delay", "silence")
REPLAY_DEPTH = (2, 8)

GRAMMAR = (
    "drop|corrupt|dup|replay|dlc=RATE, delay=DUR[..DUR], silence=DUR@STEP, kill@STEP, "
    "freeze[=DUR]@STEP; options ,dir=p2c|c2p|both ,msg=NAME ,rate=RATE (delay)"
)


class FaultSpecError(RunnerError, ValueError):
    """A ``--fault`` spec that does not parse (one line: the spec, the problem, the grammar)."""


@dataclass(frozen=True)
class FrameFault:
    kind: str  #: drop | corrupt | dup | replay | dlc | delay | silence
    rate: float = 1.0
    directions: tuple[str, ...] = DIRECTIONS
    message: str | None = None
    delay_ms: tuple[float, float] = (0.0, 0.0)  #: delay: [lo, hi]
    start_step: int = 0  #: silence
    duration_ms: float = 0.0  #: silence

    def matches(self, direction: str, name: str | None) -> bool:
        return direction in self.directions and (self.message is None or self.message == name)


@dataclass(frozen=True)
class ProcessFault:
    kind: str  #: kill | freeze
    step: int
    duration_ms: float | None = None  #: freeze: resume (SIGCONT) after this wall time


@dataclass(frozen=True)
class FaultPlan:
    frame_faults: tuple[FrameFault, ...] = ()
    process_faults: tuple[ProcessFault, ...] = ()
    specs: tuple[str, ...] = ()
    seed: int = 0

    @property
    def empty(self) -> bool:
        return not self.frame_faults and not self.process_faults

    @property
    def has_delay(self) -> bool:
        return any(f.kind == "delay" for f in self.frame_faults)

    def process_fault_at(self, step: int) -> list[ProcessFault]:
        return [p for p in self.process_faults if p.step == step]

    @classmethod
    def parse(
        cls, specs: Iterable[str], seed: int = 0, *, message_names: Iterable[str] | None = None
    ) -> FaultPlan:
        names = set(message_names) if message_names is not None else None
        frame: list[FrameFault] = []
        proc: list[ProcessFault] = []
        texts = tuple(specs)
        for text in texts:
            f = parse_fault(text, names)
            (proc if isinstance(f, ProcessFault) else frame).append(f)  # type: ignore[arg-type]
        kills = [p.step for p in proc if p.kind == "kill"]
        if len(kills) > 1:
            raise FaultSpecError(f"--fault kill@STEP given {len(kills)} times; a process dies once")
        return cls(tuple(frame), tuple(proc), texts, seed)


_NUM = r"[0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?"
_DUR_RE = re.compile(rf"^({_NUM})\s*(ms|s)$")


def _bad(text: str, why: str) -> FaultSpecError:
    return FaultSpecError(f"bad --fault {text!r}: {why} (grammar: {GRAMMAR})")


def _rate(text: str, value: str) -> float:
    v = value.strip()
    try:
        r = float(v[:-1]) / 100.0 if v.endswith("%") else float(v)
    except ValueError:
        raise _bad(text, f"rate {value!r} is not a number like 0.01 or 1%") from None
    if not (math.isfinite(r) and 0.0 <= r <= 1.0):
        raise _bad(text, f"rate {value!r} is outside 0..1")
    return r


def _dur_ms(text: str, value: str) -> float:
    m = _DUR_RE.match(value.strip())
    if not m:
        raise _bad(text, f"duration {value!r} needs a unit, e.g. 500ms or 0.5s")
    v = float(m.group(1)) * (1.0 if m.group(2) == "ms" else 1000.0)
    if not math.isfinite(v):
        raise _bad(text, f"duration {value!r} is not finite")
    return v


def _step(text: str, value: str) -> int:
    v = value.strip()
    if not v.isdigit():
        raise _bad(text, f"step {value!r} is not a non-negative integer")
    return int(v)


def parse_fault(text: str, message_names: set[str] | None = None) -> FrameFault | ProcessFault:
    """Parse one spec (see the module docstring); raise :class:`FaultSpecError` if bad."""
    parts = [p.strip() for p in text.split(",")]
    if not parts or not parts[0]:
        raise _bad(text, "empty spec")
    head, opts = parts[0], parts[1:]
    options: dict[str, str] = {}
    for o in opts:
        if "=" not in o:
            raise _bad(text, f"option {o!r} is not key=value")
        k, v = (s.strip() for s in o.split("=", 1))
        if k not in ("dir", "msg", "rate"):
            raise _bad(text, f"unknown option {k!r}")
        if k in options:
            raise _bad(text, f"option {k!r} given twice")
        options[k] = v
    at_step: int | None = None
    if "@" in head:
        head, step_text = head.split("@", 1)
        at_step = _step(text, step_text)
    kind, _, value = head.partition("=")
    kind = kind.strip()
    if kind in PROCESS_KINDS:
        if at_step is None:
            raise _bad(text, f"{kind} needs @STEP, e.g. {kind}@300")
        if options:
            raise _bad(text, f"{kind} takes no options")
        if kind == "kill" and value:
            raise _bad(text, "kill takes no value")
        return ProcessFault(kind, at_step, _dur_ms(text, value) if value else None)
    if kind not in FRAME_KINDS:
        raise _bad(text, f"unknown fault kind {kind!r}")
    directions: tuple[str, ...] = DIRECTIONS
    if "dir" in options:
        d = options.pop("dir")
        if d == "both":
            directions = DIRECTIONS
        elif d in DIRECTIONS:
            directions = (d,)
        else:
            raise _bad(text, f"dir={d!r}; expected p2c, c2p or both")
    message = options.pop("msg", None)
    if message is not None and message_names is not None and message not in message_names:
        raise _bad(text, f"msg={message!r} is not a DBC message")
    if not value:
        raise _bad(text, f"{kind} needs a value, e.g. {kind}=" + (
            "500ms@200" if kind == "silence" else "2ms..8ms" if kind == "delay" else "0.01"))
    if kind == "silence":
        if at_step is None:
            raise _bad(text, "silence needs @STEP, e.g. silence=500ms@200")
        if options:
            raise _bad(text, f"silence takes no option {', '.join(options)}")
        return FrameFault("silence", 1.0, directions, message, start_step=at_step,
                          duration_ms=_dur_ms(text, value))
    if at_step is not None:
        raise _bad(text, f"{kind} takes no @STEP")
    if kind == "delay":
        lo_t, sep, hi_t = value.partition("..")
        lo = _dur_ms(text, lo_t)
        hi = _dur_ms(text, hi_t) if sep else lo
        if hi < lo:
            raise _bad(text, f"delay range {value!r} is reversed")
        rate = _rate(text, options.pop("rate")) if "rate" in options else 1.0
        return FrameFault("delay", rate, directions, message, delay_ms=(lo, hi))
    if options:
        raise _bad(text, f"{kind} takes no option {', '.join(options)}")
    return FrameFault(kind, _rate(text, value), directions, message)


@dataclass
class InjectorStats:
    injected: dict[str, dict[str, int]] = field(default_factory=dict)

    def count(self, kind: str, direction: str) -> None:
        d = self.injected.setdefault(kind, {P2C: 0, C2P: 0})
        d[direction] += 1

    def as_dict(self) -> dict[str, Any]:
        return {k: {**v, "total": v[P2C] + v[C2P]} for k, v in sorted(self.injected.items())}


class FaultInjector:
    """Apply a :class:`FaultPlan` to frames on the wire, one direction at a time.

    ``apply(direction, frames, step)`` returns ``[(delay_s, frame), ...]`` in wire order:
    what the receiver gets and how much later than sent. With an empty plan it returns the
    frames unchanged with delay 0.
    """

    def __init__(self, plan: FaultPlan, codec: Codec, control_period_s: float) -> None:
        self.plan = plan
        self._codec = codec
        self._dt_s = control_period_s
        self._rng = {d: random.Random(f"{plan.seed}:{d}") for d in DIRECTIONS}
        self._history: dict[tuple[str, int], deque[can.Message]] = {}
        self.stats = InjectorStats()

    def _silent(self, f: FrameFault, step: int) -> bool:
        n_steps = math.ceil(f.duration_ms / 1000.0 / self._dt_s - 1e-9)
        return f.start_step <= step < f.start_step + n_steps

    def apply(
        self, direction: str, frames: Iterable[can.Message], step: int
    ) -> list[tuple[float, can.Message]]:
        if self.plan.empty:
            return [(0.0, m) for m in frames]
        out: list[tuple[float, can.Message]] = []
        for m in frames:
            out.extend(self._one(direction, m, step))
        return out

    def _one(self, direction: str, msg: can.Message, step: int) -> list[tuple[float, can.Message]]:
        rng = self._rng[direction]
        name = None if msg.is_extended_id else self._codec.name_of(msg.arbitration_id)
        faults = [f for f in self.plan.frame_faults if f.matches(direction, name)]
        hist = self._history.setdefault((direction, msg.arbitration_id), deque(maxlen=16))
        clean = _copy(msg)
        for f in faults:  # draw every fault's random number every time: reproducible streams
            if f.kind == "silence" and self._silent(f, step):
                self.stats.count("silence", direction)
                hist.append(clean)
                return []
        draws = [(f, rng.random()) for f in faults if f.kind != "silence"]
        frame = msg
        delay_s = 0.0
        extra_before: list[can.Message] = []
        dup = False
        for f, u in draws:
            if u >= f.rate:
                continue
            if f.kind == "drop":
                self.stats.count("drop", direction)
                hist.append(clean)
                return []
            if f.kind == "corrupt":
                frame = self._corrupt(frame, rng)
                self.stats.count("corrupt", direction)
            elif f.kind == "dlc":
                n = rng.randrange(0, 8)
                frame = can.Message(arbitration_id=frame.arbitration_id,
                                    data=bytes(frame.data)[:n], dlc=n,
                                    is_extended_id=frame.is_extended_id)
                self.stats.count("dlc", direction)
            elif f.kind == "delay":
                lo, hi = f.delay_ms
                delay_s += (lo if hi == lo else rng.uniform(lo, hi)) / 1000.0
                self.stats.count("delay", direction)
            elif f.kind == "dup":
                dup = True
                self.stats.count("dup", direction)
            elif f.kind == "replay":
                lo_n, hi_n = REPLAY_DEPTH
                back = rng.randint(lo_n, hi_n)
                if len(hist) >= back:
                    extra_before.append(_copy(hist[-back]))
                    self.stats.count("replay", direction)
        hist.append(clean)
        out = [(delay_s, m) for m in extra_before] + [(delay_s, frame)]
        if dup:
            out.append((delay_s, _copy(frame)))
        return out

    def _corrupt(self, msg: can.Message, rng: random.Random) -> can.Message:
        """Flip 1..3 bits; retry until the CRC really fails (a counter bit changes the Data ID)."""
        data = bytearray(msg.data)
        for _ in range(16):
            trial = bytearray(data)
            for bit in rng.sample(range(8 * len(trial)), rng.randint(1, 3)):
                trial[bit // 8] ^= 1 << (bit % 8)
            out = can.Message(arbitration_id=msg.arbitration_id, data=bytes(trial), dlc=msg.dlc,
                              is_extended_id=msg.is_extended_id)
            try:
                self._codec.decode(out)
            except DecodeError:
                return out
        trial[0] ^= 0xFF  # pragma: no cover - 16 collisions in a row
        return can.Message(arbitration_id=msg.arbitration_id, data=bytes(trial), dlc=msg.dlc,
                           is_extended_id=msg.is_extended_id)


def _copy(msg: can.Message) -> can.Message:
    return can.Message(arbitration_id=msg.arbitration_id, data=bytes(msg.data), dlc=msg.dlc,
                       is_extended_id=msg.is_extended_id, timestamp=msg.timestamp)
