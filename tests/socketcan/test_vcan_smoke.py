"""Smoke test for a real SocketCAN vcan0 (see docs/vcan.md, scripts/vcan-env).

Skipped unless TEST_SOCKETCAN=1, like python-can's back2back tests.  Run it with

    TEST_SOCKETCAN=1 scripts/vcan-env -- python -m pytest -p no:cacheprovider tests/socketcan -v
"""

from __future__ import annotations

import os
import shutil
import subprocess
import time

import pytest

pytestmark = [
    pytest.mark.socketcan,
    pytest.mark.skipif(
        os.environ.get("TEST_SOCKETCAN") != "1",
        reason="needs a real vcan0: set TEST_SOCKETCAN=1 (see scripts/vcan-env)",
    ),
]

CHANNEL = os.environ.get("VCAN_CHANNEL", "vcan0")
N_FRAMES = 100
TIMEOUT_S = 10.0  # whole exchange; generous for a TCG-emulated guest


def test_vcan0_is_a_vcan_link() -> None:
    ip = shutil.which("ip")
    assert ip, "iproute2 'ip' not found"
    out = subprocess.run(
        [ip, "-details", "link", "show", CHANNEL],
        capture_output=True,
        text=True,
        timeout=10,
        check=True,
    ).stdout
    assert "link/can" in out, out
    assert "vcan" in out.split("link/can", 1)[1], out
    flags = out.split("<", 1)[1].split(">", 1)[0].split(",")
    assert "UP" in flags, out


def test_100_frames_between_two_buses() -> None:
    import can

    with (
        can.Bus(interface="socketcan", channel=CHANNEL, receive_own_messages=False) as tx,
        can.Bus(interface="socketcan", channel=CHANNEL, receive_own_messages=False) as rx,
    ):
        sent = [
            can.Message(
                arbitration_id=0x100 + i,
                data=bytes([i, (i * 7) & 0xFF, 0xA5, 0x5A, i ^ 0xFF]),
                is_extended_id=False,
            )
            for i in range(N_FRAMES)
        ]
        for msg in sent:
            tx.send(msg, timeout=1.0)

        received: list[can.Message] = []
        deadline = time.monotonic() + TIMEOUT_S
        while len(received) < N_FRAMES:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            msg = rx.recv(timeout=min(left, 1.0))
            if msg is not None:
                received.append(msg)

    assert len(received) == N_FRAMES, f"got {len(received)}/{N_FRAMES} frames in {TIMEOUT_S}s"
    for want, got in zip(sent, received, strict=True):
        assert got.arbitration_id == want.arbitration_id
        assert bytes(got.data) == bytes(want.data)
        assert got.channel == CHANNEL
