"""Lock-step is deterministic: a bus run equals the offline run under CPU load and under
seeded faults, and a lost command is settled at once (issue 12)."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from controller.calibration import Calibration
from hil_runner.loop.buses import bus_endpoint
from hil_runner.loop.session import RunResult, RunSpec, run_cycle
from plant.config import PlantConfig

COMMAND_COLUMNS = ["engine_on", "mode", "engine_speed_rpm", "engine_torque_nm", "command_held"]


@contextmanager
def cpu_hogs(n: int) -> Iterator[None]:
    """``n`` CPU-bound processes beside the run (killed, by their pid, in finally)."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait()


def _run(spec: RunSpec, bus: str, cfg: PlantConfig, cal_file: tuple[Calibration, Path],
         out: Path | None = None) -> RunResult:
    cal, path = cal_file
    with bus_endpoint(bus) as ep:
        return run_cycle(spec, ep, plant_config=cfg, calibration=cal, calibration_path=path,
                         out_dir=out)


def _same(a: RunResult, b: RunResult) -> None:
    assert a.complete and b.complete, (a.error, b.error)
    assert a.summary["fuel_kg"] == b.summary["fuel_kg"]
    assert a.summary["soc_end"] == b.summary["soc_end"]
    assert a.timeseries[COMMAND_COLUMNS].equals(b.timeseries[COMMAND_COLUMNS])


def test_loopback_equals_offline_with_two_cpu_hogs_beside_it(
    plant_config: PlantConfig, cal_file: tuple[Calibration, Path]
) -> None:
    spec = RunSpec(cycle="ftp75", strategy="ecms", duration_s=90.0)
    off = _run(spec, "offline", plant_config, cal_file)
    with cpu_hogs(2):
        bus = _run(spec, "loopback", plant_config, cal_file)
    _same(off, bus)
    # the load shows in the timing (judged), not in the physics
    assert bus.summary["faults"]["commands_held"] == 0
    assert bus.summary["timing"]["steps"] == len(bus.timeseries) == 900


def test_seeded_faults_give_the_same_run_offline_and_on_loopback(
    plant_config: PlantConfig, cal_file: tuple[Calibration, Path]
) -> None:
    spec = RunSpec(cycle="ftp75", strategy="ecms", duration_s=30.0, seed=7,
                   faults=("drop=0.02", "corrupt=0.02", "dlc=0.01",
                           "delay=1ms..4ms,rate=0.3,dir=c2p"))
    off = _run(spec, "offline", plant_config, cal_file)
    with cpu_hogs(1):
        bus = _run(spec, "loopback", plant_config, cal_file)
    _same(off, bus)
    assert off.summary["faults"]["commands_held"] > 0  # the faults did bite
    fo, fb = off.summary["faults"], bus.summary["faults"]
    # the injector draws per direction in send order: the same faults on every bus
    assert fo["injected"] == fb["injected"]
    # Detection counters are not compared: on a real bus a delayed CTRL_DIAG can land after
    # the plant has moved on (lost) or behind the next frame (wrong_sequence), depending on
    # the scheduler. Both sides must still see the corrupted frames on both buses.
    for f in (fo, fb):
        for side in ("plant", "controller"):
            assert sum(c.get("crc_errors", 0) for c in f["detected"][side].values()) > 0, side


def test_a_lost_command_is_settled_by_its_diag_not_by_the_liveness_timeout(
    plant_config: PlantConfig, cal_file: tuple[Calibration, Path]
) -> None:
    # a lost command that waited for the liveness timeout would alone cost 60 s, ~20 times
    # the whole run even on a loaded machine: this bound is not a timing figure
    spec = RunSpec(cycle="ftp75", strategy="rb", duration_s=20.0, liveness_timeout_ms=60_000.0,
                   faults=("drop=0.05,msg=CTRL_COMMAND,dir=c2p",
                           "drop=0.05,msg=PLANT_DEMAND,dir=p2c"), seed=2)
    t0 = time.perf_counter()
    bus = _run(spec, "loopback", plant_config, cal_file)
    wall = time.perf_counter() - t0
    held = bus.summary["faults"]["commands_held"]
    assert bus.complete, bus.error
    assert held >= 10
    assert wall < 60.0, f"{held} lost commands took {wall:.0f} s: one waited the timeout"
    _same(_run(spec, "offline", plant_config, cal_file), bus)


def test_a_late_command_is_applied_and_counted_as_a_deadline_miss(
    plant_config: PlantConfig, cal_file: tuple[Calibration, Path], tmp_path: Path
) -> None:
    spec = RunSpec(cycle="ftp75", strategy="rb", duration_s=5.0, faults=("delay=15ms,dir=c2p",))
    off = _run(spec, "offline", plant_config, cal_file)
    bus = _run(spec, "loopback", plant_config, cal_file, tmp_path)
    _same(off, bus)
    for r in (off, bus):
        assert r.summary["faults"]["commands_held"] == 0
        assert r.summary["timing"]["misses"] == 50 == int(r.timeseries["deadline_miss"].sum())
    assert bus.timeseries["rtt_ms"].min() >= 15.0


@pytest.mark.parametrize("realtime", [False, True])
def test_schedule_statistics_are_reported(
    plant_config: PlantConfig, cal_file: tuple[Calibration, Path], realtime: bool
) -> None:
    spec = RunSpec(cycle="ftp75", strategy="rb", duration_s=2.0, realtime=realtime)
    t = _run(spec, "offline", plant_config, cal_file).summary["timing"]
    assert t["period_p50_ms"] is not None and t["period_max_ms"] >= t["period_p50_ms"]
    if realtime:
        # paced, not free-running (~1 ms a step); how close to 100 ms is a benchmark figure
        assert t["period_p50_ms"] > 50.0
        assert t["lateness_max_ms"] is not None and t["lagging_steps"] is not None
    else:
        assert t["lateness_max_ms"] is None


@pytest.mark.parametrize("faults", [(), ("dup=0.05",)])
def test_a_bus_run_decodes_each_controller_frame_once_without_faults(
    faults: tuple[str, ...], plant_config: PlantConfig, cal_file: tuple[Calibration, Path],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Without faults the guard takes the receiver's decode of the frame off the wire; with
    faults the receiver's frame may not be the wire's, and the guard decodes its own."""
    from dbc.codec import Codec

    decodes = {"CTRL_COMMAND": 0}
    decode = Codec.decode

    def counted(self: Codec, msg: object) -> object:
        d = decode(self, msg)  # type: ignore[arg-type]
        if d.name in decodes:
            decodes[d.name] += 1
        return d

    monkeypatch.setattr(Codec, "decode", counted)
    spec = RunSpec(cycle="ftp75", strategy="rb", duration_s=5.0, faults=faults, seed=2)
    res = _run(spec, "loopback", plant_config, cal_file)
    assert res.complete, res.error
    faults_s = res.summary["faults"]
    fed = faults_s["rx_counters"]["plant"]["CTRL_COMMAND"]["received"]  # after the fault layer
    sent = faults_s["controller"]["steps"]  # one command per step on the wire
    assert sent == 50 and (fed == sent) == (not faults)
    # (the controller decodes in its own process: these are the plant side's decodes alone)
    assert decodes["CTRL_COMMAND"] == (fed if not faults else fed + sent)
