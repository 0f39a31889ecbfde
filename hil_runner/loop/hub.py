"""The loopback hub: python-can-remote's client protocol on 127.0.0.1, behind a per-run secret.

python-can-remote's own server also serves files for its trace web page (any file, with
``../`` in the path), checks no secret and no Origin. This hub keeps only what clients
need: the WebSocket upgrade at ``/SECRET/`` and the frame protocol (``WebSocket``,
``get_accept_key`` and ``RemoteServerProtocol``'s events from can_remote; the relay between
peers is ours, :mod:`.relay`). Every other request gets a bodiless error status and the
connection is closed:

- any method but GET: 405; any other path, however encoded: 404;
- an ``Origin`` header (only browsers send one; a web page must not reach the bus): 403;
- a malformed request or no WebSocket upgrade: 400; headers over 8 KiB: 431;
- the role's peers all connected (after a short grace for one that is leaving): 409.

Three secrets, three roles: the bench's own clients (the plant node; a handshake probe; in
this process they attach without a socket, :meth:`LoopbackHub.attach`), the
controller, and one measurement tool (an XCP master such as pyxcp; its secret goes to
``tool_secret_file`` beside the controller's). At most one controller at a time, so a
second one -- a forgotten ``--serve`` in another terminal -- cannot join a run, and the
controllers can never crowd out the plant. Requests are read with a deadline and a size
cap, and at most ``MAX_PENDING`` connections may be mid-handshake, so a stray client ties
up nothing for long.
"""

from __future__ import annotations

import base64
import binascii
import contextlib
import hmac
import logging
import secrets
import socket
import socketserver
import sys
import threading
import time
import uuid
from http import HTTPStatus
from pathlib import Path
from typing import Any

import can
from can_remote.websocket import WebSocket, get_accept_key

from controller.busspec import LOOPBACK_HOST, BusSpec, loopback_spec
from controller.hubsecret import HubSecretError, remove_secret, tool_secret_file, write_secret

from ..errors import BusOpenError
from .relay import SEND_TIMEOUT_S, LocalPeer, PeerProtocol, Relay

log = logging.getLogger(__name__)

HANDSHAKE_TIMEOUT_S = 5.0
MAX_HEADER_BYTES = 8192
MAX_PENDING = 16
#: a peer that just left may still hold its slot for a moment (its thread ends after the
#: close); a newcomer waits this long for it
ADMIT_GRACE_S = 3.0
BENCH, CONTROLLER, TOOL = "bench", "controller", "tool"
#: plant node + one spare (a probe opened while the plant's bus closes); one controller; one
#: measurement/calibration tool (an XCP master)
ROLE_LIMITS = {BENCH: 2, CONTROLLER: 1, TOOL: 1}
WS_PROTOCOLS = ("can.binary+json.v1", "can.json.v1")
#: the hubs this process hosts, by port: a bench client here attaches without a socket
_HOSTED: dict[int, LoopbackHub] = {}
_HOSTED_LOCK = threading.Lock()


class Refused(Exception):
    """A request the hub answers with ``status`` and nothing else."""

    def __init__(self, status: HTTPStatus, why: str) -> None:
        super().__init__(f"{status.value} {why}")
        self.status = status


def read_head(sock: socket.socket, deadline: float) -> bytes:
    """The request line and headers, read within ``deadline`` and ``MAX_HEADER_BYTES``."""
    buf = b""
    while b"\r\n\r\n" not in buf:
        left = deadline - time.monotonic()
        if left <= 0:
            raise Refused(HTTPStatus.REQUEST_TIMEOUT, "request not complete in time")
        if len(buf) > MAX_HEADER_BYTES:
            raise Refused(HTTPStatus.REQUEST_HEADER_FIELDS_TOO_LARGE, "headers too long")
        sock.settimeout(left)
        try:
            chunk = sock.recv(4096)
        except TimeoutError:
            continue
        if not chunk:
            raise Refused(HTTPStatus.BAD_REQUEST, "connection closed mid-request")
        buf += chunk
    head, _, rest = buf.partition(b"\r\n\r\n")
    if len(head) > MAX_HEADER_BYTES:
        raise Refused(HTTPStatus.REQUEST_HEADER_FIELDS_TOO_LARGE, "headers too long")
    if rest:  # a WebSocket client waits for the 101 before it sends anything
        raise Refused(HTTPStatus.BAD_REQUEST, "data after the request headers")
    return head


def parse_head(head: bytes) -> tuple[str, str, dict[str, list[str]]]:
    """Method, target and headers (lower-case names, every value kept)."""
    lines = head.decode("latin-1").split("\r\n")
    parts = lines[0].split(" ")
    if len(parts) != 3 or parts[2] not in ("HTTP/1.1", "HTTP/1.0"):
        raise Refused(HTTPStatus.BAD_REQUEST, "bad request line")
    headers: dict[str, list[str]] = {}
    for line in lines[1:]:
        name, sep, value = line.partition(":")
        if not sep or not name or name != name.strip():
            raise Refused(HTTPStatus.BAD_REQUEST, "bad header line")
        headers.setdefault(name.lower(), []).append(value.strip())
    return parts[0], parts[1], headers


def _one(headers: dict[str, list[str]], name: str) -> str:
    values = headers.get(name, [])
    if len(values) != 1:
        raise Refused(HTTPStatus.BAD_REQUEST, f"needs exactly one {name} header")
    return values[0]


def check_upgrade(headers: dict[str, list[str]]) -> tuple[str, str]:
    """The WebSocket key and sub-protocol of a valid RFC 6455 upgrade request."""
    if "origin" in headers:
        raise Refused(HTTPStatus.FORBIDDEN, "a browser (Origin header)")
    if _one(headers, "upgrade").lower() != "websocket":
        raise Refused(HTTPStatus.BAD_REQUEST, "not a WebSocket upgrade")
    if "upgrade" not in [t.strip().lower() for t in _one(headers, "connection").split(",")]:
        raise Refused(HTTPStatus.BAD_REQUEST, "not a WebSocket upgrade")
    if _one(headers, "sec-websocket-version") != "13":
        raise Refused(HTTPStatus.BAD_REQUEST, "WebSocket version is not 13")
    key = _one(headers, "sec-websocket-key")
    try:
        if len(base64.b64decode(key, validate=True)) != 16:
            raise ValueError(key)
    except (ValueError, binascii.Error):
        raise Refused(HTTPStatus.BAD_REQUEST, "bad Sec-WebSocket-Key") from None
    offered = [p.strip() for v in headers.get("sec-websocket-protocol", []) for p in v.split(",")]
    chosen = next((p for p in WS_PROTOCOLS if p in offered), None)
    if chosen is None:
        raise Refused(HTTPStatus.BAD_REQUEST, "no can.*json.v1 WebSocket protocol offered")
    return key, chosen


def send_status(sock: socket.socket, status: HTTPStatus) -> None:
    """A status line and no body: nothing a reader could take for content."""
    with contextlib.suppress(OSError):
        sock.settimeout(1.0)
        sock.sendall(f"HTTP/1.1 {status.value} {status.phrase}\r\nContent-Length: 0\r\n"
                     "Connection: close\r\n\r\n".encode("ascii"))


class _Handler(socketserver.BaseRequestHandler):
    server: _Server

    def handle(self) -> None:
        hub = self.server.hub
        sock: socket.socket = self.request
        try:
            role, key, protocol = hub.check(sock)
        except Refused as r:
            log.debug("hub refused %s: %s", self.client_address, r)
            send_status(sock, r.status)
            return
        except OSError:
            return
        finally:
            hub.pending.release()
        if not hub.take_slot(role):
            send_status(sock, HTTPStatus.CONFLICT)
            return
        try:
            hub.serve_peer(sock, role, key, protocol)
        finally:
            hub.free_slot(role)


class _Server(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True  # loopback:PORT again right after a run (TIME_WAIT)
    hub: LoopbackHub

    def verify_request(self, request: Any, client_address: Any) -> bool:
        return self.hub.pending.acquire(blocking=False)

    def handle_error(self, request: Any, client_address: Any) -> None:
        # socketserver would print a traceback on the runner's stderr for a peer that
        # vanished mid-answer; that is the peer's business, not the run's
        log.debug("hub: connection from %s failed", client_address, exc_info=True)


class LoopbackHub:
    """The bench's hub on 127.0.0.1: one relay (:mod:`.relay`), a secret address per role."""

    def __init__(self, port: int = 0, secret_file: Path | None = None) -> None:
        """``port`` 0: an ephemeral one; else the port both terminals name (``loopback:PORT``).
        ``secret_file``: where to leave the controller's secret (0600) for a controller the
        runner does not start; removed again by :meth:`close`."""
        self._tokens = {role: secrets.token_urlsafe(32) for role in ROLE_LIMITS}
        # what a peer's bus response names (python-can-remote's client keeps it as channel_info)
        self._channel_info = f"ahs2-bench hub {uuid.uuid4().hex[:12]}"
        self.pending = threading.BoundedSemaphore(MAX_PENDING)
        self._slots = threading.Condition()
        self._live = dict.fromkeys(ROLE_LIMITS, 0)
        self._closing = False
        self.clients: list[PeerProtocol] = []
        self.relay = Relay()
        try:
            self._server = _Server((LOOPBACK_HOST, port), _Handler)
        except OSError as exc:
            raise BusOpenError(
                f"cannot host the loopback hub on {LOOPBACK_HOST}:{port}: {exc}"
            ) from exc
        self._server.hub = self
        self.port: int = self._server.server_address[1]
        self.secret_file = secret_file
        if secret_file is not None:  # after the bind: a port in use keeps its owner's file
            try:
                write_secret(secret_file, self._tokens[CONTROLLER])
                write_secret(tool_secret_file(secret_file), self._tokens[TOOL])
            except (OSError, HubSecretError) as exc:
                self._server.server_close()
                raise BusOpenError(f"cannot write the loopback hub's secret: {exc}") from exc
        with _HOSTED_LOCK:
            _HOSTED[self.port] = self
        self._thread = threading.Thread(  # a short poll: close() returns at once
            target=self._server.serve_forever, args=(0.05,), name="loopback-hub", daemon=True
        )
        self._thread.start()

    @property
    def spec(self) -> BusSpec:
        """The bench's own clients (the plant node)."""
        return loopback_spec(self.port, self._tokens[BENCH])

    @property
    def controller_spec(self) -> BusSpec:
        """The controller's address (its secret goes to the child's environment, not argv)."""
        return loopback_spec(self.port, self._tokens[CONTROLLER])

    @property
    def tool_spec(self) -> BusSpec:
        """The measurement tool's address (an XCP master on the run's bus)."""
        return loopback_spec(self.port, self._tokens[TOOL])

    def check(self, sock: socket.socket) -> tuple[str, str, str]:
        """Role, WebSocket key and sub-protocol of an acceptable upgrade; else ``Refused``."""
        method, target, headers = parse_head(read_head(sock, time.monotonic() +
                                                       HANDSHAKE_TIMEOUT_S))
        if method != "GET":
            raise Refused(HTTPStatus.METHOD_NOT_ALLOWED, f"method {method[:16]!r}")
        got = target.encode("latin-1")
        # compare with every role's path, always, in constant time: no early exit to time
        matches = [role for role, token in self._tokens.items()
                   if hmac.compare_digest(got, f"/{token}/".encode("ascii"))]
        if not matches:
            raise Refused(HTTPStatus.NOT_FOUND, "no such path")
        key, protocol = check_upgrade(headers)
        return matches[0], key, protocol

    def take_slot(self, role: str) -> bool:
        deadline = time.monotonic() + ADMIT_GRACE_S
        with self._slots:
            while self._live[role] >= ROLE_LIMITS[role]:
                left = deadline - time.monotonic()
                if left <= 0 or self._closing:
                    return False
                self._slots.wait(left)
            self._live[role] += 1
            return True

    def free_slot(self, role: str) -> None:
        with self._slots:
            self._live[role] -= 1
            self._slots.notify_all()

    def serve_peer(self, sock: socket.socket, role: str, key: str, protocol: str) -> None:
        """Answer the upgrade, then run can_remote's frame protocol until the peer leaves."""
        sock.settimeout(HANDSHAKE_TIMEOUT_S)  # until its bus request has come
        # a frame is a few dozen bytes: Nagle + delayed ACK would hold each one ~40 ms
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.sendall(
            "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Accept: {get_accept_key(key)}\r\n"
            f"Sec-WebSocket-Protocol: {protocol}\r\n\r\n".encode("ascii")
        )
        try:
            peer = PeerProtocol(self._channel_info, self.relay,
                                WebSocket(None, protocol, sock=sock), HANDSHAKE_TIMEOUT_S)
        except Exception as exc:  # can_remote raises what json/socket/python-can raise
            log.debug("hub: %s peer failed its bus request: %s", role, exc)
            return
        try:
            if not peer.connect(self._admit):
                return  # the hub is closing
            # can_remote waits for a frame with select(), so this bounds only a write to a
            # peer whose socket stays full (the relay then drops it) and a frame stalled
            # half-sent
            sock.settimeout(SEND_TIMEOUT_S)
            peer.run()
        finally:
            with self._slots:
                if peer in self.clients:
                    self.clients.remove(peer)
            self.relay.remove(peer)

    def _admit(self, peer: PeerProtocol) -> bool:
        """Register a peer about to get its bus response (and so be connected) under the lock
        close() takes; False if close() already ran."""
        with self._slots:
            if self._closing:
                return False
            self.clients.append(peer)
            self.relay.add(peer)
            return True

    def attach(self) -> LocalPeer:
        """A bench client in this process, on the relay without a socket (the plant node:
        no WebSocket client, no reader thread between its sends and the controller's socket).
        It takes a bench slot like a socket client."""
        if not self.take_slot(BENCH):
            raise BusOpenError(f"loopback hub on {LOOPBACK_HOST}:{self.port}: the bench's "
                               f"{ROLE_LIMITS[BENCH]} clients are all connected")
        with self._slots:  # close() detaches what is on the relay once it is closing
            if not self._closing:
                return LocalPeer(self.relay, lambda: self.free_slot(BENCH))
        self.free_slot(BENCH)
        raise BusOpenError(f"loopback hub on {LOOPBACK_HOST}:{self.port} is closed")

    def close(self) -> None:
        with self._slots:
            if self._closing:
                return
            self._closing = True
            self._slots.notify_all()
        # close the peers' connections too, as the end of the process would: a controller
        # in another process then sees the hub go (and may rejoin the next one)
        with self._slots:
            peers = list(self.clients)
        for client in peers:
            with contextlib.suppress(Exception):
                client.close()
        for peer in self.relay.peers:
            if isinstance(peer, LocalPeer):
                peer.detach()
        with _HOSTED_LOCK:
            if _HOSTED.get(self.port) is self:
                del _HOSTED[self.port]
        self._server.shutdown()
        self._server.server_close()
        self._thread.join(timeout=2.0)
        if self.secret_file is not None:
            remove_secret(self.secret_file, self._tokens[CONTROLLER])
            remove_secret(tool_secret_file(self.secret_file), self._tokens[TOOL])


def attach_local(spec: BusSpec) -> can.BusABC | None:
    """The bench's own client of a hub this process hosts, attached in-process (``spec`` is
    that hub's, with the bench's secret); None for any other spec, which then connects over
    the socket as every other process must."""
    if spec.hub_port is None or spec.secret is None:
        return None
    with _HOSTED_LOCK:
        hub = _HOSTED.get(spec.hub_port)
    if hub is None or not hmac.compare_digest(spec.secret.encode(),
                                              hub._tokens[BENCH].encode()):
        return None
    return hub.attach()


def announce(hub: LoopbackHub) -> None:
    """Say where a controller started by hand finds the secret (stderr, one line)."""
    print(f"loopback:{hub.port}: hub on {LOOPBACK_HOST}:{hub.port}; the controller's secret "
          f"is in {hub.secret_file} (python -m controller --bus loopback:{hub.port} reads it)",
          file=sys.stderr)
