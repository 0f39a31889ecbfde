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
