"""The loopback hub serves nothing and admits only the run's own peers: every attack of issue
18 against it (path traversal however encoded, no or a wrong secret, a browser Origin, a
third client, a stray client that never finishes its request) fails; the right secret
carries frames. Loopback only, bounded waits."""

from __future__ import annotations

import base64
import contextlib
import os
import socket
import stat
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from controller.busspec import loopback_spec
from controller.calibration import Calibration
from controller.hubsecret import HUB_SECRET_ENV, HubRefused, connect, read_secret
from hil_runner.errors import BusOpenError
from hil_runner.loop import hub as hub_module
from hil_runner.loop.buses import bus_endpoint, open_bus
from hil_runner.loop.controller_proc import ControllerProcess
from hil_runner.loop.hub import LoopbackHub
from hil_runner.loop.session import RunSpec, run_cycle
from plant.config import PlantConfig

PASSWD = Path("/etc/passwd")
WS_HEADERS = ("Upgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Version: 13\r\n"
              f"Sec-WebSocket-Key: {base64.b64encode(b'0123456789abcdef').decode()}\r\n"
              "Sec-WebSocket-Protocol: can.binary+json.v1\r\n")


@pytest.fixture()
def hub() -> Iterator[LoopbackHub]:
    h = LoopbackHub()
    yield h
    h.close()


def _path(secret: str | None) -> str:
    return f"/{secret}/"


def exchange(port: int, request: bytes, wait_s: float = 5.0, head_only: bool = False) -> bytes:
    """Send ``request`` raw and read until the hub closes the connection (bounded), or
    with ``head_only`` until the response's headers are in."""
    with socket.create_connection(("127.0.0.1", port), timeout=wait_s) as s:
        s.sendall(request)
        out = b""
        t_end = time.monotonic() + wait_s
        while time.monotonic() < t_end:
            try:
                chunk = s.recv(65536)
            except TimeoutError:
                break
            if not chunk:
                break
            out += chunk
            if head_only and b"\r\n\r\n" in out:
                break
        return out


def status_and_body(response: bytes) -> tuple[int, bytes]:
    head, _, body = response.partition(b"\r\n\r\n")
    return int(head.split(b" ")[1]), body


def get(port: int, target: str, extra: str = "", method: str = "GET") -> tuple[int, bytes]:
    req = f"{method} {target} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n{extra}\r\n"
    return status_and_body(exchange(port, req.encode("latin-1")))


def _frame(i: int) -> can.Message:
    return can.Message(arbitration_id=0x200, data=bytes([i] * 8), is_extended_id=False)


# ------------------------------------------------------------------ serves nothing


UP = 16  # deeper than any site-packages: python-can-remote's own server serves the file
TRAVERSALS = [
    "/" + "../" * UP + "etc/passwd",
    "/" + "%2e%2e/" * UP + "etc/passwd",
    "/" + "%2E%2E%2F" * UP + "etc%2Fpasswd",
    "/" + "..%2f" * UP + "etc%2fpasswd",
    "/" + "....//" * UP + "etc/passwd",
    "/" + "%252e%252e/" * UP + "etc/passwd",
    "/" + "..\\" * UP + "etc\\passwd",
    "//etc/passwd",
    "/etc/passwd",
    "http://127.0.0.1/" + "../" * UP + "etc/passwd",
    "/" + "../" * UP + "proc/self/environ",
    "/",
    "/index.html",
    "/assets/bundle.js",
    "*",
]


@pytest.mark.parametrize("target", TRAVERSALS)
@pytest.mark.parametrize("upgrade", [False, True])
def test_no_path_however_encoded_serves_a_file(
    hub: LoopbackHub, target: str, upgrade: bool
) -> None:
    code, body = get(hub.port, target, WS_HEADERS if upgrade else "")
    assert code in (400, 404), code
    assert body == b""  # bodiless: no file, no trace page, no error page
    if PASSWD.exists():
        assert PASSWD.read_bytes()[:16] not in body


@pytest.mark.parametrize("role", ["bench", "controller"])
def test_paths_below_or_beside_the_secret_are_refused(hub: LoopbackHub, role: str) -> None:
    secret = (hub.spec if role == "bench" else hub.controller_spec).secret
    for target in (f"/{secret}/" + "../" * UP + "etc/passwd", f"/{secret}/index.html",
                   f"/{secret}", f"/{secret}//", f"/{secret}/?x=1", f"/{secret[:-1]}/",
                   f"/{secret}x/", f"/%2F{secret}/", f"/{secret.upper()}/"):
        code, body = get(hub.port, target, WS_HEADERS)
        assert (code, body) == (404, b""), target


@pytest.mark.parametrize("method", ["HEAD", "POST", "PUT", "DELETE", "OPTIONS", "CONNECT"])
def test_methods_other_than_get_are_refused_even_at_the_secret(
    hub: LoopbackHub, method: str
) -> None:
    assert get(hub.port, _path(hub.spec.secret), WS_HEADERS, method=method) == (405, b"")


def test_the_secret_without_a_websocket_upgrade_is_refused(hub: LoopbackHub) -> None:
    assert get(hub.port, _path(hub.spec.secret)) == (400, b"")
    no_key = WS_HEADERS.replace("Sec-WebSocket-Key", "X-Key")
    assert get(hub.port, _path(hub.spec.secret), no_key) == (400, b"")


@pytest.mark.parametrize("origin", ["http://evil.example", "null", "http://127.0.0.1:8000"])
def test_a_browser_origin_is_refused_even_with_the_secret(hub: LoopbackHub, origin: str) -> None:
    for spec in (hub.spec, hub.controller_spec):
        code, body = get(hub.port, _path(spec.secret), WS_HEADERS + f"Origin: {origin}\r\n")
        assert (code, body) == (403, b"")


def test_the_right_raw_upgrade_is_switched(hub: LoopbackHub) -> None:
    # the same request as the refusals above, only the path differs
    req = (f"GET {_path(hub.controller_spec.secret)} HTTP/1.1\r\nHost: x\r\n{WS_HEADERS}\r\n")
    code, _ = status_and_body(exchange(hub.port, req.encode(), head_only=True))
    assert code == 101


# ------------------------------------------------------------------ secrets and peers


@pytest.mark.parametrize("channel", ["ws://127.0.0.1:{port}/", "ws://127.0.0.1:{port}/x/",
                                     "ws://127.0.0.1:{port}/{guess}/"])
def test_clients_without_the_secret_cannot_join(hub: LoopbackHub, channel: str) -> None:
    url = channel.format(port=hub.port, guess=hub.spec.secret[::-1])  # right length, wrong
    with pytest.raises(AssertionError, match="status"):  # python-can-remote: no 101
        can.Bus(interface="remote", channel=url)
    with pytest.raises(BusOpenError):
        open_bus(loopback_spec(hub.port, "A" * 43))


def test_the_client_sends_the_secret_path_and_frames_pass(hub: LoopbackHub) -> None:
    assert hub.spec.secret and hub.spec.secret not in hub.spec.channel + repr(hub.spec)
    # the plant as a client in another process would be (in this one it attaches without one)
    plant, ctl = can.Bus(**hub.spec.bus_kwargs()), open_bus(hub.controller_spec)
    try:
        for i in range(20):
            ctl.send(_frame(i))
        got = []
        for _ in range(20):
            m = plant.recv(timeout=2.0)
            assert m is not None, "frame lost on the hub"
            got.append(m.data[0])
        assert got == list(range(20))
        plant.send(_frame(99))
        back = ctl.recv(timeout=2.0)
        assert back is not None and back.data[0] == 99
        # each frame leaves at once (no Nagle): a lock-step run waits for every answer
        assert len(hub.clients) == 2 and all(
            c._ws.socket.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) for c in hub.clients)
    finally:
        plant.shutdown()
        ctl.shutdown()


def test_a_second_controller_is_refused_and_a_reconnect_is_admitted(
    hub: LoopbackHub, monkeypatch: pytest.MonkeyPatch
) -> None:
    grace = hub_module.ADMIT_GRACE_S
    monkeypatch.setattr(hub_module, "ADMIT_GRACE_S", 0.3)
    first = open_bus(hub.controller_spec)
    try:
        with pytest.raises(BusOpenError):
            open_bus(hub.controller_spec)
        assert get(hub.port, _path(hub.controller_spec.secret), WS_HEADERS) == (409, b"")
    finally:
        first.shutdown()
    # the slot frees as the first one's thread ends (within its 0.5 s receive poll): the
    # real grace covers it, as for a --serve controller rejoining between runs
    monkeypatch.setattr(hub_module, "ADMIT_GRACE_S", grace)
    again = open_bus(hub.controller_spec)
    again.shutdown()


def test_a_third_bench_client_is_refused(hub: LoopbackHub, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(hub_module, "ADMIT_GRACE_S", 0.3)
    buses = [open_bus(hub.spec) for _ in range(hub_module.ROLE_LIMITS["bench"])]
    try:
        with pytest.raises(BusOpenError):
            open_bus(hub.spec)
        ctl = open_bus(hub.controller_spec)  # the controller's slot is its own
        ctl.shutdown()
    finally:
        for b in buses:
            b.shutdown()


def test_the_hub_listens_on_127_0_0_1_only(hub: LoopbackHub) -> None:
    """Read off the listening socket itself: no probe of the machine's other addresses,
    whose traffic would leave loopback."""
    assert hub._server.server_address[0] == "127.0.0.1"
    host, port = hub._server.socket.getsockname()
    assert (host, port) == ("127.0.0.1", hub.port)
    assert hub._server.socket.family == socket.AF_INET  # not a dual-stack [::] listener


# ------------------------------------------------------------------ stray clients


def test_a_client_that_never_finishes_its_request_is_dropped(
    monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(hub_module, "HANDSHAKE_TIMEOUT_S", 0.5)
    h = LoopbackHub()
    try:
        with socket.create_connection(("127.0.0.1", h.port), timeout=5.0) as s:
            t0 = time.monotonic()
            s.sendall(f"GET /{h.spec.secret}/ HTTP/1.1\r\nHost: x\r\n".encode())  # no end
            reply = s.recv(4096)
            assert time.monotonic() - t0 < 3.0
        assert status_and_body(reply) == (408, b"")
    finally:
        h.close()


def test_oversized_headers_are_refused(hub: LoopbackHub) -> None:
    code, body = get(hub.port, _path(hub.spec.secret), WS_HEADERS + "X: " + "a" * 20000 + "\r\n")
    assert (code, body) == (431, b"")


def test_idle_connections_cannot_exhaust_the_hub(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(hub_module, "MAX_PENDING", 3)
    monkeypatch.setattr(hub_module, "HANDSHAKE_TIMEOUT_S", 0.5)
    h = LoopbackHub()
    idle = [socket.create_connection(("127.0.0.1", h.port), timeout=5.0) for _ in range(3)]
    try:
        time.sleep(0.1)
        with socket.create_connection(("127.0.0.1", h.port), timeout=5.0) as extra:
            assert extra.recv(100) == b""  # closed at once, nothing said
        time.sleep(0.8)  # the idle ones time out and free their places
        ok = open_bus(h.spec)
        ok.shutdown()
    finally:
        for s in idle:
            s.close()
        h.close()


# ------------------------------------------------------------------ the secret file


def test_loopback_port_leaves_a_private_secret_file_and_removes_it(
    private_runtime_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    port = _free_port()
    with bus_endpoint(f"loopback:{port}") as ep:
        assert ep is not None
        path = private_runtime_dir / "ahs2-bench" / f"hub-{port}.secret"
        assert str(path) in capsys.readouterr().err
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
        assert stat.S_IMODE(path.parent.stat().st_mode) == 0o700
        assert read_secret(path) == ep.controller_spec.secret != ep.spec.secret
        bus = connect(loopback_spec(port))  # what python -m controller --bus loopback:PORT does
        bus.shutdown()
    assert not path.exists()


def test_a_measurement_tool_joins_with_its_own_secret_beside_the_controllers(
    private_runtime_dir: Path
) -> None:
    port = _free_port()
    with bus_endpoint(f"loopback:{port}") as ep:
        assert ep is not None
        path = private_runtime_dir / "ahs2-bench" / f"hub-{port}.tool.secret"
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
        secret = read_secret(path)
        assert secret not in (ep.controller_spec.secret, ep.spec.secret)
        tool = connect(loopback_spec(port), path)  # an XCP master on the run's bus
        plant = open_bus(ep.spec)
        try:
            plant.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
            got = tool.recv(timeout=5.0)
            assert got is not None and got.arbitration_id == 0x123
            with pytest.raises(OSError):  # one tool at a time
                connect(loopback_spec(port), path)
        finally:
            tool.shutdown()
            plant.shutdown()
    assert not path.exists()


def test_a_port_in_use_keeps_its_owners_secret_file(private_runtime_dir: Path) -> None:
    port = _free_port()
    with bus_endpoint(f"loopback:{port}") as ep:
        assert ep is not None
        path = private_runtime_dir / "ahs2-bench" / f"hub-{port}.secret"
        before = path.read_bytes()
        with pytest.raises(BusOpenError, match=str(port)), bus_endpoint(f"loopback:{port}"):
            pass
        assert path.read_bytes() == before


def test_a_folder_others_can_read_is_refused_before_the_hub_starts(
    private_runtime_dir: Path
) -> None:
    folder = private_runtime_dir / "ahs2-bench"
    folder.mkdir(mode=0o755)
    os.chmod(folder, 0o755)
    port = _free_port()
    with pytest.raises(BusOpenError, match="0755"), bus_endpoint(f"loopback:{port}"):
        pass
    with socket.socket() as s:  # the hub let go of the port
        s.bind(("127.0.0.1", port))


def test_a_stale_secret_is_refused(private_runtime_dir: Path) -> None:
    port = _free_port()
    with bus_endpoint(f"loopback:{port}"):
        path = private_runtime_dir / "ahs2-bench" / f"hub-{port}.secret"
        path.write_text("B" * 43 + "\n")
        with pytest.raises(HubRefused, match="refused"):
            connect(loopback_spec(port))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_hub_close_is_prompt_with_peers_connected(hub: LoopbackHub) -> None:
    bus = can.Bus(**hub.spec.bus_kwargs())
    t = threading.Thread(target=hub.close)
    t0 = time.monotonic()
    t.start()
    t.join(timeout=10.0)
    assert not t.is_alive() and time.monotonic() - t0 < 8.0
    with pytest.raises(Exception):  # noqa: B017 - can_remote raises what the socket raises
        for _ in range(50):
            bus.recv(timeout=0.1)
    with contextlib.suppress(Exception):  # can_remote's client trips on its closed socket
        bus.shutdown()
    can.BusABC.shutdown(bus)  # ... before it marks itself shut down


# ------------------------------------------------------------------ during a real run


class Attacker(threading.Thread):
    """A local process without the secret, trying each attack in rounds until told to stop."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.port, self.rounds = port, 0
        self.joined: list[str] = []
        self.answers: set[int] = set()
        self.stop = threading.Event()

    def run(self) -> None:
        for _ in range(500):  # bounded, whatever the run does
            if self.stop.is_set():
                return
            for target in TRAVERSALS[:3] + TRAVERSALS[10:12]:
                code, body = get(self.port, target)
                self.answers.add(code)
                if body:
                    self.joined.append(f"GET {target} gave {len(body)} bytes")
            code, _ = get(self.port, "/", WS_HEADERS + "Origin: http://evil.example\r\n")
            self.answers.add(code)
            for url in (f"ws://127.0.0.1:{self.port}/", f"ws://127.0.0.1:{self.port}/{'A' * 43}/"):
                try:
                    bus = can.Bus(interface="remote", channel=url)
                except AssertionError:
                    continue
                self.joined.append(url)
                bus.send(_frame(0))  # a CTRL_COMMAND id: it would take over the physics
                bus.shutdown()
            self.rounds += 1
            time.sleep(0.05)


def test_an_attacker_without_the_secret_cannot_join_a_loopback_run(
    plant_config: PlantConfig, cal_file: tuple[Calibration, Path]
) -> None:
    cal, path = cal_file
    spec = RunSpec(cycle="ftp75", strategy="rb", duration_s=20.0)
    with bus_endpoint("loopback") as ep:
        assert ep is not None and ep.spec.hub_port is not None
        attacker = Attacker(ep.spec.hub_port)
        attacker.start()
        try:
            res = run_cycle(spec, ep, plant_config=plant_config, calibration=cal,
                            calibration_path=path, out_dir=None)
        finally:
            attacker.stop.set()
            attacker.join(timeout=30.0)
    assert res.complete, res.error
    assert attacker.rounds >= 2 and not attacker.joined, attacker.joined
    assert attacker.answers <= {400, 403, 404}
    with bus_endpoint("offline") as off_ep:
        off = run_cycle(spec, off_ep, plant_config=plant_config, calibration=cal,
                        calibration_path=path, out_dir=None)
    cols = ["engine_on", "mode", "engine_speed_rpm", "engine_torque_nm", "soc"]
    assert res.timeseries[cols].equals(off.timeseries[cols])  # nothing reached the physics


def test_the_spawned_controller_gets_its_secret_outside_argv(
    hub: LoopbackHub, cal_file: tuple[Calibration, Path], tmp_path: Path
) -> None:
    _, cal_path = cal_file
    secret = hub.controller_spec.secret
    assert secret is not None
    with ControllerProcess(strategy="rb", calibration=cal_path, spec=hub.controller_spec,
                           log_path=tmp_path / "controller.log", deadline_ms=10.0) as proc:
        pid = proc.proc.pid
        for _ in range(200):  # the kernel fills in argv a moment after exec closes our pipe
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
            if cmdline:
                break
            time.sleep(0.01)
        environ = Path(f"/proc/{pid}/environ").read_bytes()
    assert secret.encode() not in cmdline and f"loopback:{hub.port}".encode() in cmdline
    assert f"{HUB_SECRET_ENV}={secret}".encode() in environ.split(b"\0")
