"""controller/wsfast.py: can_remote's WebSocket frames, fewer system calls, same bytes."""

from __future__ import annotations

import socket
from collections.abc import Iterator

import can
import pytest
from can_remote.protocol import RemoteProtocolBase
from can_remote.websocket import WebSocket, WebsocketClosed

from controller.wsfast import BufferedWebSocket, adopt, binary_payload, frame_bytes, send_frames

PROTOCOL = "can.binary+json.v1"


@pytest.fixture()
def pair() -> Iterator[tuple[socket.socket, socket.socket]]:
    a, b = socket.socketpair()
    a.settimeout(2.0)
    b.settimeout(2.0)
    yield a, b
    a.close()
    b.close()


def _written_by_can_remote(payload: bytearray | str, mask: bool) -> bytes:
    """What can_remote's own ``WebSocket.send`` writes for ``payload``."""
    a, b = socket.socketpair()
    with a, b:
        ws = WebSocket(None, PROTOCOL, sock=a)
        ws.mask = mask
        ws.send(payload)
        a.close()  # so the read below ends with the frame
        out = b""
        while chunk := b.recv(65536):
            out += chunk
        return out


def _unmask(frame: bytes) -> tuple[bytes, bytes]:
    """(header without the mask bit and key, payload) of one masked frame."""
    n = frame[1] & 0x7F
    head_len = 2 + (2 if n == 126 else 8 if n == 127 else 0)
    key = frame[head_len:head_len + 4]
    body = frame[head_len + 4:]
    head = bytes([frame[0], frame[1] & 0x7F]) + frame[2:head_len]
    return head, bytes(c ^ key[i % 4] for i, c in enumerate(body))


@pytest.mark.parametrize("payload", [bytearray(23), bytearray(range(200)), "x" * 70000, ""],
                         ids=["frame", "126", "127", "empty-text"])
def test_a_server_frame_is_can_remotes_byte_for_byte(payload: bytearray | str) -> None:
    assert frame_bytes(payload, mask=False) == _written_by_can_remote(payload, mask=False)


@pytest.mark.parametrize("payload", [bytearray(range(23)), "hello, hub", bytearray(300)])
def test_a_client_frame_unmasks_to_can_remotes(payload: bytearray | str) -> None:
    ours, theirs = frame_bytes(payload, mask=True), _written_by_can_remote(payload, mask=True)
    assert ours[1] & 0x80 and len(ours) == len(theirs)
    assert _unmask(ours) == _unmask(theirs)
    assert frame_bytes(payload, mask=True)[2:6] != ours[2:6] or len(payload) == 0  # fresh keys


def test_buffered_reads_frames_split_and_merged_anyhow(
        pair: tuple[socket.socket, socket.socket]) -> None:
    a, b = pair
    reader = WebSocket(None, PROTOCOL, sock=b)
    assert adopt(reader) and type(reader) is BufferedWebSocket
    msgs = [can.Message(arbitration_id=0x100 + i, data=bytes([i] * 8), is_extended_id=False)
            for i in range(6)]
    stream = b"".join(frame_bytes(binary_payload(m, 1.5), mask=True) for m in msgs)
    # two and a half frames, then one byte, then the rest: every boundary case
    a.sendall(stream[:60])
    proto = RemoteProtocolBase(reader)
    first = proto.recv(timeout=1.0)
    assert isinstance(first, can.Message) and first.arbitration_id == 0x100
    a.sendall(stream[60:61])
    a.sendall(stream[61:])
    got = [first] + [proto.recv(timeout=1.0) for _ in range(5)]
    assert [(m.arbitration_id, bytes(m.data), m.timestamp) for m in got] == [
        (m.arbitration_id, bytes(m.data), 1.5) for m in msgs]
    assert not reader.wait(0.05)  # nothing left: the buffer is empty again
    a.close()
    with pytest.raises(WebsocketClosed):
        proto.recv(timeout=1.0)


def test_frames_sent_together_arrive_as_can_remote_reads_them(
        pair: tuple[socket.socket, socket.socket]) -> None:
    a, b = pair
    writer = WebSocket(None, PROTOCOL, sock=a)
    writer.mask = True  # a client's
    msgs = [can.Message(arbitration_id=0x200 + i, data=bytes([i]), is_extended_id=False)
            for i in range(3)]
    send_frames(writer, [binary_payload(m, 2.0) for m in msgs])
    plain = RemoteProtocolBase(WebSocket(None, PROTOCOL, sock=b))  # can_remote's own reader
    got = [plain.recv(timeout=1.0) for _ in msgs]
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [
        (m.arbitration_id, bytes(m.data)) for m in msgs]


def test_only_can_remotes_websocket_is_adopted() -> None:
    class Other:
        pass

    other = Other()
    assert not adopt(other) and type(other) is Other
    assert not adopt(None)
