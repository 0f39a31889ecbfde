"""A controller that breaks the bench protocol in one named way: the conformance suite's double.

Test tooling, not firmware: it wraps :class:`controller.node.ControllerNode` (so every
other part of the protocol stays right) and bends one thing, so each misbehaviour must
fail its own conformance case. Run as its own process, like ``python -m controller``::

    python tests/doubles/broken_controller.py --misbehave stuck-counter --strategy rb \\
        --bus loopback:47000
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from collections.abc import Callable
from types import FrameType

import can
from e2e.crc import calculate_crc8_h2f

import controller.node as node_module
from controller.busspec import parse_bus_spec
from controller.calibration import Calibration
from controller.hubsecret import connect
from controller.interface import STRATEGIES
from controller.node import BENCH_START, ControllerNode
from dbc import dbc_hash
from dbc.codec import Codec
from dbc.e2e import protect

#: The misbehaviour and the conformance case it must fail.
MISBEHAVIOURS = {
    "stuck-counter": "e2e.counter",  # CTRL_COMMAND / CTRL_DIAG alive counter always 0
    "wrong-crc": "e2e.crc",  # CRC over bytes 1..7 without the Data ID
    "previous-step": "step_echo",  # CmdStep / DiagStep one behind the demand they answer
    "late": "deadline",  # every 10th answer --late-ms after its demand
    "ignore-stale": "reaction.stale_frame",  # uses held data forever, never flags it
    "ignore-dbc-hash": "handshake.wrong_dbc_refused",  # accepts a start with any DBC hash
    "out-of-range": "command_ranges",  # EngSpeedReq raw 0xFFFF (16384 rpm > 8000), good CRC
    "stale-nonce": "handshake.nonce",  # echoes the first start's nonce for every later start
    "double-hello": "handshake.nonce",  # answers each start twice, as two controllers would
    "ignore-version": "handshake.unknown_version",  # accepts any BenchProtocolVersion
    "xcp-silent": "xcp.connect",  # its hello announces XCP (HelloXcp = 1), it serves none
}
LATE_EVERY = 10
ANSWERS = ("CTRL_COMMAND", "CTRL_DIAG")


class Bender:
    """Turns the node's correct frames into the misbehaving ones."""

    def __init__(self, how: str, codec: Codec) -> None:
        self.how = how
        self._codec = codec
        self._out = Codec(codec.db)  # re-encodes with explicit counters only
        self._first_nonce: int | None = None
        self._hello_counter = 0

    def incoming(self, msg: can.Message, own_hash: int) -> can.Message:
        name = self._codec.name_of(msg.arbitration_id)
        if name != "BENCH_CONTROL":
            return msg
        d = self._codec.decode(msg)
        if int(d.signals["BenchCommand"]) != BENCH_START:
            return msg
        bent = dict(d.signals)
        if self.how == "ignore-dbc-hash":
            bent["BenchDbcHash"] = own_hash
        elif self.how == "ignore-version":
            bent["BenchProtocolVersion"] = node_module.PROTOCOL_VERSION
        elif self.how == "stale-nonce":
            if self._first_nonce is None:
                self._first_nonce = int(bent["BenchSessionNonce"])
            bent["BenchSessionNonce"] = self._first_nonce
        return self._out.encode("BENCH_CONTROL", bent, counter=d.counter)

    def outgoing(self, msg: can.Message) -> list[can.Message]:
        name = self._codec.name_of(msg.arbitration_id)
        if name == "CTRL_HELLO" and self.how == "double-hello":
            d = self._codec.decode(msg)
            twice = []
            for _ in range(2):  # each its own transmission: the counter stays +1 per frame
                twice.append(self._out.encode(name, d.signals, counter=self._hello_counter))
                self._hello_counter += 1
            return twice
        if name == "CTRL_HELLO" and self.how == "xcp-silent":
            d = self._codec.decode(msg)
            return [self._out.encode(name, {**d.signals, "HelloXcp": 1}, counter=d.counter)]
        if name not in ANSWERS:
            return [msg]
        d = self._codec.decode(msg)
        sig = dict(d.signals)
        counter = d.counter
        if self.how == "stuck-counter":
            counter = 0
        elif self.how == "previous-step":
            key = "CmdStep" if name == "CTRL_COMMAND" else "DiagStep"
            sig[key] = (int(sig[key]) - 1) % (1 << 16)
        elif self.how == "ignore-stale" and name == "CTRL_DIAG":
            sig["FaultFlags"] = int(sig["FaultFlags"]) & ~0x01
        out = self._out.encode(name, sig, counter=counter)
        data = bytearray(out.data)
        if self.how == "wrong-crc":
            crc = calculate_crc8_h2f(bytes(data[1:]))
            data[0] = crc if crc != data[0] else crc ^ 0xFF
        elif self.how == "out-of-range" and name == "CTRL_COMMAND":
            data[4], data[5] = 0xFF, 0xFF  # EngSpeedReq is bits 32..47
            protect(data, self._codec.data_id_list(name))
        return [can.Message(arbitration_id=out.arbitration_id, data=bytes(data),
                            is_extended_id=False)]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="broken_controller.py", description=__doc__)
    p.add_argument("--misbehave", choices=sorted(MISBEHAVIOURS), required=True)
    p.add_argument("--strategy", choices=STRATEGIES, default="rb")
    p.add_argument("--bus", required=True)
    p.add_argument("--idle-exit-s", type=float, default=30.0)
    p.add_argument("--late-ms", type=float, default=250.0, help="late: the delay")
    p.add_argument("--step-clock-ms", type=float, default=None,
                   help="judge freshness on step time, as python -m controller does")
    a = p.parse_args(argv)
    if a.misbehave == "ignore-stale":
        node_module.HOLD_STEPS = 1 << 30  # the node and its monitor never judge data too old
    codec = Codec()
    own = dbc_hash()
    step_clock_s = None if a.step_clock_ms is None else a.step_clock_ms / 1000.0
    node = ControllerNode(Calibration.load_default(), a.strategy, codec, dbc_hash=own,
                          step_clock_s=step_clock_s)
    bender = Bender(a.misbehave, codec)
    spec = parse_bus_spec(a.bus)
    bus = _open(lambda: connect(spec))  # loopback:PORT: with the hub's secret
    stop = False

    def on_signal(signum: int, frame: FrameType | None) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_signal)
    try:
        for hello in bender.outgoing(node.hello()):
            bus.send(hello)
        last = time.monotonic()
        while not stop and not node.shutdown_requested:
            msg = bus.recv(timeout=0.2)
            now = time.monotonic()
            if msg is None:
                if now - last > a.idle_exit_s:
                    return 3
                continue
            last = now
            answers = node.on_message(bender.incoming(msg, own), now)
            if answers and a.misbehave == "late" and node.stats.steps % LATE_EVERY == 0:
                time.sleep(a.late_ms / 1000.0)
            for out in answers:
                for bent in bender.outgoing(out):
                    bus.send(bent)
    finally:
        bus.shutdown()
    print(f"broken_controller ({a.misbehave}): {node.stats.steps} steps", file=sys.stderr)
    return 0


def _open(make: Callable[[], can.BusABC], wait_s: float = 30.0) -> can.BusABC:
    t_end = time.monotonic() + wait_s
    while True:
        try:
            return make()
        except OSError:
            if time.monotonic() > t_end:
                raise
            time.sleep(0.2)


if __name__ == "__main__":
    sys.exit(main())
