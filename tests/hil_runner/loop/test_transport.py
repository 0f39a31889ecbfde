"""The bus transport's own bookkeeping (the lock-step itself: test_lockstep.py)."""

from __future__ import annotations

from pathlib import Path

import can
import pytest

from dbc.codec import Codec
from hil_runner.loop.canlog import CanLog
from hil_runner.loop.transport import BusTransport


class _FailingBus(can.BusABC):
    """Takes ``ok`` frames, then fails the way a bus that went away does."""

    def __init__(self, ok: int) -> None:
        super().__init__(channel="test")
        self.ok, self.sent = ok, 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.sent == self.ok:
            raise can.CanOperationError("bus gone")
        self.sent += 1

    def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
        return None, False


def test_frames_sent_before_a_failing_send_stay_in_the_log(tmp_path: Path) -> None:
    codec = Codec()
    log = CanLog(tmp_path, channel="test")
    bus = _FailingBus(ok=2)
    transport = BusTransport(bus, codec, log, "test", response_timeout_s=0.05)
    frames = [codec.encode("PLANT_BATTERY", {"Soc": 0.5, "BattVoltage": 300.0,
                                             "BattCurrent": 0.0}, counter=k) for k in range(4)]
    with pytest.raises(can.CanOperationError):
        transport.exchange(0, frames)
    log.close()
    assert log.kept is not None
    assert [r[4] for r in log.kept.rows] == [bytes(f.data) for f in frames[:2]]
    bus.shutdown()
