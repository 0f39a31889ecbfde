"""A minimal ECU for handshake tests: answers each BENCH_CONTROL start with a CTRL_HELLO."""

from __future__ import annotations

import threading
from collections.abc import Callable

import can

from dbc import dbc_hash
from dbc.codec import Codec

CODEC = Codec()


def hello(nonce: int, strategy_id: int = 2, cal: int = 0x1234, dbc: int | None = None,
          codec: Codec = CODEC, xcp: bool = False) -> can.Message:
    return codec.encode("CTRL_HELLO", {
        "HelloStrategyId": strategy_id, "HelloXcp": int(xcp),
        "HelloDbcHash": (dbc_hash() if dbc is None else dbc) & 0xFFFFFF,
        "HelloSessionNonce": nonce, "HelloCalibrationHash": cal})


class StubEcu:
    """Answers every start on ``bus`` with ``answer(nonce)`` (one frame or several), in a thread."""

    def __init__(self, bus: can.BusABC,
                 answer: Callable[[int], list[can.Message]] | None = None) -> None:
        self._bus = bus
        self._answer = answer or (lambda n: [hello(n)])
        self._codec = Codec()
        self._stop = threading.Event()
        self.starts: list[int] = []  #: nonces of the starts it heard
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self._bus.recv(timeout=0.02)
            if msg is None or self._codec.name_of(msg.arbitration_id) != "BENCH_CONTROL":
                continue
            s = self._codec.decode(msg).signals
            if int(s["BenchCommand"]) == 1:
                self.starts.append(int(s["BenchSessionNonce"]))
                for m in self._answer(int(s["BenchSessionNonce"])):
                    self._bus.send(m)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
