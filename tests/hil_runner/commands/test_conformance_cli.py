"""hil-run conformance on the command line: external controller on loopback:PORT, JUnit,
exit code 0 only when every case passes."""

from __future__ import annotations

import socket
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from hil_runner.cli import main
from hil_runner.commands.conformance.verdict import CASE_NAMES

DOUBLE = Path(__file__).resolve().parents[2] / "doubles" / "broken_controller.py"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _external(tmp_path: Path, controller: list[str]) -> tuple[int, ET.Element]:
    port = _free_port()
    log = open(tmp_path / "controller.log", "wb")  # noqa: SIM115 - closed below
    proc = subprocess.Popen([*controller, "--bus", f"loopback:{port}", "--step-clock-ms", "100"],
                            stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT)
    try:
        code = main(["conformance", "--controller", "external", "--bus", f"loopback:{port}",
                     "--junit", str(tmp_path / "junit.xml"), "--out", str(tmp_path / "out"),
                     "--deadline-ms", "100"])  # timing is for benchmarks, not tests
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
        log.close()
    return code, ET.parse(tmp_path / "junit.xml").getroot()


def test_external_python_controller_passes_with_junit(tmp_path: Path) -> None:
    code, root = _external(tmp_path, [sys.executable, "-m", "controller", "--strategy", "rb"])
    cases = root.findall(".//testcase")
    assert code == 0 and [c.get("name") for c in cases] == list(CASE_NAMES)
    assert root.get("failures") == "0" and root.get("errors") == "0"


def test_a_failing_case_fails_the_command_and_its_junit_case(tmp_path: Path) -> None:
    code, root = _external(tmp_path, [sys.executable, str(DOUBLE), "--misbehave", "late"])
    failed = [c.get("name") for c in root.findall(".//testcase") if c.find("failure") is not None]
    assert code == 1 and failed == ["deadline"]


@pytest.mark.parametrize(("argv", "words"), [
    (["--bus", "loopback"], "--strategy"),
    (["--controller", "external", "--bus", "loopback"], "loopback:PORT"),
    (["--strategy", "rb", "--bus", "offline"], "needs a bus"),
])
def test_requests_that_cannot_work_are_one_line(
    argv: list[str], words: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["conformance", *argv]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("hil-run")]
    assert len(err) == 1 and words in err[0], err
