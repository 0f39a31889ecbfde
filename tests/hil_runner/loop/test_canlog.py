"""The run's CAN log: the handshake and shutdown frames are in it, and its channel is the bus."""

from __future__ import annotations

from pathlib import Path

import can

from controller.calibration import Calibration
from dbc.codec import Codec
from hil_runner.loop.buses import bus_endpoint
from hil_runner.loop.canlog import CanLog
from hil_runner.loop.session import RunSpec, run_cycle
from plant.config import PlantConfig


def test_log_holds_handshake_and_names_its_channel(
    plant_config: PlantConfig, cal_file: tuple[Calibration, Path], tmp_path: Path
) -> None:
    cal, path = cal_file
    spec = RunSpec(cycle="ftp75", strategy="rb", duration_s=2.0)
    with bus_endpoint("loopback") as ep:
        res = run_cycle(spec, ep, plant_config=plant_config, calibration=cal,
                        calibration_path=path, out_dir=tmp_path)
    assert res.complete, res.error
    codec = Codec()
    names = [codec.name_of(m.arbitration_id) for m in can.LogReader(str(tmp_path / "can.log"))]
    assert names[0] == "BENCH_CONTROL" and "CTRL_HELLO" in names
    assert names.index("CTRL_HELLO") < names.index("PLANT_DEMAND")
    assert names[-1] == "BENCH_CONTROL"  # the shutdown
    text = (tmp_path / "can.log").read_text().splitlines()
    assert all(line.split()[1] == "loopback" for line in text)


def test_flush_also_flushes_what_is_registered(tmp_path: Path) -> None:
    log = CanLog(tmp_path, channel="offline", flush_s=0.0)
    seen = []
    log.on_flush(lambda: seen.append(1))
    log.write(can.Message(arbitration_id=0x100, data=b"\x01", timestamp=1.0))
    assert seen and "offline" in (tmp_path / "can.log").read_text()
    log.close()


def _frames(n: int) -> list[can.Message]:
    return [can.Message(arbitration_id=0x100 + k % 4, data=bytes([k % 256] * 8),
                        timestamp=1000.0 + 0.01 * k) for k in range(n)]


def test_a_bus_log_formats_and_flushes_only_between_steps(tmp_path: Path) -> None:
    from hil_runner.loop.canlog import DRAIN_FRAMES

    ref = CanLog(tmp_path / "ref", channel="loopback", batched=False)
    bus = CanLog(tmp_path / "bus", channel="loopback", flush_s=0.0, flush_in_write=False)
    seen: list[int] = []
    bus.on_flush(lambda: seen.append(1))
    frames = _frames(3 * DRAIN_FRAMES + 5)
    for k, m in enumerate(frames):
        ref.write(m)
        bus.write(m)  # a step's exchange: nothing is formatted or flushed here
        assert not seen and bus.pending, k
        if k == DRAIN_FRAMES - 2:  # not enough waiting: a boundary formats nothing yet...
            bus._flush_s = 1e9
            bus.between_steps()
            assert bus.pending == DRAIN_FRAMES - 1
        if k == DRAIN_FRAMES:  # ...then one batch, and the flush when it is due
            bus.between_steps()
            assert not bus.pending and not seen
            bus._flush_s = 0.0
    bus.between_steps()
    assert seen == [1] and not bus.pending
    ref.close()
    bus.close()
    for name in ("can.log", "can.blf"):  # the same bytes as python-can frame by frame
        assert (tmp_path / "bus" / name).read_bytes() == (tmp_path / "ref" / name).read_bytes()


def test_write_plain_keeps_and_writes_what_write_does(tmp_path: Path) -> None:
    """The offline fast path's entry: the same files and kept rows as ``write`` (a frame
    longer than 8 bytes too, which ``write`` hands to python-can's writers), and no flush
    until the caller asks for one."""
    frames = _frames(700)
    frames[300] = can.Message(arbitration_id=0x123, data=bytes(range(12)), dlc=12,
                              timestamp=frames[300].timestamp)
    ref = CanLog(tmp_path / "ref", channel="offline", batched=False)
    fast = CanLog(tmp_path / "fast", channel="offline", flush_s=0.0)
    seen: list[int] = []
    fast.on_flush(lambda: seen.append(1))
    for k, m in enumerate(frames[:100]):
        ref.write(m)
        fast.write_plain(m)  # a flush is due all the time, yet none is made here
        assert not seen and fast.pending == k + 1, k
    fast.flush_if_due()
    assert seen == [1] and fast.pending == 0
    for k, m in enumerate(frames[100:], start=100):
        ref.write(m)
        fast.write_plain(m)
        if k % 6 == 5:
            fast.flush_if_due()  # once a step
    assert fast.frames == ref.frames == len(frames)
    assert fast.kept is not None and ref.kept is not None
    assert fast.kept.rows == ref.kept.rows
    ref.close()
    fast.close()
    for name in ("can.log", "can.blf"):
        assert (tmp_path / "fast" / name).read_bytes() == (tmp_path / "ref" / name).read_bytes()
    # the BLF (zlib level BLF_COMPRESSION_LEVEL) reads back as the frames written (a
    # classic CAN_MESSAGE object holds 8 bytes)
    back = [(m.arbitration_id, bytes(m.data))
            for m in can.BLFReader(tmp_path / "fast" / "can.blf")]
    assert back == [(r[1], r[4][:8]) for r in fast.kept.rows]
