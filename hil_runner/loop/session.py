"""One run: a cycle, a strategy, a bus. The plant steps in lock-step with the controller.

Per step k: the plant's state frames of step k go out, the controller's command
for step k comes back (the step index ties them), the plant applies it and
advances. With ``realtime`` the steps are paced at the control period on the wall
clock against absolute deadlines, and a command that misses its deadline is
replaced by the last valid one.

:func:`run_cycle` owns one :class:`CycleRun`, which holds the run's state and walks
it through named steps: set up, then per step exchange -> apply -> record, then tear
down and write the results.
"""

from __future__ import annotations

import contextlib
import gc
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import numpy as np
import pandas as pd

from controller import ccore
from controller.calibration import Calibration
from controller.firmware.host import FirmwareNode
from controller.node import ControllerNode, DecideFn
from controller.strategy import decide
from dbc import dbc_hash, dbc_path, load_database
from dbc.codec import Codec
from plant.config import PlantConfig
from plant.cycles import load_cycle
from plant.model import TIME_SERIES_COLUMNS, Command, Plant
from plant.node import COMMAND_HOLD_STEPS, CommandReceiver, PlantNode

from ..errors import ControllerTimeoutError, RunnerError
from ..results.atomic import json_safe, write_csv_atomic, write_json_atomic, write_text_atomic
from ..results.mdf import FILE as MDF_FILE
from ..results.mdf import Frames, write_run_mdf
from ..results.schedule import schedule_figures
from .buses import BusEndpoint, open_bus
from .canlog import CanLog
from .controller_proc import ControllerProcess
from .external import ExternalController
from .faults import FaultInjector
from .guard import SessionGuard
from .offline_fast import FastOfflineTransport
from .rt import RtSession
from .spec import RunResult, RunSpec, fault_plan, run_name
from .stop import INTERRUPTED_GRACE_S, RunInterrupted, interrupted_reason, is_interrupted
from .summary import build_run_summary, fault_summary, faults_line
from .transport import BusTransport, OfflineTransport, Reply, Transport
from .tsstream import TimeseriesStream
from .xcp_script import XcpScript, parse_xcp_set

__all__ = [  # the run's public face; RunSpec & co. are defined in spec.py / summary.py
    "ControllerLostError", "CycleRun", "RunInterrupted", "RunResult", "RunSpec", "decide_fn",
    "fault_plan", "load_c_core",
    "faults_line", "run_cycle", "run_name",
]

#: the loopback hub's threads share this process's GIL with the plant (see CycleRun._loop)
LOOP_SWITCH_INTERVAL_S = 0.0005

#: Internal switch, for the tests that prove the fast path changes nothing: False runs the
#: reference path (generic codec loops, python-can's writers frame by frame, the offline
#: transport's heap and fault layer also without faults). Same bytes either way.
FAST_PATH = True


class ControllerLostError(ControllerTimeoutError):
    """No valid command for longer than the plant may hold one: the plant is in its safe state."""


def load_c_core() -> ccore.CCore:
    """The built C core (``controller/ccore.py``); not built or not loadable: one line."""
    try:
        return ccore.load()
    except ccore.CCoreError as exc:
        raise RunnerError(str(exc)) from None


def decide_fn(core: str, calibration: Calibration) -> DecideFn:
    """``decide`` of the asked-for core; the C core must be built for ``calibration``."""
    if core == "python":
        return decide
    if core != "c":
        raise RunnerError(f"unknown controller core {core!r}; expected 'python' or 'c'")
    c = load_c_core()
    try:
        c.check_calibration(calibration)
    except ccore.CCoreError as exc:
        raise RunnerError(str(exc)) from None
    return c.decide


def _response_timeout_s(spec: RunSpec) -> float:
    """Lock-step waits for the command (up to the liveness timeout); realtime only within
    its response window (default: the deadline)."""
    if not spec.realtime:
        return spec.liveness_timeout_ms / 1000.0
    ms = spec.response_timeout_ms if spec.response_timeout_ms is not None else spec.deadline_ms
    return ms / 1000.0


def run_cycle(
    spec: RunSpec,
    endpoint: BusEndpoint | None,
    *,
    plant_config: PlantConfig,
    calibration: Calibration,
    calibration_path: Path,
    out_dir: Path | None,
    progress: Callable[[int, int, float], None] | None = None,
    external: ExternalController | None = None,
    controller: ControllerProcess | None = None,
    after_drive: Callable[[CycleRun], None] | None = None,
) -> RunResult:
    """Drive one cycle; always leave the results so far in ``out_dir`` (incomplete on error).

    ``external``: the controller on ``endpoint`` is not the runner's to start (a real ECU).
    ``controller``: this run's controller process, already started (:func:`spawn_controller`
    with this run's spec, endpoint and folder); the run owns and reaps it.
    ``after_drive``: called once the steps are over and the controller is gone, before the
    run's files are written (a job starts its next run's controller there).
    """
    run = CycleRun(
        spec,
        endpoint,
        plant_config=plant_config,
        calibration=calibration,
        calibration_path=calibration_path,
        out_dir=out_dir,
        progress=progress,
        external=external,
        controller=controller,
    )
    try:
        run.drive()
        if after_drive is not None:
            after_drive(run)
    except KeyboardInterrupt as exc:  # the signal came during the tear-down: still say why
        run.error = run.error or interrupted_reason(exc)
    return run.finish()


def spawn_controller(spec: RunSpec, endpoint: BusEndpoint, calibration_path: Path,
                     out_dir: Path | None) -> ControllerProcess:
    """Start the controller process of a bus run (``python -m controller`` on the endpoint's
    controller side); its log goes to ``out_dir`` (a temporary folder without one)."""
    log_dir = out_dir or Path(tempfile.mkdtemp(prefix="hil-run-"))
    step_clock_s = None if spec.realtime else spec.control_period_s
    return ControllerProcess(
        strategy=spec.strategy,
        calibration=calibration_path,
        spec=endpoint.controller_spec,
        log_path=log_dir / "controller.log",
        deadline_ms=spec.deadline_ms,
        core=spec.core,
        step_clock_ms=None if step_clock_s is None else step_clock_s * 1000.0,
        xcp=spec.xcp,
    )


#: the columns the runner adds to the plant's time series
EXTRA_COLUMNS = ("exec_us", "rtt_ms", "strategy_id", "command_held", "deadline_miss")


class StepRecords:
    """What the runner adds to the plant's time series, one slot per step."""

    def __init__(self, n_steps: int) -> None:
        self.exec_us = np.full(n_steps, np.nan)
        self.rtt_ms = np.full(n_steps, np.nan)
        self.strategy_id = np.zeros(n_steps, dtype=np.int8)
        self.held = np.zeros(n_steps, dtype=bool)
        self.starts = np.full(n_steps, np.nan)  #: wall time each step began (schedule)

    def extra_row(self, k: int, spec: RunSpec, use_rtt: bool) -> list[Any]:
        """Step k's runner columns as :meth:`add_to` gives them (for the streamed file)."""
        exec_us, rtt_ms = float(self.exec_us[k]), float(self.rtt_ms[k])
        timed = rtt_ms if use_rtt else exec_us / 1000.0
        held = bool(self.held[k])
        # Python floats: the csv module writes a numpy scalar the same, 8 us slower per row
        return [exec_us, rtt_ms, int(self.strategy_id[k]), held,
                held or bool(timed > spec.deadline_ms)]

    def add_to(self, ts: pd.DataFrame, spec: RunSpec, use_rtt: bool) -> None:
        """The runner's columns of the first ``len(ts)`` steps, and each step's deadline miss."""
        n = len(ts)
        ts["exec_us"] = self.exec_us[:n]
        ts["rtt_ms"] = self.rtt_ms[:n]
        ts["strategy_id"] = self.strategy_id[:n]
        ts["command_held"] = self.held[:n]
        late = (
            (self.rtt_ms[:n] > spec.deadline_ms)
            if use_rtt
            else (self.exec_us[:n] / 1000.0 > spec.deadline_ms)
        )
        ts["deadline_miss"] = late | self.held[:n]


class CycleRun:
    """The state of one run, owned by :func:`run_cycle`.

    Set up in ``__init__`` (plant, codec, fault layer, logs: nothing is started) and
    :meth:`_connect` (the controller, in-process or as a process on a bus); :meth:`drive`
    loops :meth:`_step` (exchange -> apply -> record) until the cycle ends or the run fails,
    then tears down; :meth:`finish` writes ``timeseries.csv`` and ``run.json``.
    """

    def __init__(
        self,
        spec: RunSpec,
        endpoint: BusEndpoint | None,
        *,
        plant_config: PlantConfig,
        calibration: Calibration,
        calibration_path: Path,
        out_dir: Path | None,
        progress: Callable[[int, int, float], None] | None = None,
        external: ExternalController | None = None,
        controller: ControllerProcess | None = None,
    ) -> None:
        self.spec, self.endpoint, self.out_dir, self.progress = spec, endpoint, out_dir, progress
        self.calibration, self.calibration_path = calibration, calibration_path
        self.external = external
        self.plan = fault_plan(
            spec, bus_run=endpoint is not None, controller_process=external is None
        )
        cycle = load_cycle(spec.cycle, dt_s=spec.control_period_s)
        if spec.duration_s is not None:
            cycle = cycle.truncated(spec.duration_s)
        self.cfg = plant_config if spec.soc_init is None else plant_config.with_soc_init(
            spec.soc_init
        )
        self.plant = Plant(self.cfg, cycle)
        self.db = load_database()
        self.the_hash = dbc_hash()
        self.fast = FAST_PATH
        self.codec = Codec(self.db, compiled=self.fast)  # the plant side's
        self.node = PlantNode(self.codec)
        self.dt = spec.control_period_s
        self.injector = FaultInjector(self.plan, self.codec, self.dt)
        self.receiver = CommandReceiver(self.codec, self.dt)
        # batched files; on a bus formatted and flushed only between steps, a little at a
        # time (a flush inside a step's exchange wrote 0.5 s of frames and rows at once and
        # stalled that step past its deadline)
        batched = self.fast
        self.batch_between_steps = batched and endpoint is not None
        self.log = CanLog(out_dir, channel=_channel(endpoint), batched=batched,
                          flush_in_write=not self.batch_between_steps)
        self.n_steps = self.plant.n_steps
        self.records = StepRecords(self.n_steps)
        self.use_rtt = endpoint is not None or self.plan.has_delay
        # the time series as it goes, flushed with the candump log: a runner killed outright
        # leaves it (finish() replaces it with the complete table)
        self.stream = TimeseriesStream(out_dir, [*TIME_SERIES_COLUMNS, *EXTRA_COLUMNS],
                                       batched=batched)
        self.log.on_flush(self.stream.flush)
        if out_dir is not None:  # the start record; finish() writes the run's summary over it
            write_json_atomic(out_dir / "run.json", _start_record(spec, endpoint, self.n_steps))
        self.rt = RtSession() if spec.rt else None
        #: the controller process: given already started, or started by _connect; reaped
        #: by _tear_down either way
        self.proc: ControllerProcess | None = controller
        self.cnode: ControllerNode | FirmwareNode | None = None
        self.bus: can.BusABC | None = None
        #: --xcp-set: the runner's own XCP downloads, each before its step
        self.xcp_script = XcpScript([parse_xcp_set(t, calibration) for t in spec.xcp_set],
                                    self.db) if spec.xcp_set else None
        self.transport: Transport | None = None
        self.error: str | None = None
        self.bus_label = "offline"
        self.timeout_s = _response_timeout_s(spec)
        self.ev: dict[str, Any] = {  # events for the faults section of run.json
            "late_commands": 0,
            "safe_state_entries": 0,
            "safe_state_step": None,
            "max_consecutive_held": 0,
            "process": [],
        }
        self.t_kill: float | None = None  # when the controller was killed or frozen
        self.resume_timer: threading.Timer | None = None  # SIGCONTs a frozen controller
        self.last_cmd = Plant.safe_command()  # before the first valid command the plant is safe
        self.misses = 0  # steps in a row without a valid command
        self.why_missed: list[str] = []  # Reply.why of each of those steps
        self._plant_row: tuple[Any, ...] = ()  # the plant's record of the step just run
        self.t_next = 0.0  # realtime: the current step's absolute deadline
        self.t_wall0 = time.perf_counter()
        self.wall_s = 0.0
        self.k = 0

    # ------------------------------------------------------------------ set up / tear down

    def drive(self) -> None:
        """Connect and run every step; a failure ends the run with a one-line ``error``."""
        switch_interval = sys.getswitchinterval()
        try:
            self._connect()
            self._loop()
        except (RunnerError, OSError, ValueError) as exc:
            self.error = f"{type(exc).__name__}: {exc}"
            if not isinstance(exc, RunnerError):
                _save_traceback(self.out_dir)
        except KeyboardInterrupt as exc:
            self.error = interrupted_reason(exc)
        except Exception as exc:  # a bug: keep the files, say so in one line, log the traceback
            self.error = f"internal error: {type(exc).__name__}: {exc}".splitlines()[0]
            tb = _save_traceback(self.out_dir)
            stderr_line(f"hil-run: internal error at step {self.k}; traceback in {tb or 'stderr'}")
            if tb is None:
                traceback.print_exc()
        finally:
            self._tear_down(switch_interval)
        self.wall_s = time.perf_counter() - self.t_wall0

    def _python_node(self, step_clock_s: float | None) -> ControllerNode:
        """controller/node.py in this process, deciding on the run's core."""
        spec = self.spec
        return ControllerNode(
            self.calibration,
            spec.strategy,
            Codec(self.db, compiled=self.fast),
            dbc_hash=self.the_hash,
            deadline_s=spec.deadline_ms / 1000.0,
            decide_fn=decide_fn(spec.core, self.calibration),
            step_clock_s=step_clock_s,
        )

    def _offline_node(self, step_clock_s: float | None) -> ControllerNode | FirmwareNode:
        """The fast path's node. On the C core that is the C firmware's whole node
        (ahs2_node.c from the core's library): the Python node's frames byte for byte
        (tests/controller/firmware/test_firmware_node.py), its receive checks, decisions
        and encoding in C, so ExecTime is the C node's. On the Python core, the Python node."""
        spec = self.spec
        if spec.core != "c":
            return self._python_node(step_clock_s)
        try:  # not built, not loadable, or built for another calibration: one line
            return FirmwareNode(self.calibration, spec.strategy, self.the_hash,
                                spec.deadline_ms / 1000.0, step_clock_s,
                                ident="AHS2 C firmware offline", xcp=False)
        except ccore.CCoreError as exc:
            raise RunnerError(str(exc)) from None

    def _connect(self) -> None:
        """The controller: a node in this process (offline) or a process on the bus."""
        spec = self.spec
        # lock-step: the controller judges freshness on step time, never on the wall clock
        step_clock_s = None if spec.realtime else self.dt
        if self.rt is not None:
            self.rt.pin_plant()
        if self.endpoint is None:
            if self.fast and self.plan.empty:
                self.cnode = self._offline_node(step_clock_s)
                self.transport = FastOfflineTransport(
                    self.cnode, self.codec, self.log, self.dt, receiver=self.receiver,
                    response_timeout_s=self.timeout_s,
                )
                return
            self.cnode = self._python_node(step_clock_s)
            self.transport = OfflineTransport(
                self.cnode, self.codec, self.log, self.dt,
                injector=self.injector, receiver=self.receiver, response_timeout_s=self.timeout_s,
            )
            return
        self.bus_label = self.endpoint.label
        self.bus = open_bus(self.endpoint.spec)
        if self.external is not None:
            self._connect_external(self.external, self.bus)
            return
        if self.proc is None:
            self.proc = spawn_controller(spec, self.endpoint, self.calibration_path,
                                         self.out_dir)
        if self.rt is not None:
            self.rt.pin_controller(self.proc.proc.pid)
        session = self.proc.handshake(
            self.bus, self.codec, self.the_hash, self.calibration.hash, record=self.log.write
        )
        self.transport = BusTransport(
            self.bus,
            self.codec,
            self.log,
            self.bus_label,
            response_timeout_s=self.timeout_s,
            dt_s=self.dt,
            injector=self.injector,
            receiver=self.receiver,
            alive=self.proc.exited,
            guard=SessionGuard(self.codec, self.bus_label, session),
        )

    def _connect_external(self, external: ExternalController, bus: can.BusABC) -> None:
        """A controller already on the bus: announce the session, no process to start or watch."""
        external.begin(bus, self.codec, self.the_hash, label=self.bus_label,
                       strategy=self.spec.strategy, calibration_hash=self.calibration.hash,
                       record=self.log.write)
        self.transport = BusTransport(
            bus, self.codec, self.log, self.bus_label, response_timeout_s=self.timeout_s,
            dt_s=self.dt, injector=self.injector, receiver=self.receiver,
            guard=SessionGuard(self.codec, self.bus_label, external.session),
        )

    def _tear_down(self, switch_interval: float) -> None:
        try:
            if self.rt is not None:
                self.rt.release()
            if self.resume_timer is not None:
                self.resume_timer.cancel()
            # the loop's objects straight to the oldest generation: with the collector off
            # they all sit in the youngest, and the first allocation after enable() would
            # traverse them all (45 ms after an FTP-75 run) only to promote them
            gc.freeze()
            gc.unfreeze()
            gc.enable()
            sys.setswitchinterval(switch_interval)
            # interrupted: the job must end within a second, so the controller gets a short
            # grace after its shutdown frame (then SIGTERM), not the normal 5 s
            grace = INTERRUPTED_GRACE_S if is_interrupted(self.error) else 5.0
            with contextlib.suppress(Exception):
                if self.proc is not None:
                    self.proc.shutdown(self.bus, self.codec, self.the_hash,
                                       record=self.log.write, grace_s=grace)
                if self.external is not None and self.bus is not None:
                    self.external.end(self.bus, self.codec, self.the_hash, record=self.log.write)
            with contextlib.suppress(Exception):
                if self.bus is not None:
                    self.bus.shutdown()
        finally:  # even when a signal cut the above: logs closed, no controller left behind
            if self.proc is not None and self.proc.proc.poll() is None:
                self.proc.proc.kill()
            self.log.close()
            self.stream.close()

    # ------------------------------------------------------------------ the steps

    def _loop(self) -> None:
        self.last_cmd = Plant.safe_command()
        self.misses = 0
        self.t_next = time.perf_counter()
        # No cyclic-GC pauses inside the timed loop: a full collection over the run's
        # records takes tens of ms, longer than the deadline. Re-enabled in _tear_down.
        gc.freeze()
        gc.disable()
        # The loopback hub's threads share this process's GIL with the plant: hand it
        # over within 0.5 ms instead of Python's default 5 ms, or a frame can wait a
        # whole switch interval per hop.
        sys.setswitchinterval(LOOP_SWITCH_INTERVAL_S)
        if self.rt is not None:
            for w in self.rt.warnings:
                stderr_line(f"hil-run: {w}")
        while not self.plant.done:
            self._step()

    def _step(self) -> None:
        """One control step: process faults due, exchange frames, apply, record, pace."""
        self.records.starts[self.k] = time.perf_counter()
        if self.spec.realtime:
            self.t_next += self.dt
        if self.proc is not None:
            self._process_faults(self.proc)
        if self.xcp_script is not None and self.bus is not None:
            self.xcp_script.before_step(self.k, self.bus, self.log)
        reply = self._exchange()
        self._apply(reply)
        self._record(reply)
        if self.batch_between_steps:
            self.log.between_steps()
            self.stream.between_steps()
        if self.spec.realtime:
            delay = self.t_next - time.perf_counter()
            if delay > 0:
                time.sleep(delay)

    def _process_faults(self, proc: ControllerProcess) -> None:
        """kill / freeze the controller process at their step; resume a frozen one when due."""
        k = self.k
        for pf in self.plan.process_fault_at(k):
            t_pf = time.perf_counter()
            if pf.kind == "kill":
                self.t_kill = t_pf
                proc.kill()
            else:
                proc.freeze()
                self.t_kill = t_pf
                if pf.duration_ms is not None:
                    # on the wall clock, also while the plant waits inside a step
                    self.resume_timer = threading.Timer(pf.duration_ms / 1000.0, proc.resume)
                    self.resume_timer.start()
            self.ev["process"].append({"kind": pf.kind, "step": k})
        if self.resume_timer is not None and not self.resume_timer.is_alive():
            self.resume_timer, self.t_kill = None, None
            self.ev["process"][-1]["resumed_at_step"] = k

    def _exchange(self) -> Reply:
        """The plant's state frames of this step out, the controller's answer back."""
        assert self.transport is not None  # _connect ran
        frames = self.node.state_frames(self.plant.demand(), self.plant.measured())
        return self.transport.exchange(self.k, frames)

    def _apply(self, reply: Reply) -> None:
        """Step the plant on this step's command, the held last one, or stop in safe state."""
        cmd = reply.command
        spec = self.spec
        if (
            cmd is not None
            and spec.realtime
            and reply.rtt_ms is not None
            and reply.rtt_ms > spec.deadline_ms
        ):
            cmd = None  # too late: the plant already acted on the last valid command
            self.ev["late_commands"] += 1
        command: Command
        if cmd is None:
            self.misses += 1
            self.why_missed.append(reply.why or "late")
            self._check_lost(reply)
            self.records.held[self.k] = True
            command = self.last_cmd
        else:
            self.misses = 0
            self.why_missed.clear()
            command = PlantNode.command_from(cmd).command
            self.last_cmd = command
        self.ev["max_consecutive_held"] = max(self.ev["max_consecutive_held"], self.misses)
        self.plant.step(command)
        self._plant_row = self.plant.last_row

    def _check_lost(self, reply: Reply) -> None:
        """Raise ``ControllerLostError`` when the controller is dead or silent for too long."""
        k, misses, proc = self.k, self.misses, self.proc
        dead = reply.why == "dead" or (proc is not None and proc.proc.poll() is not None)
        if not (dead or misses > COMMAND_HOLD_STEPS):
            return
        t_det = time.perf_counter()
        self.ev["safe_state_entries"] += 1
        self.ev["safe_state_step"] = k
        if self.t_kill is not None:
            self.ev["detect_ms"] = round((t_det - self.t_kill) * 1000.0, 3)
            self.ev["detect_deadlines"] = round(
                (t_det - self.t_kill) * 1000.0 / self.spec.deadline_ms, 2
            )
        line = _lost_line(
            k, self.why_missed, self.timeout_s, self.bus_label, proc, self.receiver, self.dt,
            dead,
        )
        raise ControllerLostError(line)

    def _record(self, reply: Reply) -> None:
        """The controller's exec time, strategy and round trip of this step; progress."""
        k, rec = self.k, self.records
        for step, diag in ((k, reply.diag), (k - 1, reply.late_diag)):
            if diag is not None and step >= 0:  # a late diag belongs to the previous step
                rec.exec_us[step] = float(diag.signals["ExecTime"])
                rec.strategy_id[step] = int(diag.signals["StrategyId"])
        if reply.rtt_ms is not None:
            rec.rtt_ms[k] = reply.rtt_ms
        self.stream.write((*self._plant_row, *rec.extra_row(k, self.spec, self.use_rtt)))
        self.k = k = k + 1
        if self.progress is not None and (k % 200 == 0 or self.plant.done):
            self.progress(k, self.n_steps, time.perf_counter() - self.t_wall0)

    # ------------------------------------------------------------------ results

    def finish(self) -> RunResult:
        """The time series and summary of the steps run; written to ``out_dir`` if given."""
        spec, out_dir = self.spec, self.out_dir
        ts = self.plant.results()
        self.records.add_to(ts, spec, use_rtt=self.use_rtt)
        summary = build_run_summary(
            spec, self.bus_label, ts, self.plant, self.cfg, self.calibration, self.wall_s,
            self.error,
        )
        timing = summary["timing"]
        timing.update(schedule_figures(self.records.starts[: len(ts)], self.dt,
                                       realtime=spec.realtime))
        timing["liveness_timeout_ms"] = None if spec.realtime else spec.liveness_timeout_ms
        if self.rt is not None:
            summary["rt"] = self.rt.as_dict()
        controller_counts = self.cnode.report() if self.cnode is not None else (
            self.proc.counters() if self.proc is not None else None
        )
        summary["faults"] = json_safe(
            fault_summary(self.plan, self.injector, self.receiver, controller_counts, ts, self.ev)
        )
        if controller_counts and "xcp" in controller_counts:  # every calibration change
            summary["xcp"] = json_safe(controller_counts["xcp"])
        if self.xcp_script is not None:
            summary["xcp_script"] = self.xcp_script.done
            if "xcp" not in summary:  # an ECU that reports nothing: the runner's own record
                summary["xcp"] = {"calibration_changes": self.xcp_script.done,
                                  "recorded_by": "the runner (--xcp-set)"}
        if self.proc is not None:
            summary["controller_peak_rss_mb"] = self.proc.last_peak_rss_mb
        if self.external is not None:
            summary["controller"] = self.external.summary(self.calibration.hash)
            summary["controller_peak_rss_mb"] = None  # not our process: absent, not invented
        if out_dir is not None:
            out_dir.mkdir(parents=True, exist_ok=True)
            write_csv_atomic(out_dir / "timeseries.csv", ts, pandas=not self.fast)
            t_mdf = time.perf_counter()
            mdf_error = _write_mdf(out_dir, ts, self.log, self.codec.frame_id("PLANT_DEMAND"))
            timing["mdf_write_s"] = round(time.perf_counter() - t_mdf, 3)
            if mdf_error is not None:
                summary["mdf_error"] = mdf_error
            summary["files"] = sorted(p.name for p in out_dir.iterdir()
                                      if p.is_file() and not p.name.startswith("."))
            if "run.json" not in summary["files"]:
                summary["files"] = sorted([*summary["files"], "run.json"])
            write_json_atomic(out_dir / "run.json", summary)
        return RunResult(
            spec, self.bus_label, summary, ts, out_dir, complete=self.error is None,
            error=self.error,
        )


def _lost_line(
    k: int,
    whys: list[str],
    timeout_s: float,
    label: str,
    proc: ControllerProcess | None,
    receiver: CommandReceiver,
    dt: float,
    dead: bool,
) -> str:
    why = proc.exit_reason() if proc is not None else None
    misses = len(whys)
    first = k - misses + 1
    wait = f"{timeout_s * 1000:.0f} ms"
    if dead:
        head = f"controller lost at step {k}: its process is gone (no CTRL_COMMAND) on {label}"
    else:
        counts = {w: whys.count(w) for w in dict.fromkeys(whys)}
        text = ", ".join(f"{MISS_TEXT.get(w, w).format(wait=wait)} {n}" for w, n in counts.items())
        head = (
            f"no valid CTRL_COMMAND for {misses} steps (steps {first}..{k}: {text}) "
            f"on {label}, held the last command {misses - 1} steps"
        )
    stale = receiver.rx.faults(k * dt)
    parts = [head, *(f"[{why}]" for _ in (0,) if why), *stale[:1]]
    return "; ".join(parts) + "; plant in safe state (engine off, zero torque, friction brakes)"


#: how the one-line error names each kind of missing command (``Reply.why``)
MISS_TEXT = {
    "lost": "lost (its CTRL_DIAG came alone)",
    "unsent": "demand not sent intact",
    "timeout": "no answer within {wait}",
    "late": "later than the deadline (realtime)",
    "dead": "process gone",
}


def _channel(endpoint: BusEndpoint | None) -> str:
    """The interface name the candump log shows: one word (vcan0, loopback, can0, ...)."""
    if endpoint is None:
        return "offline"
    first = endpoint.label.split()[0]
    return first.rsplit(":", 1)[-1]


def _start_record(spec: RunSpec, endpoint: BusEndpoint | None, steps: int) -> dict[str, Any]:
    """run.json while the run goes (a runner killed outright leaves this)."""
    return json_safe({
        "strategy": spec.strategy, "cycle": spec.cycle,
        "bus": "offline" if endpoint is None else endpoint.label,
        "complete": False, "error": None, "reason": "running", "steps_total": steps,
        "timing": {"deadline_ms": spec.deadline_ms, "mode": "realtime" if spec.realtime
                   else "lock-step", "control_period_ms": spec.control_period_s * 1000.0},
    })


def _write_mdf(out_dir: Path, ts: pd.DataFrame, log: CanLog, demand_id: int) -> str | None:
    """``run.mf4`` from the final table and the kept frames; a failure is one line back.

    The MF4 repeats what timeseries.csv and can.blf already hold, so failing to write it
    does not fail the run: the line goes to stderr and into run.json (``mdf_error``), and
    ``files`` in run.json lists what the folder does hold.
    """
    frames = log.kept or Frames()
    # offline frames carry step time; on a bus, wall time: step 0 is the first demand
    t0 = next((r[0] for r in frames.rows if r[1] == demand_id), 0.0) if frames.rows else 0.0
    if t0 < 1e6:  # step time (offline): already on time_s's base
        t0 = 0.0
    try:
        write_run_mdf(out_dir / MDF_FILE, ts, frames, t0=t0, dbc=dbc_path(),
                      comment="hil-run: time series (physical values) and CAN bus logging")
    except Exception as exc:  # noqa: BLE001 - any failure costs only this extra file
        line = f"{MDF_FILE} not written: {type(exc).__name__}: {exc}".splitlines()[0]
        stderr_line(f"hil-run: {line} (timeseries.csv and can.blf are complete)")
        return line
    return None


def _save_traceback(out_dir: Path | None) -> Path | None:
    if out_dir is None:
        return None
    try:
        path = out_dir / "traceback.txt"
        write_text_atomic(path, traceback.format_exc())
        return path
    except OSError:
        return None




def stderr_line(text: str) -> None:
    print(text, file=sys.stderr)
