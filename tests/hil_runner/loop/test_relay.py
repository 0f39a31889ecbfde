"""The hub's direct relay: frames reach every other peer (not the sender), stamped by the hub,
as can_remote would encode them; periodic tasks still run; a dead or stuck peer is dropped and
the others carry on. Loopback only, bounded waits."""

from __future__ import annotations

import itertools
import socket
import time
from collections.abc import Iterator
from typing import Any

import can
import pytest
from can_remote.protocol import RemoteProtocolBase

from controller.busspec import loopback_spec
from hil_runner.errors import BusOpenError
from hil_runner.loop import hub as hub_module
from hil_runner.loop.buses import open_bus
from hil_runner.loop.hub import LoopbackHub
from hil_runner.loop.relay import LocalPeer, frame_payload


@pytest.fixture()
def hub() -> Iterator[LoopbackHub]:
    h = LoopbackHub()
    yield h
    h.close()


def _plant(hub: LoopbackHub, how: str) -> can.BusABC:
    """The plant's bus: attached in-process (as a run opens it) or a socket client."""
    if how == "local":
        bus = open_bus(hub.spec)
        assert isinstance(bus, LocalPeer)
        return bus
    return can.Bus(**hub.spec.bus_kwargs())


def _frame(i: int) -> can.Message:
    return can.Message(arbitration_id=0x100 + i, data=bytes([i % 256] * 8), is_extended_id=False)


def _until(cond: Any, wait_s: float = 5.0) -> bool:
    t_end = time.monotonic() + wait_s
    while time.monotonic() < t_end:
        if cond():
            return True
        time.sleep(0.01)
    return False


class _Capture:
    protocol: str

    def __init__(self, binary: bool) -> None:
        self.protocol = "can.binary+json.v1" if binary else "can.json.v1"
        self.sent: list[Any] = []

    def send(self, obj: Any) -> None:
        self.sent.append(obj)


@pytest.mark.parametrize("binary", [True, False])
@pytest.mark.parametrize("msg", [
    can.Message(timestamp=1.5, arbitration_id=0x1AB, data=b"\x01\x02\x03", is_extended_id=False),
    can.Message(timestamp=2.25, arbitration_id=0x1ABCDEF, data=bytes(8), is_extended_id=True),
    can.Message(timestamp=3.0, arbitration_id=0x10, is_remote_frame=True, dlc=4,
                is_extended_id=False),
    can.Message(timestamp=4.0, arbitration_id=0x20, data=bytes(range(12)), is_fd=True,
                bitrate_switch=True, is_extended_id=False),
])
def test_payload_is_what_can_remote_would_send(msg: can.Message, binary: bool) -> None:
    ws = _Capture(binary)
    RemoteProtocolBase(ws).send_msg(msg)
    assert frame_payload(msg, binary, msg.timestamp) == ws.sent[0]


@pytest.mark.parametrize("how", ["local", "socket"])
def test_frames_reach_the_others_only_stamped_by_the_hub(hub: LoopbackHub, how: str) -> None:
    plant = _plant(hub, how)
    ctl, tool = open_bus(hub.controller_spec), open_bus(hub.tool_spec)
    try:
        assert _until(lambda: len(hub.relay.peers) == 3)
        t0 = time.time()
        sent = [can.Message(timestamp=123.0, arbitration_id=0x100 + i, data=bytes([i]),
                            is_extended_id=False) for i in range(10)]
        for msg in sent:
            plant.send(msg)
        for bus in (ctl, tool):
            got = [bus.recv(timeout=2.0) for _ in range(10)]
            assert all(m is not None for m in got), "frame lost on the relay"
            assert [m.arbitration_id for m in got if m] == [0x100 + i for i in range(10)]
            assert all(t0 <= m.timestamp <= time.time() for m in got if m)
        assert all(m.timestamp == 123.0 for m in sent)  # the sender's own frames unchanged
        assert plant.recv(timeout=0.2) is None  # receive_own_messages=False
        t1 = time.time()
        ctl.send(can.Message(arbitration_id=0x200, data=b"\x01\x02", is_extended_id=True))
        back = plant.recv(timeout=2.0)
        assert back is not None and (back.arbitration_id, back.is_extended_id, back.dlc,
                                     bytes(back.data)) == (0x200, True, 2, b"\x01\x02")
        assert t1 <= back.timestamp <= time.time()
    finally:
        _close(plant, ctl, tool)


@pytest.mark.parametrize("how", ["local", "socket"])
def test_periodic_tasks_still_run(hub: LoopbackHub, how: str) -> None:
    plant, ctl = _plant(hub, how), open_bus(hub.controller_spec)
    try:
        assert _until(lambda: len(hub.relay.peers) == 2)
        task = ctl.send_periodic(_frame(7), 0.01)
        got = [plant.recv(timeout=2.0) for _ in range(5)]
        task.stop()
        assert all(m is not None and m.arbitration_id == 0x107 for m in got)
    finally:
        _close(plant, ctl)


def _close(*buses: can.BusABC) -> None:
    for bus in buses:  # a dropped peer's client finds its connection already gone
        try:
            bus.shutdown()
        except OSError:
            can.BusABC.shutdown(bus)  # as done: no second try when it is collected


def _hub_side(hub: LoopbackHub, n_before: int) -> Any:
    """The hub's peer for the client that joined after the first ``n_before``."""
    assert _until(lambda: len(hub.clients) == n_before + 1)
    return hub.clients[n_before]


@pytest.mark.parametrize("how", ["local", "socket"])
def test_a_dead_peer_is_dropped_and_the_sender_carries_on(hub: LoopbackHub, how: str) -> None:
    plant = _plant(hub, how)
    n = len(hub.clients)
    ctl = open_bus(hub.controller_spec)
    dead = _hub_side(hub, n)
    tool = open_bus(hub.tool_spec)
    try:
        _hub_side(hub, n + 1)
        dead._ws.socket.shutdown(socket.SHUT_WR)  # the hub's writes to it now fail
        for i in range(5):
            plant.send(_frame(i))
        got = [tool.recv(timeout=2.0) for _ in range(5)]
        assert [m.arbitration_id for m in got if m] == [0x100 + i for i in range(5)]
        assert _until(lambda: dead not in hub.clients)
        tool.send(_frame(9))  # the sender's own connection still carries frames both ways
        back = plant.recv(timeout=2.0)
        assert back is not None and back.arbitration_id == 0x109
    finally:
        _close(plant, ctl, tool)


def _raw_client(hub: LoopbackHub, secret: str | None, protocol: str = "can.binary+json.v1",
                rcvbuf: int | None = None) -> socket.socket:
    """A WebSocket client by hand, past its bus request (what can_remote's client cannot do:
    stop reading, or speak JSON)."""
    sock = socket.create_connection(("127.0.0.1", hub.port), timeout=5.0)
    if rcvbuf is not None:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    sock.sendall(f"GET /{secret}/ HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\n"
                 "Connection: Upgrade\r\nSec-WebSocket-Version: 13\r\n"
                 "Sec-WebSocket-Key: MDEyMzQ1Njc4OWFiY2RlZg==\r\n"
                 f"Sec-WebSocket-Protocol: {protocol}\r\n\r\n".encode())
    head = b""
    while b"\r\n\r\n" not in head:  # the 101 first: the hub refuses data sent before it
        head += sock.recv(1)
    assert head.startswith(b"HTTP/1.1 101")
    _send_text(sock, '{"type": "bus_request", "payload": {"config": {}}}')
    return sock


def _send_text(sock: socket.socket, text: str) -> None:
    body = text.encode()
    assert len(body) < 126
    sock.sendall(bytes([0x81, 0x80 | len(body)]) + bytes(4) + body)  # masked with 0000


def test_a_frame_the_relay_cannot_encode_is_the_senders_error_only(hub: LoopbackHub) -> None:
    ctl = open_bus(hub.controller_spec)
    bad = _raw_client(hub, hub.tool_spec.secret, protocol="can.json.v1")
    try:
        _hub_side(hub, 1)
        _send_text(bad, '{"type": "message", "payload": {"arbitration_id": 1099511627776}}')
        bad.settimeout(2.0)
        got = b""
        while b'"error"' not in got:
            chunk = bad.recv(4096)
            assert chunk, f"the hub closed the sender instead of answering: {got!r}"
            got += chunk
        plant = open_bus(hub.spec)
        try:
            plant.send(_frame(3))
            m = ctl.recv(timeout=2.0)
            assert m is not None and m.arbitration_id == 0x103
        finally:
            _close(plant)
    finally:
        bad.close()
        _close(ctl)


def test_a_peer_that_stops_reading_is_dropped(
    hub: LoopbackHub, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(hub_module, "SEND_TIMEOUT_S", 0.3)
    plant = open_bus(hub.spec)  # in-process: its own thread is the one a stuck peer holds up
    stuck = _raw_client(hub, hub.controller_spec.secret, rcvbuf=4096)  # then never reads
    peer = _hub_side(hub, 0)
    peer._ws.socket.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
    try:
        t_end = time.monotonic() + 20.0
        sent = 0
        while peer in hub.clients and time.monotonic() < t_end:
            plant.send(_frame(sent % 200))
            sent += 1
        assert peer not in hub.clients, f"still relaying to a stuck peer after {sent} frames"
        tool = open_bus(hub.tool_spec)
        try:
            _hub_side(hub, 0)
            plant.send(_frame(255))  # after what the plant sent while the peer was stuck
            ids = iter(lambda: getattr(tool.recv(timeout=2.0), "arbitration_id", None), None)
            assert 0x1FF in itertools.islice(ids, sent + 1)
        finally:
            _close(tool)
    finally:
        stuck.close()
        _close(plant)


def test_only_the_bench_secret_of_a_hub_here_attaches_in_process(hub: LoopbackHub) -> None:
    ctl = open_bus(hub.controller_spec)  # the controller's (and tool's) secret: the socket
    try:
        assert not isinstance(ctl, LocalPeer) and len(hub.clients) == 1
    finally:
        _close(ctl)
    other = LoopbackHub()
    try:  # another hub's port with this hub's bench secret: refused, as over the socket
        with pytest.raises(BusOpenError):
            open_bus(loopback_spec(other.port, hub.spec.secret))
    finally:
        other.close()


def test_the_in_process_bus_fails_once_the_hub_closes() -> None:
    hub = LoopbackHub()
    plant = open_bus(hub.spec)
    hub.close()
    with pytest.raises(can.CanOperationError):
        plant.recv(timeout=1.0)
    with pytest.raises(can.CanOperationError):
        plant.send(_frame(1))
    plant.shutdown()
    with pytest.raises(BusOpenError):
        open_bus(hub.spec)


def test_an_in_process_bench_client_holds_a_bench_slot_until_it_shuts_down(
    hub: LoopbackHub, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(hub_module, "ADMIT_GRACE_S", 0.3)
    first, second = open_bus(hub.spec), open_bus(hub.spec)
    with pytest.raises(AssertionError, match="status"):  # python-can-remote: no 101
        can.Bus(**hub.spec.bus_kwargs())  # the socket's bench slots are the same two
    first.shutdown()
    third = open_bus(hub.spec)
    _close(second, third)
