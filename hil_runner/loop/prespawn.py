"""The next bus run's controller process, started while the run before it writes its files."""

from __future__ import annotations

import contextlib
from pathlib import Path

from .buses import BusEndpoint
from .controller_proc import ControllerProcess
from .external import ExternalController
from .session import CycleRun, spawn_controller
from .spec import RunSpec, run_name


class NextController:
    """Starts the next bus run's controller process while this run writes its files.

    A controller takes about 0.35 s to come up (interpreter, imports, calibration), which
    its run's handshake waited out. Started right after the previous run's controller has
    gone (the hub admits one at a time), it comes up while that run writes its CSV, MF4 and
    logs (0.3-0.6 s). Not for offline runs, nor for a controller that is not ours."""

    def __init__(self, specs: list[RunSpec], endpoint: BusEndpoint | None, cal_path: Path,
                 out: Path, external: ExternalController | None) -> None:
        self._specs, self._endpoint, self._cal_path, self._out = specs, endpoint, cal_path, out
        self._on = endpoint is not None and external is None
        self.ready: ControllerProcess | None = None

    def start_after(self, i: int, run: CycleRun) -> None:
        """``run`` (number ``i``) has driven its steps: start run i+1's controller, unless
        ``run`` failed (the job then stops) or there is none."""
        if not self._on or run.error is not None or i + 1 >= len(self._specs):
            return
        assert self._endpoint is not None
        spec = self._specs[i + 1]
        try:
            self.ready = spawn_controller(spec, self._endpoint, self._cal_path,
                                          self._out / run_name(spec))
        except OSError:
            # run i's files come first; run i+1 starts its own and says why it cannot
            self.ready = None

    def take(self) -> ControllerProcess | None:
        proc, self.ready = self.ready, None
        return proc

    def discard(self) -> None:
        proc = self.take()
        if proc is not None:
            with contextlib.suppress(Exception):
                proc.__exit__(None, None, None)
