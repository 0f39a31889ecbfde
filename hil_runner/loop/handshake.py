"""The session start both controller kinds go through: BENCH_CONTROL start until CTRL_HELLO.

Used for a controller the runner spawned and for one it did not (a real ECU, a firmware
build): the bench repeats the start every 0.25 s for a bounded time, and when nothing
answers it says on which bus it waited and what it heard instead.
"""

from __future__ import annotations

import contextlib
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import can

from dbc.codec import Codec
from dbc.errors import DecodeError, E2ECrcError, UnknownFrameError

from ..errors import ControllerStartError

BENCH_START = 1
BENCH_SHUTDOWN = 2
PROTOCOL_VERSION = 1
START_REPEAT_S = 0.25


@dataclass(frozen=True)
class Hello:
    """What a controller announced in its CTRL_HELLO."""

    strategy_id: int
    dbc_hash: int
    calibration_hash: int  #: low 16 bits of the CRC-32 of the calibration it loaded


def send_bench(bus: can.BusABC, codec: Codec, command: int, dbc_hash: int) -> can.Message:
    msg = codec.encode("BENCH_CONTROL", {
        "BenchCommand": command, "BenchDbcHash": dbc_hash,
        "BenchProtocolVersion": PROTOCOL_VERSION})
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
    bus: can.BusABC, codec: Codec, dbc_hash: int, record: Record | None = None
) -> None:
    with contextlib.suppress(can.CanError):
        msg = send_bench(bus, codec, BENCH_SHUTDOWN, dbc_hash)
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
) -> Hello:
    """Send START until a CTRL_HELLO with our DBC hash comes; else one clear error line.

    ``alive`` (spawned controllers) returns why the process is gone, None while it runs;
    ``record`` sees every frame sent and received (the run's CAN log keeps the handshake).
    """
    keep = record or (lambda m: None)
    deadline = clock() + timeout_s
    next_start = 0.0
    heard: Counter[str] = Counter()
    while clock() < deadline:
        why = alive() if alive is not None else None
        if why:
            raise ControllerStartError(why)
        now = clock()
        if now >= next_start:
            keep(stamped(send_bench(bus, codec, BENCH_START, dbc_hash)))
            next_start = now + START_REPEAT_S
        msg = bus.recv(timeout=0.05)
        if msg is None:
            continue
        keep(msg)
        try:
            dec = codec.decode(msg)
        except UnknownFrameError:
            heard[f"unknown id 0x{msg.arbitration_id:X}"] += 1
            continue
        except E2ECrcError:
            heard[f"{codec.name_of(msg.arbitration_id)} with a bad CRC"] += 1
            continue
        except DecodeError:
            heard[f"undecodable {codec.name_of(msg.arbitration_id)}"] += 1
            continue
        if dec.name != "CTRL_HELLO":
            heard[dec.name] += 1
            continue
        hello = Hello(int(dec.signals["HelloStrategyId"]), int(dec.signals["HelloDbcHash"]),
                      int(dec.signals["HelloCalibrationHash"]))
        if hello.dbc_hash != dbc_hash:
            raise ControllerStartError(
                f"controller on {label} runs DBC {hello.dbc_hash:08x}, bench {dbc_hash:08x}: "
                "refusing to run with mismatched DBCs"
            )
        # Let the START repeats that crossed the hello drain away before stepping.
        while (late := bus.recv(timeout=0.05)) is not None:
            keep(late)
        return hello
    raise ControllerStartError(
        f"no CTRL_HELLO within {timeout_s:g} s of BENCH_CONTROL start on {label}; "
        f"heard {_heard(heard)}"
    )
