"""Start, greet, watch and always reap the controller process."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import Any

import can

from controller.busspec import BusSpec
from controller.hubsecret import HUB_SECRET_ENV
from dbc.codec import Codec

from ..errors import ControllerStartError
from .guard import SessionStart
from .handshake import send_shutdown, start_session


class ControllerProcess:
    """``python -m controller`` as a child process on ``spec``; a context manager that reaps it."""

    def __init__(
        self,
        *,
        strategy: str,
        calibration: Path,
        spec: BusSpec,
        log_path: Path,
        deadline_ms: float,
        dbc: Path | None = None,
        python: str = sys.executable,
        core: str = "python",
        step_clock_ms: float | None = None,
        xcp: bool = False,
    ) -> None:
        self.log_path = log_path
        self.session: SessionStart | None = None  #: the handshake's, once it is done
        self._label = f"{spec.label} (controller process)"
        self.last_peak_rss_mb: float | None = None
        self.frozen = False
        log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(log_path, "wb")  # noqa: SIM115 - closed in close()
        cmd = [
            python,
            "-m",
            "controller",
            "--strategy",
            strategy,
            "--calibration",
            str(calibration),
            "--bus",
            # the hub's secret goes by the environment: argv is world-readable in /proc
            f"loopback:{spec.hub_port}" if spec.hub_port is not None
            else f"{spec.interface}:{spec.channel}",
            "--deadline-ms",
            str(deadline_ms),
            "--idle-exit-s",
            "30",
        ]
        if dbc is not None:
            cmd += ["--dbc", str(dbc)]
        if core != "python":
            cmd += ["--core", core]
        if step_clock_ms is not None:  # lock-step: freshness on step time, not wall time
            cmd += ["--step-clock-ms", str(step_clock_ms)]
        if xcp:  # an XCP master (the run's measurement tool) may calibrate and measure
            cmd += ["--xcp"]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env.pop(HUB_SECRET_ENV, None)  # only this run's secret, never one the runner inherited
        if spec.secret is not None:
            env[HUB_SECRET_ENV] = spec.secret
        self.proc = subprocess.Popen(
            cmd, stdin=subprocess.DEVNULL, stdout=self._log, stderr=subprocess.STDOUT, env=env
        )

    def exit_reason(self) -> str | None:
        """None while running; otherwise a one-line account of how it ended."""
        code = self.proc.poll()
        if code is None:
            return "controller process is stopped (SIGSTOP)" if self.is_stopped() else None
        tail = self._tail()
        how = f"(killed by {signal.Signals(-code).name})" if code < 0 else f"with code {code}"
        return f"controller process exited {how}" + (f": {tail}" if tail else "")

    def exited(self) -> str | None:
        """None while the process exists (running or stopped); else how it ended."""
        return None if self.proc.poll() is None else self.exit_reason()

    def is_stopped(self) -> bool:
        """True while the process is stopped (state T in /proc, e.g. after SIGSTOP)."""
        try:
            stat = Path(f"/proc/{self.proc.pid}/stat").read_text()
        except OSError:
            return False
        return stat.rsplit(")", 1)[-1].split()[0] in ("T", "t")

    def _lines(self) -> list[str]:
        try:
            if not self._log.closed:
                self._log.flush()
            return [
                ln for ln in self.log_path.read_text(errors="replace").splitlines() if ln.strip()
            ]
        except OSError:
            return []

    def _tail(self) -> str:
        lines = self._lines()
        return lines[-1].strip() if lines else ""

    def counters(self) -> dict[str, Any] | None:
        """The node's counters from its exit log line (None if it never wrote one)."""
        from controller.__main__ import RX_COUNTERS_PREFIX

        for ln in reversed(self._lines()):
            if ln.startswith(RX_COUNTERS_PREFIX):
                try:
                    out = json.loads(ln[len(RX_COUNTERS_PREFIX):])
                except ValueError:
                    return None
                return out if isinstance(out, dict) else None
        return None

    def handshake(
        self,
        bus: can.BusABC,
        codec: Codec,
        dbc_hash: int,
        calibration_hash: int,
        # start-up, not step timing: inside CI's software-emulated VM on a loaded host the
        # controller's imports took over 30 s in 3 of 4 tries (2026-12-15, load average 7);
        # the process is ours and watched, so an exit ends the wait at once
        timeout_s: float = 120.0,
        record: Callable[[can.Message], None] | None = None,
    ) -> SessionStart:
        """Send START until the controller says hello with the same DBC and calibration.

        ``record`` sees every frame sent and received (the run's CAN log keeps the handshake).
        """
        try:
            hello, session = start_session(bus, codec, dbc_hash, label=self._label,
                                           timeout_s=timeout_s, alive=self.exit_reason,
                                           record=record)
        except ControllerStartError as exc:
            raise ControllerStartError(f"{exc} (log: {self.log_path})") from None
        if hello.calibration_hash != calibration_hash & 0xFFFF:
            raise ControllerStartError(
                "controller loaded a different calibration than the runner built "
                f"(hash {hello.calibration_hash:04x} != {calibration_hash & 0xFFFF:04x})"
            )
        self.session = session
        return session

    def kill(self) -> None:
        """Fault injection: end the controller abruptly, as a crashed ECU would."""
        self.proc.kill()
        self.proc.wait()

    def freeze(self) -> None:
        """Fault injection: SIGSTOP, as a hung ECU (alive, silent)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGSTOP)
            self.frozen = True

    def resume(self) -> None:
        if self.frozen and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
        self.frozen = False

    def peak_rss_mb(self) -> float | None:
        """The controller's peak resident memory so far (Linux VmHWM), None if unknown."""
        try:
            status = Path(f"/proc/{self.proc.pid}/status").read_text()
        except OSError:
            return None
        for line in status.splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
        return None

    def shutdown(
        self,
        bus: can.BusABC | None,
        codec: Codec,
        dbc_hash: int,
        record: Callable[[can.Message], None] | None = None,
        grace_s: float = 5.0,
    ) -> None:
        self.last_peak_rss_mb = self.peak_rss_mb()
        self.resume()  # a stopped process cannot hear the shutdown (nor SIGTERM)
        if bus is not None and self.proc.poll() is None:
            nonce = self.session.nonce if self.session is not None else 0
            send_shutdown(bus, codec, dbc_hash, record, nonce)
        self.close(grace_s)

    def close(self, grace_s: float = 5.0) -> None:
        self.resume()
        if self.proc.poll() is None:
            try:
                self.proc.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                self.proc.terminate()
                try:
                    self.proc.wait(timeout=2.0)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait()
        self._log.close()

    def __enter__(self) -> ControllerProcess:
        return self

    def __exit__(
        self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.resume()
        if self.proc.poll() is None:
            self.proc.terminate()
        self.close(grace_s=3.0)
