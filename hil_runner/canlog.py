"""Every run's CAN traffic, written with python-can's own writers.

Two files per run: ``can.blf`` (Vector BLF, opens in CANalyzer/CANoe and replays
with python-can) and ``can.log`` (candump format, for can-utils' canplayer).
"""

from __future__ import annotations

from pathlib import Path

import can


class CanLog:
    def __init__(self, directory: Path | None) -> None:
        self._writers: list[can.Listener] = []
        if directory is not None:
            directory.mkdir(parents=True, exist_ok=True)
            self._writers = [
                can.BLFWriter(directory / "can.blf"),
                can.CanutilsLogWriter(directory / "can.log", channel="vcan0"),
            ]
        self.frames = 0

    def write(self, msg: can.Message) -> None:
        self.frames += 1
        for w in self._writers:
            w.on_message_received(msg)

    def close(self) -> None:
        for w in self._writers:
            w.stop()
        self._writers = []
