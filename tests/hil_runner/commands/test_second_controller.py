"""One controller per session, end to end on the loopback hub: a client that injects
valid-CRC commands, and a second controller answering the same start, both end the run
with a named error, a nonzero exit and complete: false (the results so far kept)."""

from __future__ import annotations

import contextlib
import json
import re
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

import hil_runner.commands.run as run_command
from dbc.codec import Codec
from hil_runner.cli import main
from hil_runner.loop import hub as hub_module
from hil_runner.loop.buses import BusEndpoint, open_bus

SHORT = ["--duration-s", "20", "--quiet", "--no-balance"]


class Injector:
    """A second python-can client on the run's bus: answers each PLANT_DEMAND with its own
    CTRL_COMMAND (engine off), good CRC, its own alive counter -- the issue's takeover."""

    def __init__(self, endpoint: BusEndpoint) -> None:
        self.bus = open_bus(endpoint.spec)  # the spec the runner yields, whatever its format
        self.codec = Codec()
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        demand = self.codec.frame_id("PLANT_DEMAND")
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.05)
            if msg is None or msg.arbitration_id != demand:
                continue
            step = int(self.codec.decode(msg).signals["Step"])
            self.bus.send(self.codec.encode("CTRL_COMMAND", {
                "EngineOnReq": 0, "ModeReq": 1, "CmdStep": step, "EngSpeedReq": 0.0,
                "EngTorqueReq": 0.0}))
            self.sent += 1

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.bus.shutdown()


def test_injected_valid_commands_end_the_run(tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    real = run_command.bus_endpoint
    injectors: list[Injector] = []

    @contextlib.contextmanager
    def with_injector(name: str) -> Iterator[BusEndpoint | None]:
        with real(name) as endpoint:
            assert endpoint is not None
            injectors.append(Injector(endpoint))
            try:
                yield endpoint
            finally:
                injectors[-1].stop()

    monkeypatch.setattr(run_command, "bus_endpoint", with_injector)
    out = tmp_path / "run"
    code = main(["cycle", "ftp75", "--strategy", "rb", "--bus", "loopback", "--out", str(out),
                 *SHORT])
    assert code == 1 and injectors and injectors[0].sent > 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is False and "ForeignFrameError" in summary["reason"]
    assert "CTRL_COMMAND" in summary["reason"] and "second source" in summary["reason"]
    run = json.loads((out / "ftp75_rb" / "run.json").read_text())
    assert run["complete"] is False and (out / "ftp75_rb" / "timeseries.csv").exists()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_the_hub_admits_one_controller_and_the_run_names_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The issue's case (two controllers on one loopback:PORT: labelled rb, MPG mixed): the
    hub lets exactly one controller in (docs/reliability.md, threat model), the other is
    refused, and the run is labelled with the strategy that really drove it. Two controllers
    that do reach one session (a trusted bus such as vcan0) are ended by the session guard:
    tests/hil_runner/loop/test_guard.py and test_handshake.py."""
    # the hub waits this long for a leaving peer's slot before it refuses the other: well
    # inside the run (lock-step runs at CPU speed: 300 s of FTP-75 can take under 3 s)
    monkeypatch.setattr(hub_module, "ADMIT_GRACE_S", 0.5)
    port = _free_port()
    procs = []
    for strategy in ("rb", "ecms"):
        log = open(tmp_path / f"{strategy}.log", "wb")  # noqa: SIM115 - closed below
        procs.append((subprocess.Popen(
            [sys.executable, "-m", "controller", "--strategy", strategy, "--bus",
             f"loopback:{port}", "--step-clock-ms", "100", "--wait-for-bus-s", "30"],
            stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT), log))
    try:
        time.sleep(1.0)  # both wait for the hub, as a second terminal would
        out = tmp_path / "ext"
        # long enough for the other to outlast the hub's grace for a leaving peer and be
        # refused
        code = main(["cycle", "ftp75", "--controller", "external", "--bus", f"loopback:{port}",
                     "--hello-timeout-s", "20", "--out", str(out), "--quiet", "--no-balance",
                     "--duration-s", "300"])
    finally:
        for p, log in procs:
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)
            log.close()
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    (run,) = summary["runs"]
    logs = {s: (tmp_path / f"{s}.log").read_text() for s in ("rb", "ecms")}
    steps = {s: [int(n) for n in re.findall(r"stopped after (\d+) steps", text)]
             for s, text in logs.items()}
    drove = [s for s, n in steps.items() if n and n[0] > 0]
    # exactly one drove the run, the run says which, and the other was told it was refused
    assert drove == [run["strategy"]], (logs, run["strategy"])
    other = "ecms" if run["strategy"] == "rb" else "rb"
    assert "refused this client" in logs[other], logs[other]
    assert "Traceback" not in logs[other]
