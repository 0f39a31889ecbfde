"""Where a loopback step's round trip goes: plant encode and send, the hub, the controller, receive.

    python benchmarks/bench_rtt.py [--duration-s 120] [--core c] [--echo-steps 3000]

1. **A real lock-step run** on the loopback hub (``hil-run cycle ftp75 --bus loopback
   --no-balance``, in this process as run_cycle does it, the controller a child process), with
   the plant side's pieces timed per step around the functions that do them: encoding the
   step's state frames (``PlantNode.state_frames``), each frame's send (in-process: the
   relay's encoding and its write to the controller's socket; ``--plant socket``:
   python-can-remote's client and its socket write), the CAN log's per-frame write (a bus
   run writes frame by frame), and the receive side's ``CommandReceiver.feed`` (decode, E2E
   checks). The run's own RTT (state sent -> command received) and the controller's own
   execution time (CTRL_DIAG: PLANT_DEMAND received -> command encoded) come from its records.
2. **The hub alone**: the same hub (127.0.0.1, per-run secrets), the plant's client here and an
   echo client in a child process in the controller's role; per step as many 8-byte frames
   out as a step sends, the echo answers the last one with two frames (command, diag), no
   codec, no decide. What is left of the run's RTT beyond this and the timed pieces is the
   controller process's own receive of the frames before the demand, and scheduling.

The hub relays each frame from the thread that reads it straight to the other peers'
sockets, and the plant (in the hub's process) attaches to it without a socket
(hil_runner/loop/relay.py). ``--plant socket`` makes the plant a WebSocket client of the hub
again, as every other process is. The hub before that relay (a python-can virtual bus and a
writer thread per peer) is measured by running this script at a commit from before it.

Medians (p50) per step. The machine is shared: quote them with the load printed.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import can
from can_remote.client import RemoteBus

from hil_runner.calibrate import build_calibration
from hil_runner.loop import buses, canlog
from hil_runner.loop.hub import LoopbackHub
from hil_runner.loop.relay import LocalPeer
from hil_runner.loop.session import LOOP_SWITCH_INTERVAL_S, RunSpec, run_cycle
from plant import node
from plant.config import PlantConfig

#: the echo: answers frame ``last`` with ids ``reply`` (stdin-free; its bus address in env)
ECHO = """
import os, sys
sys.modules["asammdf"] = None  # as the controller process: no MDF import on start
import can
last, replies = int(sys.argv[1]), [int(x) for x in sys.argv[2].split(",")]
bus = can.Bus(interface="remote", channel=os.environ["BENCH_RTT_URL"])
print("ready", flush=True)
while True:
    m = bus.recv(5.0)
    if m is None:
        break
    if m.arbitration_id == last:
        for i in replies:
            bus.send(can.Message(arbitration_id=i, data=m.data, is_extended_id=False))
"""


@contextmanager
def timed(owner: Any, name: str, spent: dict[str, list[float]]) -> Iterator[None]:
    """Time every call of ``owner.name`` into ``spent[name]`` while inside the block."""
    fn: Callable[..., Any] = getattr(owner, name)
    clock = time.perf_counter

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t0 = clock()
        try:
            return fn(*args, **kwargs)
        finally:
            spent[name].append(clock() - t0)

    setattr(owner, name, wrapper)
    try:
        yield
    finally:
        setattr(owner, name, fn)


def p50_us(values: list[float]) -> float:
    return statistics.median(values) * 1e6 if values else float("nan")


def real_run(duration_s: float, core: str) -> None:
    cfg = PlantConfig.default()
    cal = build_calibration(cfg)
    spent: dict[str, list[float]] = defaultdict(list)
    base = Path(tempfile.mkdtemp(prefix="bench-rtt-"))
    cal.save(base / "cal.toml")
    spec = RunSpec(cycle="ftp75", strategy="rb", core=core, duration_s=duration_s)
    with (buses.bus_endpoint("loopback") as endpoint,
          timed(node.PlantNode, "state_frames", spent),
          timed(RemoteBus, "send", spent),
          timed(LocalPeer, "send", spent),
          timed(canlog.CanLog, "write", spent),
          timed(node.CommandReceiver, "feed", spent)):
        res = run_cycle(spec, endpoint, plant_config=cfg, calibration=cal,
                        calibration_path=base / "cal.toml", out_dir=base / "run")
    if not res.complete:
        raise SystemExit(f"bench_rtt: loopback run failed: {res.error}")
    ts = res.timeseries
    n = len(ts)
    per_step = {k: sum(v) / n * 1e6 for k, v in spent.items()}
    rtt = float(ts["rtt_ms"].median()) * 1000.0
    exe = float(ts["exec_us"].median())
    print(f"real run: FTP-75 RB {core} core, {n} lock-step steps, wall {res.summary['wall_s']} s")
    print(f"  RTT p50 {rtt:7.1f} us   controller exec p50 {exe:6.1f} us (its own, CTRL_DIAG)")
    for k, label in (("state_frames", "encode the state frames"),
                     ("send", "bus send (all frames)"),
                     ("write", "CAN log writes (sent + received)"),
                     ("feed", "CommandReceiver.feed (received)")):
        calls = len(spent[k]) / n
        print(f"  {label:34s} {per_step.get(k, 0.0):6.1f} us/step mean "
              f"({calls:.1f} calls, p50 {p50_us(spent[k]):5.1f} us each)")


def echo_hub(steps: int, frames: int) -> None:
    hub = LoopbackHub()
    env = dict(os.environ, BENCH_RTT_URL=hub.controller_spec.bus_kwargs()["channel"])
    last, replies = 0x100 + frames - 1, "512,528"
    child = subprocess.Popen([sys.executable, "-c", ECHO, str(last), replies], env=env,
                             stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "ready"
        bus = buses.open_bus(hub.spec)
        switch = sys.getswitchinterval()
        sys.setswitchinterval(LOOP_SWITCH_INTERVAL_S)  # as the runner sets it for a bus run
        try:
            for n_out in (1, frames):
                rtts, sends = [], []
                for _ in range(steps):
                    t0 = time.perf_counter()
                    for i in range(frames - n_out, frames):
                        bus.send(can.Message(arbitration_id=0x100 + i, data=bytes(8),
                                             is_extended_id=False))
                    t1 = time.perf_counter()
                    got = 0
                    while got < 2:
                        m = bus.recv(2.0)
                        if m is None:
                            raise SystemExit("bench_rtt: the echo did not answer")
                        got += 1
                        if got == 1:
                            rtts.append(time.perf_counter() - t0)
                    sends.append(t1 - t0)
                p90 = statistics.quantiles(rtts, n=10)[-1] * 1e6
                print(f"hub alone, {n_out} frame(s) out, 2 back: first answer p50 "
                      f"{p50_us(rtts):6.1f} us (p90 {p90:6.1f}), of which the sends "
                      f"{p50_us(sends):5.1f} us")
        finally:
            sys.setswitchinterval(switch)
            bus.shutdown()
    finally:
        child.terminate()
        child.wait(5)
        hub.close()


def plant_over_socket() -> None:
    """The plant as a python-can-remote client of the hub, as other processes are (this
    process only): the hub's relay without the in-process attachment."""
    buses.attach_local = lambda spec: None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=120.0)
    ap.add_argument("--core", default="c", choices=("c", "python"))
    ap.add_argument("--echo-steps", type=int, default=3000)
    ap.add_argument("--plant", default="local", choices=("local", "socket"),
                    help="socket: the plant as a WebSocket client of the hub (see above)")
    args = ap.parse_args()
    if args.plant == "socket":
        plant_over_socket()
    print(f"plant: {args.plant}; load {os.getloadavg()[0]:.2f} at start, {os.cpu_count()} CPUs; "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    real_run(args.duration_s, args.core)
    n_frames = 4  # PLANT_BATTERY, PLANT_POWERTRAIN, PLANT_MG, PLANT_DEMAND
    echo_hub(args.echo_steps, n_frames)
    print(f"load {os.getloadavg()[0]:.2f} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
