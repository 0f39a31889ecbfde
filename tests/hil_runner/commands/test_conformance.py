"""hil-run conformance against real processes on the loopback hub: the Python controller
passes every case, and each misbehaviour of the broken double fails its own case."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import pytest

from controller.hubsecret import HUB_SECRET_ENV
from controller.interface import STRATEGIES
from dbc.codec import Codec
from hil_runner.commands.conformance.cases import judge
from hil_runner.commands.conformance.tester import ConformanceConfig, ConformanceSession
from hil_runner.commands.conformance.verdict import CASE_NAMES, CaseResult, Contract
from hil_runner.loop.buses import LoopbackHub, open_bus

#: Timing is judged in benchmarks, not in tests on a shared machine: a deadline far above
#: scheduling noise, and far below the late double's 250 ms. The waits (a step's answer,
#: the listening after a refused start or a shutdown) are stretched for the same reason: a
#: loaded 2-core runner has delayed a Python controller's answer by more than the 0.5 s
#: default probe. A longer wait only makes a "no answer" case stricter.
DEADLINE_MS = 100.0
WINDOW_S = 5.0
PROBE_S = 1.5
DOUBLE = Path(__file__).resolve().parents[2] / "doubles" / "broken_controller.py"


def _double() -> ModuleType:
    spec = importlib.util.spec_from_file_location("broken_controller", DOUBLE)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


MISBEHAVIOURS: dict[str, str] = _double().MISBEHAVIOURS
#: What else fails, and why: content is only trusted with a good CRC and inside the DBC
#: ranges, so those two leave nothing to judge the answers by; a controller that never
#: sees stale data fails every stale-data reaction.
ALSO_FAILS = {
    # an announced XCP that never answers CONNECT: none of the XCP cases can pass
    "xcp-silent": {"xcp.upload", "xcp.daq", "xcp.download"},
    "wrong-crc": {"e2e.counter", "step_echo", "deadline", "command_ranges",
                  "reaction.stale_frame", "reaction.corrupted_frame",
                  "reaction.missing_frame", "recovery"},
    "out-of-range": {"step_echo", "deadline", "reaction.stale_frame",
                     "reaction.corrupted_frame", "reaction.missing_frame", "recovery"},
    "ignore-stale": {"reaction.corrupted_frame", "reaction.missing_frame"},
    # the good start after the probes is never answered with its nonce: no session, no steps
    "stale-nonce": {"handshake.wrong_dbc_refused", "e2e.counter", "step_echo", "deadline",
                    "command_ranges", "reaction.stale_frame", "reaction.corrupted_frame",
                    "reaction.missing_frame", "reaction.silent_plant", "recovery",
                    "xcp.connect", "xcp.upload", "xcp.daq", "xcp.download"},
}
XCP_CASES = [n for n in CASE_NAMES if n.startswith("xcp.")]


@pytest.fixture()
def hub() -> Iterator[LoopbackHub]:
    h = LoopbackHub()
    yield h
    h.close()


def _conformance(hub: LoopbackHub, cmd: list[str], tmp_path: Path) -> list[CaseResult]:
    log = open(tmp_path / "controller.log", "wb")  # noqa: SIM115 - closed below
    # lock-step: freshness on step time (as runs do), so a stalled machine cannot make data
    # stale that the schedule kept fresh
    # as the runner starts its controller: the hub's secret in the environment, not argv
    env = {**os.environ, HUB_SECRET_ENV: str(hub.controller_spec.secret)}
    proc = subprocess.Popen([*cmd, "--bus", f"loopback:{hub.port}", "--step-clock-ms", "100"],
                            stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                            env=env)
    bus = open_bus(hub.spec)
    try:
        cfg = ConformanceConfig(deadline_ms=DEADLINE_MS, window_s=WINDOW_S, probe_s=PROBE_S)
        tester = ConformanceSession(bus, "loopback", cfg, exit_code=proc.poll)
        trace = tester.run()
        return judge(trace, Contract.from_codec(Codec(), DEADLINE_MS), tester.schedule)
    finally:
        bus.shutdown()
        if proc.poll() is None:
            proc.terminate()
        proc.wait(timeout=10)
        log.close()


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_python_controller_passes_every_case(
    hub: LoopbackHub, tmp_path: Path, strategy: str
) -> None:
    results = _conformance(hub, [sys.executable, "-m", "controller", "--strategy", strategy],
                           tmp_path)
    assert [r.name for r in results] == list(CASE_NAMES)
    failed = [r.text() for r in results if not r.passed]
    assert not failed, failed
    assert all("\n" not in r.line for r in results)
    # started without --xcp: the XCP cases say they did not apply, and why
    skipped = [r for r in results if r.skipped]
    assert [r.name for r in skipped] == XCP_CASES
    assert all("announces no XCP (CTRL_HELLO.HelloXcp = 0)" in r.line for r in skipped)


def test_python_controller_with_xcp_passes_the_xcp_cases(hub: LoopbackHub, tmp_path: Path) -> None:
    results = _conformance(
        hub, [sys.executable, "-m", "controller", "--strategy", "ecms", "--xcp"], tmp_path)
    by_name = {r.name: r for r in results}
    failed = [r.text() for r in results if not r.passed or r.skipped]
    assert not failed, failed
    assert "from step 21 on" in by_name["xcp.download"].line


@pytest.mark.parametrize("how", sorted(MISBEHAVIOURS))
def test_each_misbehaviour_fails_its_own_case(hub: LoopbackHub, tmp_path: Path, how: str) -> None:
    results = _conformance(
        hub, [sys.executable, str(DOUBLE), "--misbehave", how, "--strategy", "rb"], tmp_path)
    failed = {r.name for r in results if not r.passed}
    assert failed == {MISBEHAVIOURS[how]} | ALSO_FAILS.get(how, set()), [
        r.text() for r in results if not r.passed]
    # the session itself worked, so the verdicts are about the misbehaviour
    by_name = {r.name: r for r in results}
    assert by_name["handshake.hello"].passed and by_name["shutdown"].passed
