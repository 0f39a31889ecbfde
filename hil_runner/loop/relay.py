"""The hub's frame relay: a frame a peer sends goes from the thread that reads it straight to
every other peer's socket.

can_remote's server puts each frame on a python-can virtual bus, and a writer thread per peer
takes it off and writes it to that peer's socket: two thread handoffs per frame in the
runner's process, under the GIL the plant's thread holds between its sends (docs/performance.md,
"Loopback round trip"). Here the peer's reader thread writes the frame itself, and the bench's
own node in this process (:class:`LocalPeer`, the plant) needs no socket at all: its sends are
written to the other peers' sockets from its own thread. What stays as the virtual bus had it:

- a frame is stamped with the hub's ``time.time()`` when relayed, once for all receivers (the
  sender's own message is not changed);
- it goes to every peer but its sender (``receive_own_messages=False``);
- periodic tasks (``send_periodic``) run in the hub on a timer thread, sending on the relay.

Every write to a peer's socket (the relay from any thread, the peer's bus response and error
events) is under that peer's one lock, so frames never interleave, and a peer gets nothing
before its bus response. A peer whose socket fails, or stays full for ``SEND_TIMEOUT_S``, is
dropped (its socket shut, so its own reader ends); the sender's connection carries on.
"""

from __future__ import annotations

import contextlib
import json
import logging
import queue
import socket
import struct
import threading
import time
from collections.abc import Callable
from typing import Any, cast

import can
from can.broadcastmanager import ThreadBasedCyclicSendTask
from can_remote.protocol import (
    BINARY_MESSAGE_TYPE,
    BINARY_MSG_STRUCT,
    IS_BRS,
    IS_ERROR_FRAME,
    IS_ESI,
    IS_EXTENDED_ID,
    IS_FD,
    IS_REMOTE_FRAME,
    RemoteProtocolBase,
)
from can_remote.server import RemoteServerProtocol
from can_remote.websocket import WebSocket, WebsocketClosed

log = logging.getLogger(__name__)

#: a peer's socket may stay full this long (its reader stalled) before the peer is dropped; a
#: lock-step peer reads within a step, and 127.0.0.1's buffers hold thousands of frames
SEND_TIMEOUT_S = 1.0


def frame_payload(msg: can.Message, binary: bool, stamp: float) -> bytearray | str:
    """The WebSocket payload can_remote's ``send_msg`` writes for ``msg`` (same bytes), made
    once per frame and sub-protocol instead of once per receiver."""
    if binary:
        flags = ((IS_EXTENDED_ID if msg.is_extended_id else 0)
                 | (IS_REMOTE_FRAME if msg.is_remote_frame else 0)
                 | (IS_ERROR_FRAME if msg.is_error_frame else 0)
                 | (IS_FD if msg.is_fd else 0)
                 | (IS_BRS if msg.bitrate_switch else 0)
                 | (IS_ESI if msg.error_state_indicator else 0))
        payload = bytearray([BINARY_MESSAGE_TYPE])
        payload.extend(BINARY_MSG_STRUCT.pack(stamp, msg.arbitration_id, msg.dlc, flags))
        payload.extend(msg.data)
        return payload
    fields: dict[str, Any] = {
        "timestamp": stamp, "arbitration_id": msg.arbitration_id,
        "is_extended_id": msg.is_extended_id, "is_remote_frame": msg.is_remote_frame,
        "is_error_frame": msg.is_error_frame, "dlc": msg.dlc, "data": list(msg.data),
    }
    if msg.is_fd:
        fields.update(is_fd=True, bitrate_switch=msg.bitrate_switch,
                      error_state_indicator=msg.error_state_indicator)
    return json.dumps({"type": "message", "payload": fields})


class Relay:
    """The connected peers; a reader thread reads the tuple without a lock (replaced, never
    changed in place)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.peers: tuple[Peer, ...] = ()

    def add(self, peer: Peer) -> None:
        with self._lock:
            self.peers = (*self.peers, peer)

    def remove(self, peer: Peer) -> None:
        with self._lock:
            self.peers = tuple(p for p in self.peers if p is not peer)

    def send(self, sender: Peer, msg: can.Message) -> None:
        """``msg`` from ``sender`` to every other peer, stamped now (``msg`` is not changed:
        it may be the plant's own)."""
        stamp = time.time()
        to = [peer for peer in self.peers if peer is not sender]
        try:
            payloads = {binary: frame_payload(msg, binary, stamp)
                        for binary in {p.binary for p in to if isinstance(p, PeerProtocol)}}
        except (struct.error, ValueError, TypeError, OverflowError) as exc:
            # the sender's frame is bad (a JSON client can name any field): its error,
            # answered to it, and nobody else's
            sender.send_error(exc)
            return
        for peer in to:
            if isinstance(peer, PeerProtocol):
                peer.write(payloads[peer.binary])
            else:
                peer.put(msg, stamp)


class LocalPeer(can.BusABC):
    """The bench's own node in the hub's process, on the relay without a socket: its frames go
    from its own thread straight to the other peers' sockets, and the peers' reader threads
    hand it theirs through a queue. What it sends and receives is what a python-can-remote
    client of the hub would (same stamps, same fields)."""

    def __init__(self, relay: Relay, on_shutdown: Callable[[], None]) -> None:
        self._relay = relay
        self._queue: queue.SimpleQueue[can.Message | None] = queue.SimpleQueue()
        self._hub_gone = False
        self._on_shutdown = on_shutdown
        self.channel_info = "loopback hub (in-process)"
        super().__init__(channel="loopback")
        relay.add(self)

    def put(self, msg: can.Message, stamp: float) -> None:
        self._queue.put(can.Message(
            timestamp=stamp, arbitration_id=msg.arbitration_id, dlc=msg.dlc, data=bytes(msg.data),
            is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
            is_error_frame=msg.is_error_frame, is_fd=msg.is_fd,
            bitrate_switch=msg.bitrate_switch, error_state_indicator=msg.error_state_indicator))

    def detach(self) -> None:
        """The hub closed: from now on this bus fails as a socket client's would."""
        self._hub_gone = True
        self._queue.put(None)  # wakes a recv() waiting now

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._is_shutdown or self._hub_gone:
            raise can.CanOperationError("the loopback hub's bench bus is closed")
        self._relay.send(self, msg)

    def send_error(self, exc: BaseException) -> None:
        raise can.CanOperationError(f"frame cannot go on the loopback hub: {exc}") from exc

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            msg = self._queue.get(timeout=timeout)
        except queue.Empty:
            return None, False
        if msg is None or self._hub_gone:
            raise can.CanOperationError("the loopback hub closed")
        return msg, False

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        self._relay.remove(self)
        super().shutdown()
        self._on_shutdown()


class _PeriodicSender:
    """What a periodic task of a peer sends on: the relay, as that peer."""

    def __init__(self, relay: Relay, peer: PeerProtocol) -> None:
        self._relay, self._peer = relay, peer

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._relay.send(self._peer, msg)


class PeerProtocol(RemoteServerProtocol):
    """can_remote's server side for one peer (its frame protocol and events), on the hub's
    relay: the peer's own bus config (interface, channel, config files) is ignored."""

    def __init__(self, channel_info: str, relay: Relay, websocket: WebSocket,
                 timeout_s: float) -> None:
        RemoteProtocolBase.__init__(self, websocket)
        self.binary: bool = self._use_binary
        self.channel_info = channel_info
        self._write_lock = threading.Lock()
        self._relay = relay
        self.dropped = False
        event = self.recv(timeout_s)
        if not isinstance(event, dict) or event.get("type") != "bus_request":
            raise ConnectionError("peer sent no bus request")
        self.running = True
        self._send_tasks: dict[int, Any] = {}

    def connect(self, admit: Callable[[PeerProtocol], bool]) -> bool:
        """Send the bus response if ``admit(self)`` (it registers the peer; False: the hub is
        closing). Under the write lock: frames relayed to the peer wait until it is out."""
        with self._write_lock:
            if not admit(self):
                return False
            self._ws.send(json.dumps({"type": "bus_response",
                                      "payload": {"channel_info": self.channel_info}}))
            return True

    def write(self, payload: bytearray | str) -> None:
        """One WebSocket message to this peer; if its socket fails, drop the peer."""
        try:
            with self._write_lock:
                self._ws.send(payload)
        except OSError as exc:  # TimeoutError: its socket stayed full
            self.drop(exc)

    def send(self, event_type: str, payload: Any) -> None:
        self.write(json.dumps({"type": event_type, "payload": payload}))

    def send_msg(self, msg: can.Message) -> None:
        self.write(frame_payload(msg, self.binary, msg.timestamp))

    def drop(self, why: BaseException) -> None:
        """Stop relaying to this peer and shut its socket: its reader thread then ends."""
        if self.dropped:
            return
        self.dropped = True
        self.running = False
        self._relay.remove(self)
        log.debug("hub: dropped a peer: %r", why)
        with contextlib.suppress(OSError):
            self._ws.socket.shutdown(socket.SHUT_RDWR)

    def run(self) -> None:
        """Relay the peer's frames until it leaves (no writer thread: the other peers' reader
        threads write to this one's socket)."""
        try:
            self._receive_from_client()
        except Exception as exc:  # as can_remote's server: a broken peer ends its connection
            self.terminate(exc)
        finally:
            self.running = False
            for task in self._send_tasks.values():
                task.stop()

    def _receive_from_client(self) -> None:
        while self.running:
            try:
                event = self.recv()
            except WebsocketClosed as exc:
                log.debug("hub: peer's WebSocket closed: %s", exc)
                break
            if event is None:
                continue
            if isinstance(event, can.Message):
                self._relay.send(self, event)
            elif event["type"] == "periodic_start":
                self._start_periodic(event["payload"])
            elif event["type"] == "periodic_stop":
                self._send_tasks.pop(event["payload"]).stop()

    def _start_periodic(self, payload: dict[str, Any]) -> None:
        """As can_remote's server, but the task sends on the relay (a second start for the
        same id changes the task's data)."""
        msg = can.Message(**payload["msg"])
        task = self._send_tasks.get(msg.arbitration_id)
        if task is not None:
            task.modify_data(msg)
        else:
            on = cast(can.BusABC, _PeriodicSender(self._relay, self))  # it only calls send()
            self._send_tasks[msg.arbitration_id] = ThreadBasedCyclicSendTask(
                on, threading.Lock(), msg, payload["period"], payload.get("duration"))


Peer = PeerProtocol | LocalPeer
