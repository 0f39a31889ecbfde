"""The Python controller node's per-step cost besides decide(): receive, check, encode.

An offline run's CAN log (``can.log``) gives the plant frames of every step; they are fed
to a fresh ``ControllerNode`` whose decide returns one fixed decision at once (frame by
frame, and a step's frames in one ``on_messages`` call as the offline runner does), then the
node's answers to the plant's ``CommandReceiver``, then the plant frames are encoded again.
Each part is timed over ``--reps`` passes and the fastest pass kept (the machine is shared).

    python benchmarks/bench_node.py [--log RUN/can.log] [--reps 7]

Without ``--log`` it makes one first: FTP-75 RB on the Python core, offline.
"""

from __future__ import annotations

import argparse
import gc
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import can

from controller.calibration import Calibration
from controller.node import ControllerNode
from controller.strategy import Decision, Inputs, Memory
from dbc import dbc_hash, load_database
from dbc.codec import Codec, Decoded, DecodeError
from plant.node import CommandReceiver

DECISION = Decision(True, 2, 1500.0, 40.0, reason="bench")


def _decide(inputs: Inputs, memory: Memory, cal: Calibration, strategy: str
            ) -> tuple[Decision, Memory]:
    return DECISION, memory


def plant_frames(log: Path) -> list[tuple[float, int, bytes]]:
    """(time, id, data) of the plant's frames (ids below the controller's 0x200)."""
    out = []
    for line in log.read_text().splitlines():
        t, _channel, frame = line.split()[:3]
        fid, data = frame.split("#")
        if int(fid, 16) < 0x200:
            out.append((float(t[1:-1]), int(fid, 16), bytes.fromhex(data)))
    return out


def one_pass(frames: list[tuple[float, int, bytes]], cal: Calibration) -> list[float]:
    """Seconds for: the node frame by frame, the node a step at a time (``on_messages``, as
    the offline runner feeds it), the plant's receive of its answers, the plant's encoding."""
    codec = Codec(load_database())

    def node() -> ControllerNode:
        return ControllerNode(cal, "rb", Codec(load_database()), dbc_hash=dbc_hash(),
                              decide_fn=_decide, step_clock_s=0.1)

    rx = CommandReceiver(codec)
    msgs = [can.Message(timestamp=t, arbitration_id=i, data=bytearray(d), is_extended_id=False,
                        dlc=8) for t, i, d in frames]
    payloads = [(d.name, d.signals, d.counter) for d in map(codec.decode, msgs)]
    steps: list[list[can.Message]] = [[]]
    demand = codec.frame_id("PLANT_DEMAND")
    for m in msgs:
        steps[-1].append(m)
        if m.arbitration_id == demand:
            steps.append([])
    one, batch = node(), node()
    gc.collect()
    gc.disable()
    try:
        tb = time.perf_counter()
        for s in steps:
            batch.on_messages(s, s[0].timestamp if s else 0.0)
        t0 = time.perf_counter()
        answers = [one.on_message(m, m.timestamp) for m in msgs]
        t1 = time.perf_counter()
        step = 0
        for m, out in zip(msgs, answers, strict=True):
            for a in out:
                a.timestamp = m.timestamp
                try:
                    checked: Decoded | DecodeError = codec.decode(a)
                except DecodeError as exc:
                    checked = exc
                rx.feed(a, m.timestamp, step, previous_diag=True, checked=checked)
            step += bool(out)
        t2 = time.perf_counter()
        for name, signals, counter in payloads:
            codec.encode(name, signals, counter)
        t3 = time.perf_counter()
    finally:
        gc.enable()
    return [t1 - t0, t0 - tb, t2 - t1, t3 - t2]


def _make_log(directory: Path) -> Path:
    subprocess.run([sys.executable, "-m", "hil_runner.cli", "cycle", "ftp75", "--strategy", "rb",
                    "--bus", "offline", "--no-balance", "--quiet", "--core", "python",
                    "--out", str(directory)], check=True, stdout=subprocess.DEVNULL)
    return directory / "ftp75_rb" / "can.log"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--log", type=Path, help="an offline run's can.log (default: make one)")
    ap.add_argument("--reps", type=int, default=7)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        frames = plant_frames(args.log or _make_log(Path(tmp)))
    cal = Calibration.load_default()
    best = [min(x) for x in zip(*(one_pass(frames, cal) for _ in range(args.reps)), strict=True)]
    demand = Codec().frame_id("PLANT_DEMAND")
    steps = sum(1 for _t, fid, _d in frames if fid == demand)
    parts = ("node (decide excluded)", "node, a step at a time", "plant receive",
             "plant encode")
    for what, s in zip(parts, best, strict=True):
        print(f"{what:24s} {s:6.3f} s  {s / steps * 1e6:6.1f} us/step  ({steps} steps)")


if __name__ == "__main__":
    main()
