"""The hub's frame relay: a frame a peer sends goes from that peer's reader thread straight to
every other peer's socket.

can_remote's server puts each frame on a python-can virtual bus, and a writer thread per peer
takes it off and writes it to that peer's socket: two thread handoffs per frame in the
runner's process, under the GIL the plant's thread holds between its sends (docs/performance.md,
"Loopback round trip"). Here the reader thread writes the frame itself. What stays as the
virtual bus had it:

- a frame is stamped with the hub's ``time.time()`` when relayed, once for all receivers;
- it goes to every peer but its sender (``receive_own_messages=False``);
- periodic tasks (``send_periodic``) still run on the peer's virtual bus, and its writer thread
  still delivers what they send.

Every write to a peer's socket (other peers' reader threads, its writer thread, the bus
response) is under that peer's one lock, so frames never interleave, and a peer gets nothing
before its bus response. A peer whose socket fails, or stays full for ``SEND_TIMEOUT_S``, is
dropped (its socket shut, so its own reader ends); the sender's connection carries on.
"""

from __future__ import annotations

import contextlib
import json
import logging
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

import can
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


def frame_payload(msg: can.Message, binary: bool) -> bytearray | str:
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
        payload.extend(BINARY_MSG_STRUCT.pack(msg.timestamp, msg.arbitration_id, msg.dlc, flags))
        payload.extend(msg.data)
        return payload
    fields: dict[str, Any] = {
        "timestamp": msg.timestamp, "arbitration_id": msg.arbitration_id,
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
        self.peers: tuple[PeerProtocol, ...] = ()

    def add(self, peer: PeerProtocol) -> None:
        with self._lock:
            self.peers = (*self.peers, peer)

    def remove(self, peer: PeerProtocol) -> None:
        with self._lock:
            self.peers = tuple(p for p in self.peers if p is not peer)

    def send(self, sender: PeerProtocol, msg: can.Message) -> None:
        """``msg`` from ``sender`` to every other peer, stamped now."""
        msg.timestamp = time.time()
        payloads: dict[bool, bytearray | str] = {}
        for peer in self.peers:
            if peer is sender:
                continue
            binary = peer.binary
            if binary not in payloads:
                try:
                    payloads[binary] = frame_payload(msg, binary)
                except (ValueError, TypeError, OverflowError) as exc:  # struct.error is one
                    # the sender's frame is bad (a JSON client can name any field): its
                    # error, answered to it, and nobody else's
                    sender.send_error(exc)
                    return
            peer.write(payloads[binary])


class PeerProtocol(RemoteServerProtocol):
    """can_remote's server side for one peer, on a bus of the hub's choosing only (the peer's
    own bus config -- interface, channel, config files -- is ignored), its frames relayed by
    :class:`Relay`."""

    def __init__(self, bus_config: dict[str, Any], relay: Relay, websocket: WebSocket,
                 timeout_s: float) -> None:
        RemoteProtocolBase.__init__(self, websocket)
        self.binary: bool = self._use_binary
        self._write_lock = threading.Lock()
        self._relay = relay
        self.dropped = False
        event = self.recv(timeout_s)
        if not isinstance(event, dict) or event.get("type") != "bus_request":
            raise ConnectionError("peer sent no bus request")
        self.config = dict(bus_config)
        self.bus = can.Bus(**self.config)
        self.running = True
        self._send_tasks: dict[int, Any] = {}
        self._send_thread = threading.Thread(target=self._send_to_client, daemon=True)

    def connect(self, admit: Callable[[PeerProtocol], bool]) -> bool:
        """Send the bus response if ``admit(self)`` (it registers the peer; False: the hub is
        closing). Under the write lock: frames relayed to the peer wait until it is out."""
        with self._write_lock:
            try:
                if admit(self):
                    self._ws.send(json.dumps({"type": "bus_response", "payload": {
                        "channel_info": self.bus.channel_info}}))
                    return True
            except BaseException:
                self.bus.shutdown()
                raise
            self.bus.shutdown()
            return False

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
        self.write(frame_payload(msg, self.binary))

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

    def _send_to_client(self) -> None:
        """What the peer's virtual bus receives (periodic tasks), to the peer."""
        try:
            while self.running:
                msg = self.bus.recv(0.5)
                if msg is not None:
                    self.send_msg(msg)
        except can.CanError as exc:
            self.drop(exc)
        finally:
            self.bus.shutdown()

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
        """As can_remote's server: a task on this peer's virtual bus (a second start for the
        same id changes the task's data)."""
        msg = can.Message(**payload["msg"])
        task = self._send_tasks.get(msg.arbitration_id)
        if task is not None:
            task.modify_data(msg)
        else:
            self._send_tasks[msg.arbitration_id] = self.bus.send_periodic(
                msg, payload["period"], payload.get("duration"))
