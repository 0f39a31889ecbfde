"""Play bench, runner and plant against a controller on a bus; record what it sends.

Sequence (docs/ecu.md): a start with the right DBC hash (CTRL_HELLO expected), a start
with a wrong hash and one step of plant frames (the controller must refuse), the same with
an unknown BenchProtocolVersion, a start with the right hash again (CTRL_HELLO expected:
the session is back), a short
closed-loop stretch of a cycle through :func:`~.schedule.default_schedule`, a shutdown
and one more step of plant frames (no answer expected). Nothing is judged here
(:mod:`.cases` does); the tester only keeps time and the record honest.

Time per step: lock-step sends the next step as soon as the step's CTRL_COMMAND and
CTRL_DIAG are in (or after ``window_s``); ``realtime`` starts step k at k x period on
the wall clock, as a vehicle would, and listens until the next step starts. The plant
silence is wall time in both (``SILENT`` steps x period), so a controller that judges
freshness on its own clock sees it too.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass

import can

from controller.calibration import Calibration
from dbc import dbc_hash, load_database
from dbc.codec import Codec
from dbc.errors import DecodeError, E2ECrcError
from plant.config import PlantConfig
from plant.cycles import load_cycle
from plant.errors import PlantError
from plant.model import Command, Plant
from plant.node import PlantNode

from ...loop.handshake import (
    BENCH_SHUTDOWN,
    BENCH_START,
    NONCES,
    PROTOCOL_VERSION,
    START_REPEAT_S,
    send_bench,
)
from .schedule import (
    CORRUPTED,
    CORRUPTED_DEMAND,
    MISSING,
    SILENT,
    STALE,
    Episode,
    default_schedule,
    episode_at,
    total_steps,
)
from .trace import Rx, Trace, Window, first_hello
from .xcp import DOWNLOAD_AFTER_STEP, XcpProbe

#: XOR applied to the bench's DBC hash for the refusal probe (any other value would do).
WRONG_HASH_XOR = 0x5A5A5A5A
#: The probe's plant frames carry the step before step 0 (counter 15), so a controller that
#: wrongly takes them sees the run's step 0 as their normal successor.
PROBE_STEP = (1 << 16) - 1
STEP_MODULO = 1 << 16
#: How many steps back a late answer is still filed under its own step.
OWED_STEPS = 5
#: A BenchProtocolVersion no ECU speaks (the unknown-version probe).
UNKNOWN_VERSION = 0xFF
#: Valid hellos that do not echo the start's nonce after which the tester stops waiting: the
#: ECU answers, but not this start (a start-up hello accounts for one).
WRONG_NONCE_GIVE_UP = 4


@dataclass(frozen=True)
class ConformanceConfig:
    cycle: str = "hwfet"
    deadline_ms: float = 10.0
    realtime: bool = False
    control_period_s: float = 0.1
    #: lock-step: longest wait for a step's answer, like the plant's liveness timeout: a late
    #: answer is still an answer, judged by the deadline case (1 s: 10 periods)
    window_s: float = 1.0
    hello_timeout_s: float = 30.0
    probe_s: float = 0.5  #: listening time after the wrong-hash start and after shutdown
    #: stop the schedule when this many steps in a row got no frame at all
    give_up_steps: int = 20


class ConformanceSession:
    def __init__(
        self,
        bus: can.BusABC,
        label: str,
        cfg: ConformanceConfig,
        *,
        plant_config: PlantConfig | None = None,
        schedule: tuple[Episode, ...] | None = None,
        exit_code: Callable[[], int | None] | None = None,
        clock: Callable[[], float] = time.perf_counter,
        calibration: Calibration | None = None,
    ) -> None:
        self._bus = bus
        self._cfg = cfg
        self._codec = Codec(load_database())
        self._plant_config = plant_config or PlantConfig.default()
        self.schedule = schedule if schedule is not None else default_schedule()
        self._exit_code = exit_code
        self._clock = clock
        self._ecu = {
            self._codec.frame_id(n)
            for n in self._codec.message_names
            if "ECU" in self._codec.db.get_message_by_name(n).senders
        }
        self._owed: dict[int, Window] = {}  #: steps whose window ended without their answer
        h = dbc_hash()
        self.trace = Trace(label, h, cfg.deadline_ms, cfg.realtime, wrong_hash=h ^ WRONG_HASH_XOR,
                           hello_timeout_s=cfg.hello_timeout_s)
        #: frames that come while the XCP probe waits for an answer go to this step's window
        self._sink: list[Rx] = self.trace.rehello_rx
        self._xcp = XcpProbe(bus, self._codec.db, calibration or Calibration.load_default(),
                             self._other, clock)

    # -- bus helpers -------------------------------------------------------------------
    def _other(self, msg: can.Message) -> None:
        r = self._rx(msg, self._clock())
        if r is not None and not self._late(r):
            self._sink.append(r)

    def _rx(self, msg: can.Message, t: float) -> Rx | None:
        if self._xcp.takes(msg):
            self._xcp.on_frame(msg)
            return None
        if msg.is_extended_id or msg.arbitration_id not in self._ecu:
            return None  # our own frames (if the bus echoes them), other traffic
        name = self._codec.name_of(msg.arbitration_id) or "?"
        data = bytes(msg.data)
        try:
            return Rx(t, name, data, self._codec.decode(msg))
        except E2ECrcError as exc:
            return Rx(t, name, data, None, str(exc), crc_ok=False)
        except DecodeError as exc:
            return Rx(t, name, data, None, str(exc))

    def _listen(self, until: float, sink: list[Rx],
                done: Callable[[list[Rx]], bool] | None = None) -> None:
        while True:
            left = until - self._clock()
            if left <= 0 or (done is not None and done(sink)):
                return
            msg = self._bus.recv(timeout=left)
            if msg is not None:
                r = self._rx(msg, self._clock())
                if r is not None and not self._late(r):
                    sink.append(r)

    def _late(self, r: Rx) -> bool:
        """File a late answer under the step it echoes, if that step's window ended without it.

        Without this one answer later than the window would land in the next step's window
        and shift every later answer by one step; with it a late answer counts as late (its
        round trip is from its own step's demand) and nothing else moves. An answer echoing
        a step that was answered in time stays where it came, for the echo case to judge.
        """
        if r.decoded is None or r.name not in ("CTRL_COMMAND", "CTRL_DIAG"):
            return False
        key = "CmdStep" if r.name == "CTRL_COMMAND" else "DiagStep"
        w = self._owed.get(int(r.signal(key)))
        if w is None:
            return False
        w.rx.append(r)
        if w.command() is not None and w.diag() is not None:
            del self._owed[w.step % STEP_MODULO]
        return True

    def _bench(self, command: int, dbc: int, nonce: int = 0,
               version: int = PROTOCOL_VERSION) -> None:
        send_bench(self._bus, self._codec, command, dbc, nonce, version)
        if command == BENCH_START:
            self.trace.starts[nonce] = self.trace.starts.get(nonce, 0) + 1

    def _nonce(self, phase: str) -> int:
        # distinct across the session's phases, not only from the last one: the nonce case
        # tells the phases' answers apart by it (1 run in ~60 collided and failed it)
        n = NONCES.next()
        while n in self.trace.nonces.values():
            n = NONCES.next()
        self.trace.nonces[phase] = n
        return n

    # -- the session -------------------------------------------------------------------
    def run(self) -> Trace:
        tr = self.trace
        # the first hello also proves the controller is on the bus before it is probed
        if self._handshake(tr.hello_rx, self._nonce("hello")):
            self._probe(tr.wrong_hash, PROTOCOL_VERSION, tr.probe_rx, "probe")
            tr.probe_sent = True
            self._probe(tr.bench_dbc_hash, UNKNOWN_VERSION, tr.version_rx, "version")
            tr.version_sent = True
            nonce = self._nonce("rehello")
            if self._handshake(tr.rehello_rx, nonce):
                tr.xcp = self._xcp.trace
                hello = first_hello(tr.rehello_rx, nonce)
                assert hello is not None  # the handshake found it
                self._xcp.setup(announced=bool(hello.signal("HelloXcp")))
                self._steps()
                self._xcp.stop()
        self._shutdown()
        return tr

    def _probe(self, dbc: int, version: int, sink: list[Rx], phase: str) -> None:
        """A start the controller must refuse, then one step of plant frames it must not answer."""
        nonce = self._nonce(phase)
        for _ in range(2):
            self._bench(BENCH_START, dbc, nonce, version)
            self._listen(self._clock() + 0.1, sink)
        plant = self._plant()
        demand = dataclasses.replace(plant.demand(), step=PROBE_STEP)
        for f in PlantNode(self._codec).state_frames(demand, plant.measured()):
            self._bus.send(f)
        self._listen(self._clock() + self._cfg.probe_s, sink)

    def _handshake(self, sink: list[Rx], nonce: int) -> bool:
        tr = self.trace
        t_end = self._clock() + self._cfg.hello_timeout_s

        def settled(rx: list[Rx]) -> bool:
            others = [r for r in rx if r.name == "CTRL_HELLO" and r.decoded is not None
                      and int(r.signal("HelloSessionNonce")) != nonce]
            return first_hello(rx, nonce) is not None or len(others) >= WRONG_NONCE_GIVE_UP

        while not settled(sink) and self._clock() < t_end:
            self._bench(BENCH_START, tr.bench_dbc_hash, nonce)
            self._listen(min(t_end, self._clock() + START_REPEAT_S), sink, settled)
        h = first_hello(sink, nonce)
        if h is None:
            heard = "some that echo another nonce" if settled(sink) else "none"
            tr.aborted = (f"no CTRL_HELLO echoing session nonce {nonce:02x} within "
                          f"{self._cfg.hello_timeout_s:g} s of BENCH_CONTROL start on {tr.bus} "
                          f"(hellos heard: {heard})")
            return False
        # hellos answering START repeats that crossed the first one
        self._listen(self._clock() + 0.1, sink)
        if int(h.signal("HelloDbcHash")) != tr.bench_dbc_hash & 0xFFFFFF:
            tr.aborted = "the controller's hello names another DBC"
            return False
        return True

    def _plant(self) -> Plant:
        dt = self._cfg.control_period_s
        cycle = load_cycle(self._cfg.cycle, dt_s=dt)
        n = total_steps(self.schedule) + 1
        return Plant(self._plant_config, cycle.truncated(min(n * dt, cycle.duration_s)))

    def _steps(self) -> None:
        tr, cfg = self.trace, self._cfg
        dt = cfg.control_period_s
        plant = self._plant()
        node = PlantNode(self._codec)
        last: dict[str, can.Message] = {}
        quiet = 0
        t0 = self._clock()
        for k in range(total_steps(self.schedule)):
            if plant.done:
                tr.aborted = f"cycle {cfg.cycle} ended at step {k}"
                return
            ep = episode_at(self.schedule, k)
            kind = ep.kind if ep else "clean"
            frames = self._frames(node, plant)
            if kind == STALE and ep and ep.message in last:
                # the frame sent before the episode, again: old data, old counter
                frames[ep.message] = last[ep.message]
            else:
                last = frames
            if cfg.realtime or kind == SILENT:
                wait = t0 + k * dt - self._clock()
                if wait > 0:
                    time.sleep(wait)
            else:
                t0 = self._clock() - k * dt  # lock-step: the wall clock follows the steps
            w = Window(k, kind, demand_intact=kind not in (SILENT, CORRUPTED_DEMAND),
                       t_demand_s=None)
            if kind != SILENT:
                for name in ("PLANT_BATTERY", "PLANT_POWERTRAIN", "PLANT_MG", "PLANT_DEMAND"):
                    if kind == MISSING and ep and name == ep.message:
                        continue
                    msg = frames[name]
                    if (kind == CORRUPTED and ep and name == ep.message) or (
                        kind == CORRUPTED_DEMAND and name == "PLANT_DEMAND"
                    ):
                        msg = _corrupt(msg)
                    self._bus.send(msg)
                w.t_demand_s = self._clock()
            tr.windows.append(w)
            if cfg.realtime or kind == SILENT:
                self._listen(t0 + (k + 1) * dt, w.rx)
            else:
                self._listen(self._clock() + cfg.window_s, w.rx, _answered)
            if w.demand_intact and (w.command() is None or w.diag() is None):
                self._owed[k % STEP_MODULO] = w
                for old in [s for s in self._owed if (k - s) % STEP_MODULO > OWED_STEPS]:
                    del self._owed[old]
            if k == DOWNLOAD_AFTER_STEP:
                self._sink = w.rx
                self._xcp.download(k)
            cmd = w.command()
            command = Plant.safe_command()
            if cmd is not None and cmd.decoded is not None:
                command = PlantNode.command_from(cmd.decoded).command
            _step(plant, command)
            quiet = quiet + 1 if not w.rx and kind != SILENT else 0
            why = self._exit_code() if self._exit_code else None
            if why is not None:
                tr.aborted = f"the controller process exited with code {why} at step {k}"
                return
            if quiet >= cfg.give_up_steps:
                tr.aborted = (f"no frame from the controller for {quiet} steps "
                              f"(steps {k - quiet + 1}..{k}) on {tr.bus}")
                return

    def _frames(self, node: PlantNode, plant: Plant) -> dict[str, can.Message]:
        return {self._codec.name_of(m.arbitration_id) or "?": m
                for m in node.state_frames(plant.demand(), plant.measured())}

    def _shutdown(self) -> None:
        tr = self.trace
        self._bench(BENCH_SHUTDOWN, tr.bench_dbc_hash, tr.nonces.get("rehello", 0))
        tr.shutdown_sent = True
        self._listen(self._clock() + 0.2, tr.shutdown_rx)
        plant = self._plant()
        step = len(tr.windows)
        demand = dataclasses.replace(plant.demand(), step=step)
        for f in PlantNode(self._codec).state_frames(demand, plant.measured()):
            self._bus.send(f)
        self._listen(self._clock() + self._cfg.probe_s, tr.shutdown_rx)
        if self._exit_code is not None:
            t_end = self._clock() + 15.0  # generous: a slow (emulated) machine still exits
            while self._exit_code() is None and self._clock() < t_end:
                time.sleep(0.05)
            tr.exit_known = True
            tr.exit_code = self._exit_code()


def _answered(rx: list[Rx]) -> bool:
    """Lock-step: the step is over once a command and a diag came (valid or not)."""
    names = {r.name for r in rx}
    return "CTRL_COMMAND" in names and "CTRL_DIAG" in names


def _corrupt(msg: can.Message) -> can.Message:
    """The same frame with one payload bit flipped: the CRC (byte 0) no longer matches."""
    data = bytearray(msg.data)
    data[3] ^= 0x08
    return can.Message(arbitration_id=msg.arbitration_id, data=bytes(data),
                       is_extended_id=False)


def _step(plant: Plant, command: Command) -> None:
    try:
        plant.step(command)
    except PlantError:
        plant.step(Plant.safe_command())  # a command the plant cannot take: judged elsewhere
