"""python-can-remote's WebSocket with fewer system calls per CAN frame; same bytes on the wire.

can_remote (0.3) reads a frame with a ``select`` and two or three ``recv`` calls (header,
mask, payload), and writes each CAN frame with a ``sendall`` of its own, a client's after
masking it byte by byte in Python. On the loopback hub a step's four state frames and two
answers then cost some twenty system calls on each side (docs/performance.md, "Loopback
round trip"). Here:

- :class:`BufferedWebSocket` reads whatever the socket holds into a buffer and takes frames
  from it: one ``recv`` for a burst of frames, no ``select`` while a frame is buffered;
- :func:`send_frames` writes several WebSocket messages with one ``sendall`` (the frames
  are the ones ``WebSocket.send`` would write, one after another; a client's each masked
  with a fresh random key, as RFC 6455 asks).

Both rely on can_remote's ``WebSocket`` internals (``socket``, ``_send_lock``, ``closed``,
``mask``); :func:`adopt` checks they are there and otherwise leaves the object as it was.
Used by the hub (``hil_runner/loop/hub.py``, ``relay.py``) and the controller's loopback
client (:mod:`.hubsecret`).
"""

from __future__ import annotations

import os
import select
import struct
from collections.abc import Iterable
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
)
from can_remote.websocket import WebSocket, WebsocketClosed

__all__ = ["BufferedWebSocket", "adopt", "binary_payload", "frame_bytes", "send_frames",
           "send_messages"]

BINARY, TEXT = 0x2, 0x1
FIN = 0x80
READ_SIZE = 65536
_INTERNALS = ("socket", "_send_lock", "closed", "mask")


def frame_bytes(payload: bytes | bytearray | str, mask: bool) -> bytes:
    """One WebSocket message as ``WebSocket.send`` frames it: binary for bytes, text for str;
    masked (a client's) with a random key when ``mask``."""
    if isinstance(payload, str):
        opcode, data = TEXT, payload.encode("utf-8")
    else:
        opcode, data = BINARY, bytes(payload)
    n = len(data)
    if n <= 125:
        head = bytes((FIN | opcode, n | (0x80 if mask else 0)))
    elif n <= 65535:
        head = bytes((FIN | opcode, 126 | (0x80 if mask else 0))) + struct.pack(">H", n)
    else:
        head = bytes((FIN | opcode, 127 | (0x80 if mask else 0))) + struct.pack(">Q", n)
    if not mask:
        return head + data
    key = os.urandom(4)
    if not n:
        return head + key
    stream = (key * (n // 4 + 1))[:n]
    masked = (int.from_bytes(data, "big") ^ int.from_bytes(stream, "big")).to_bytes(n, "big")
    return head + key + masked


def send_frames(ws: WebSocket, payloads: Iterable[bytes | bytearray | str]) -> None:
    """The payloads as WebSocket messages, in order, in one ``sendall``."""
    out = b"".join(frame_bytes(p, ws.mask) for p in payloads)
    with ws._send_lock:
        if not ws.closed:
            ws.socket.sendall(out)


class BufferedWebSocket(WebSocket):
    """Reads ahead: a frame already in the buffer needs no system call."""

    _rbuf: bytearray
    _rpos: int

    def wait(self, timeout: float | None = None) -> bool:
        if self._rpos < len(self._rbuf):
            return True
        return len(select.select([self.socket], [], [], timeout)[0]) > 0

    def _read_exactly(self, n: int) -> bytearray:
        buf, pos = self._rbuf, self._rpos
        while len(buf) - pos < n:
            chunk = self.socket.recv(READ_SIZE)
            if not chunk:
                raise WebsocketClosed(1006, "Socket closed unexpectedly")
            if pos:  # keep only what is not read yet
                del buf[:pos]
                pos = 0
            buf += chunk
        out = buf[pos:pos + n]
        pos += n
        if pos == len(buf):
            buf.clear()
            pos = 0
        self._rpos = pos
        return out


def adopt(ws: Any) -> bool:
    """Make an open can_remote ``WebSocket`` a :class:`BufferedWebSocket` (before it has read
    anything of its own: can_remote's reads take no more than they need, so nothing is
    buffered elsewhere). False, and ``ws`` unchanged, if it is not the WebSocket expected."""
    if type(ws) is BufferedWebSocket:
        return True
    if type(ws) is not WebSocket or not all(hasattr(ws, a) for a in _INTERNALS):
        return False
    ws._rbuf = bytearray()
    ws._rpos = 0
    ws.__class__ = BufferedWebSocket
    return True


def binary_payload(msg: can.Message, stamp: float) -> bytearray:
    """can_remote's ``send_msg`` payload on the binary sub-protocol for ``msg`` stamped
    ``stamp`` (the same bytes)."""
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


def send_messages(bus: can.BusABC, msgs: list[can.Message]) -> None:
    """``bus.send`` for each of ``msgs``; on a can_remote bus speaking the binary protocol
    with an adopted WebSocket, all of them in one write."""
    proto = getattr(bus, "remote_protocol", None)
    ws = getattr(proto, "_ws", None)
    if len(msgs) < 2 or type(ws) is not BufferedWebSocket or not getattr(proto, "_use_binary",
                                                                         False):
        for m in msgs:
            bus.send(m)
        return
    send_frames(ws, [binary_payload(m, m.timestamp) for m in msgs])
