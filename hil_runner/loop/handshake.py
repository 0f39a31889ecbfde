"""The session start both controller kinds go through: BENCH_CONTROL start until CTRL_HELLO.

Used for a controller the runner spawned and for one it did not (a real ECU, a firmware
build): the bench repeats the start every 0.25 s for a bounded time, and when nothing
answers it says on which bus it waited and what it heard instead.

Each start carries a session nonce (random, never 0, never the previous start's); only a
hello echoing it answers the start. Any other hello (an ECU's start-up hello, nonce 0; an
answer to an earlier start) is counted in what the runner heard, never taken. The
:class:`~.guard.SessionStart` that comes back with the hello lets the run's
:class:`~.guard.SessionGuard` tell a second controller from the one that answered.
"""

from __future__ import annotations

import contextlib
import secrets
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import can

from dbc.codec import Codec
from dbc.errors import DecodeError, E2ECrcError, UnknownFrameError

from ..errors import ControllerStartError
from .guard import SessionGuard, SessionStart

BENCH_START = 1
BENCH_SHUTDOWN = 2
PROTOCOL_VERSION = 2
START_REPEAT_S = 0.25
#: how the handshake's account names a controller's start-up hello (nonce 0)
STARTUP_HELLO = "start-up CTRL_HELLO (nonce 0)"
#: CTRL_HELLO.HelloStrategyId of a hello that refuses the session (DBC comment: 0 = refused)
REFUSED_ID = 0
HELLO_DBC_MASK = 0xFFFFFF  #: CTRL_HELLO carries the low 24 bits of the DBC hash


class NonceSource:
    """Session nonces: uniform over 1..255, never the one before (so a late answer to the
    previous start never matches). Not a secret: the bus is trusted; it binds answers."""

    def __init__(self) -> None:
        self.last = 0

    def next(self) -> int:
        n = self.last
        while n in (0, self.last):
            n = 1 + secrets.randbelow(255)
        self.last = n
        return n


#: every start of this process draws from one source, across runs and the conformance suite
NONCES = NonceSource()


@dataclass(frozen=True)
class Hello:
    """What a controller announced in its CTRL_HELLO."""

    strategy_id: int
    dbc_hash: int  #: the low 24 bits the hello carries
    calibration_hash: int  #: low 16 bits of the CRC-32 of the calibration it loaded
    nonce: int = 0  #: the session nonce it echoed
    xcp: bool = False  #: it serves XCP (HelloXcp)


def hello_of(signals: dict[str, float | int]) -> Hello:
    return Hello(int(signals["HelloStrategyId"]), int(signals["HelloDbcHash"]),
                 int(signals["HelloCalibrationHash"]), int(signals["HelloSessionNonce"]),
                 bool(signals["HelloXcp"]))


def send_bench(bus: can.BusABC, codec: Codec, command: int, dbc_hash: int, nonce: int = 0,
               version: int = PROTOCOL_VERSION) -> can.Message:
    msg = codec.encode("BENCH_CONTROL", {
        "BenchCommand": command, "BenchDbcHash": dbc_hash,
        "BenchProtocolVersion": version, "BenchSessionNonce": nonce})
    bus.send(msg)
    return msg


def stamped(msg: can.Message) -> can.Message:
    """A sent frame as the log shows it: with the wall time it went out."""
    return can.Message(
        arbitration_id=msg.arbitration_id,
        data=bytes(msg.data),
        dlc=msg.dlc,
        is_extended_id=msg.is_extended_id,
        timestamp=time.time(),
    )


Record = Callable[[can.Message], None]


def send_shutdown(
    bus: can.BusABC, codec: Codec, dbc_hash: int, record: Record | None = None, nonce: int = 0
) -> None:
    with contextlib.suppress(can.CanError):
        msg = send_bench(bus, codec, BENCH_SHUTDOWN, dbc_hash, nonce)
        if record is not None:
            record(stamped(msg))


def _heard(heard: Counter[str]) -> str:
    if not heard:
        return "nothing"
    return ", ".join(f"{n} x{c}" for n, c in heard.most_common(6))


def start_session(
    bus: can.BusABC,
    codec: Codec,
    dbc_hash: int,
    *,
    label: str,
    timeout_s: float,
    alive: Callable[[], str | None] | None = None,
    clock: Callable[[], float] = time.monotonic,
    record: Record | None = None,
    nonces: NonceSource = NONCES,
) -> tuple[Hello, SessionStart]:
    """Send START until a CTRL_HELLO with its nonce and our DBC hash comes; else one line.

    ``alive`` (spawned controllers) returns why the process is gone, None while it runs;
    ``record`` sees every frame sent and received (the run's CAN log keeps the handshake).
    """
    keep = record or (lambda m: None)
    deadline = clock() + timeout_s
    next_start = 0.0
    heard: Counter[str] = Counter()
    session = SessionStart(nonces.next())
    while clock() < deadline:
        why = alive() if alive is not None else None
        if why:
            raise ControllerStartError(why)
        now = clock()
        if now >= next_start:
            keep(stamped(send_bench(bus, codec, BENCH_START, dbc_hash, session.nonce)))
            session.starts += 1
            next_start = now + START_REPEAT_S
        msg = bus.recv(timeout=0.05)
        if msg is None:
            continue
        keep(msg)
        up = heard[STARTUP_HELLO]
        hello = _hello_or_heard(codec, msg, session.nonce, heard)
        if hello is None:
            if heard[STARTUP_HELLO] > up:
                # a controller that has just come up missed the starts sent before it
                # listened: start it now rather than at the next repeat (up to 0.25 s)
                next_start = clock()
            continue
        session.answers = 1
        _check_answer(hello, dbc_hash, label)
        _drain(bus, codec, label, session, keep)
        return hello, session
    raise ControllerStartError(
        f"no CTRL_HELLO answering BENCH_CONTROL start (session nonce {session.nonce:02x}) "
        f"within {timeout_s:g} s on {label}; heard {_heard(heard)}"
    )


def _hello_or_heard(codec: Codec, msg: can.Message, nonce: int,
                    heard: Counter[str]) -> Hello | None:
    """The hello answering this start, or None with what the frame was counted as."""
    try:
        dec = codec.decode(msg)
    except UnknownFrameError:
        heard[f"unknown id 0x{msg.arbitration_id:X}"] += 1
        return None
    except E2ECrcError:
        heard[f"{codec.name_of(msg.arbitration_id)} with a bad CRC"] += 1
        return None
    except DecodeError:
        heard[f"undecodable {codec.name_of(msg.arbitration_id)}"] += 1
        return None
    if dec.name != "CTRL_HELLO":
        heard[dec.name] += 1
        return None
    hello = hello_of(dec.signals)
    if hello.nonce != nonce:
        what = STARTUP_HELLO if hello.nonce == 0 else (
            f"CTRL_HELLO for another start (nonce {hello.nonce:02x})")
        heard[what] += 1
        return None
    return hello


def _check_answer(hello: Hello, dbc_hash: int, label: str) -> None:
    if hello.dbc_hash != dbc_hash & HELLO_DBC_MASK:
        raise ControllerStartError(
            f"controller on {label} runs DBC {hello.dbc_hash:06x}, bench "
            f"{dbc_hash & HELLO_DBC_MASK:06x} (low 24 bits): refusing to run with mismatched "
            "DBCs"
        )
    if hello.strategy_id == REFUSED_ID:
        raise ControllerStartError(
            f"controller on {label} refused the session (CTRL_HELLO strategy id 0) with the "
            f"bench's DBC: it does not speak BenchProtocolVersion {PROTOCOL_VERSION}"
        )


def _drain(bus: can.BusABC, codec: Codec, label: str, session: SessionStart,
           keep: Record) -> None:
    """Let the START repeats that crossed the hello be answered before stepping; a frame
    a single controller cannot send ends the session here already."""
    guard = SessionGuard(codec, label, session)
    while (late := bus.recv(timeout=0.05)) is not None:
        keep(late)
        guard.observe(late, -1)
