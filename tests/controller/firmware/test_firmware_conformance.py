"""The C firmware's node passes the whole conformance suite, the session nonce included,
without a vcan0: its node (the shared library) answers the tester on an in-process bus.

CI stage 2 runs the same suite against the built ECU binary on a real vcan0; this keeps the
node's contract checked on every machine that has gcc and make.
"""

from __future__ import annotations

import threading
import time
import uuid

import can
import pytest
from firmware_build import CNode, built_core

from dbc import dbc_hash
from dbc.codec import Codec
from hil_runner.commands.conformance.cases import judge
from hil_runner.commands.conformance.tester import ConformanceConfig, ConformanceSession
from hil_runner.commands.conformance.verdict import CASE_NAMES, Contract

DEADLINE_MS = 100.0  #: timing is judged in benchmarks, not on a shared test machine


@pytest.mark.parametrize(("strategy", "xcp"), [("ecms", False), ("ecms", True),
                                             ("ecms-free", True)],
                         ids=["ecms-no-xcp", "ecms-xcp", "ecms-free-xcp"])
def test_c_node_passes_every_conformance_case(strategy: str, xcp: bool) -> None:
    ch = f"fw-conf-{uuid.uuid4().hex[:8]}"
    tester_bus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    ecu_bus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    node = CNode(built_core(), strategy, dbc_hash(), step_clock_s=0.1, xcp=xcp)
    stop = threading.Event()

    def ecu() -> None:
        fid, data = node.hello()  # the start-up hello (nonce 0): never an answer
        ecu_bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        while not stop.is_set():
            m = ecu_bus.recv(timeout=0.02)
            if m is None:
                continue
            for fid, data in node.on_frame(m.arbitration_id, bytes(m.data), time.monotonic(),
                                           dlc=m.dlc):
                ecu_bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))

    t = threading.Thread(target=ecu, daemon=True)
    t.start()
    try:
        tester = ConformanceSession(tester_bus, "virtual", ConformanceConfig(
            deadline_ms=DEADLINE_MS, hello_timeout_s=5.0))
        results = judge(tester.run(), Contract.from_codec(Codec(), DEADLINE_MS),
                        tester.schedule)
    finally:
        stop.set()
        t.join(timeout=2.0)
        tester_bus.shutdown()
        ecu_bus.shutdown()
    assert [r.name for r in results] == list(CASE_NAMES)
    assert not [r.text() for r in results if not r.passed]
    # with its slave the XCP cases run against the C slave; without, they say they did not
    xcp_results = [r for r in results if r.name.startswith("xcp.")]
    assert all(r.skipped != xcp for r in xcp_results), [r.text() for r in xcp_results]
