"""What the tester saw: every frame the controller sent, in the window it arrived in."""

from __future__ import annotations

from dataclasses import dataclass, field

from dbc.codec import Decoded


@dataclass(frozen=True)
class Rx:
    """One frame from the controller as the tester received it (``t_s`` on the tester's clock)."""

    t_s: float
    name: str  #: DBC message name
    data: bytes
    decoded: Decoded | None  #: None when the frame is unusable (bad CRC, range, DLC)
    error: str | None = None  #: the decode error (one line) when ``decoded`` is None
    crc_ok: bool = True  #: False only for an E2E CRC mismatch

    def signal(self, name: str) -> float | int:
        assert self.decoded is not None
        return self.decoded.signals[name]


@dataclass
class Window:
    """One control step: the plant frames sent (or not) and what came back until the next step."""

    step: int  #: step index on the wire (PLANT_DEMAND.Step)
    episode: str  #: "clean" or the fault being played (see schedule.Episode.kind)
    demand_intact: bool  #: a valid PLANT_DEMAND for this step was sent
    t_demand_s: float | None  #: when PLANT_DEMAND left the tester (None: not sent)
    rx: list[Rx] = field(default_factory=list)

    def valid(self, name: str) -> list[Rx]:
        return [r for r in self.rx if r.name == name and r.decoded is not None]

    def command(self) -> Rx | None:
        """The step's answer: the first usable CTRL_COMMAND in the window (whatever it echoes)."""
        got = self.valid("CTRL_COMMAND")
        return got[0] if got else None

    def diag(self) -> Rx | None:
        got = self.valid("CTRL_DIAG")
        return got[0] if got else None


@dataclass
class XcpTrace:
    """What the tester saw of the ECU's XCP."""

    cmd_id: int = 0
    res_id: int = 0
    #: CTRL_HELLO.HelloXcp of the session's hello; None: no session hello came
    announced: bool | None = None
    supported: bool | None = None  #: None: never asked (not announced, or the session stopped)
    connect: bytes = b""
    upload: bytes | None = None
    upload_want: tuple[int, ...] = ()
    daq_started: bool = False
    dtos: list[tuple[int, bytes]] = field(default_factory=list)  #: (PID, data)
    download_after_step: int | None = None
    errors: list[str] = field(default_factory=list)


@dataclass
class Trace:
    """The whole session as seen on the bus."""

    bus: str
    bench_dbc_hash: int
    deadline_ms: float
    realtime: bool
    wrong_hash: int = 0
    hello_rx: list[Rx] = field(default_factory=list)  #: after the first good start
    probe_rx: list[Rx] = field(default_factory=list)  #: after the wrong-hash start
    probe_sent: bool = False  #: plant frames were sent during the probe
    version_rx: list[Rx] = field(default_factory=list)  #: after the unknown-version start
    version_sent: bool = False  #: plant frames were sent after the unknown-version start
    rehello_rx: list[Rx] = field(default_factory=list)  #: after the good start that follows
    #: the session nonce of each start, by phase (hello, probe, version, rehello)
    nonces: dict[str, int] = field(default_factory=dict)
    #: BENCH_CONTROL starts sent per nonce (the bench repeats a start until it is answered)
    starts: dict[int, int] = field(default_factory=dict)
    hello_timeout_s: float = 0.0
    windows: list[Window] = field(default_factory=list)
    shutdown_sent: bool = False
    shutdown_rx: list[Rx] = field(default_factory=list)  #: after the shutdown frame
    #: spawned controller: its exit code after shutdown (None: still running / not ours)
    exit_code: int | None = None
    exit_known: bool = False  #: the tester could see the process (spawned mode)
    aborted: str | None = None  #: why the schedule stopped early (one line), None if it ran out
    xcp: XcpTrace | None = None  #: the XCP probe's record (conformance/xcp.py)

    def all_rx(self) -> list[Rx]:
        """Every frame from the controller, in arrival order."""
        out = [*self.hello_rx, *self.probe_rx, *self.version_rx, *self.rehello_rx]
        for w in self.windows:
            out += w.rx
        return out + list(self.shutdown_rx)

    def hello(self) -> Rx | None:
        """The answer to the first good start (a hello echoing its nonce)."""
        return first_hello(self.hello_rx, self.nonces.get("hello"))


def first_hello(rx: list[Rx], nonce: int | None = None) -> Rx | None:
    """The first valid CTRL_HELLO in ``rx``; with ``nonce``, the first echoing it."""
    for r in rx:
        if r.name == "CTRL_HELLO" and r.decoded is not None and (
            nonce is None or int(r.signal("HelloSessionNonce")) == nonce
        ):
            return r
    return None
