"""C firmware core figures: decide() p50/p99, offline-run speed-up, size, worst stack.

    python benchmarks/bench_firmware.py [--cycle ftp75] [--repeats 3] [--strategy S ...]

1. Builds the core (``make -C controller/firmware lib bench``).
2. Runs the offline plant loop (plant + ControllerNode through the DBC codec, as ``hil-run
   run --bus offline`` without faults) on the cycle with the Python core and with the C core,
   RB, ECMS, A-ECMS and ecms-free (or the ``--strategy`` ones), alternating, and records
   every step's decoded inputs and memory. Wall time per run -> speed-up (best of
   ``--repeats`` each).
3. Times ``ahs2_decide()`` in C on those recorded steps (``build/bench_decide``,
   CLOCK_MONOTONIC around the call only), all steps and engine-on steps (where the ECMS
   search runs; ecms-free searches on every step); the first pass as measured, and per step
   the best of ``--c-repeats`` passes (the work itself: a shared 2-core machine preempts
   single calls for 100+ us); and the same calls through ctypes (what the Python node pays).
4. ``size`` of the core objects and the deepest stack path from ``-fcallgraph-info=su``.
"""

from __future__ import annotations

import argparse
import datetime
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "controller" / "firmware"))

from _machine import cpu_model  # noqa: E402
from firmware_loop import run_loop  # noqa: E402

from controller import ccore  # noqa: E402
from controller.calibration import Calibration  # noqa: E402
from controller.strategy import Inputs, Memory, decide  # noqa: E402

FIRMWARE = ROOT / "controller" / "firmware"
BUILD = FIRMWARE / "build"
CORE_OBJECTS = ("ahs2_core", "ahs2_e2e")


def machine() -> str:
    cpu = cpu_model(platform.processor() or "?")
    import os

    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    return (f"{platform.node()}, {cpu}, {os.cpu_count()} cores, Linux {platform.release()}, "
            f"load average {load} (shared machine)")


def records(steps: list[tuple[Inputs, Memory]]) -> bytes:
    out = bytearray()
    for inp, mem in steps:
        c = ccore.CInputs(out_torque_req_nm=inp.out_torque_req_nm,
                          out_speed_radps=inp.out_speed_radps, veh_speed_mps=inp.veh_speed_mps,
                          soc=inp.soc, batt_voltage_v=inp.batt_voltage_v,
                          batt_current_a=inp.batt_current_a, eng_speed_rpm=inp.eng_speed_rpm,
                          mode=inp.mode, engine_on=int(inp.engine_on))
        out += bytes(c) + bytes(ccore.to_c_memory(mem))
    return bytes(out)


def c_timing(steps: list[tuple[Inputs, Memory]], strategy: str, repeats: int) -> np.ndarray:
    """Per-call ns -> us, shape (repeats, steps): pass r times over the recorded steps."""
    with tempfile.NamedTemporaryFile(suffix=".bin") as f:
        f.write(records(steps))
        f.flush()
        res = subprocess.run([str(BUILD / "bench_decide"), f.name, strategy, str(repeats)],
                             check=True, capture_output=True, text=True)
    t = np.array(res.stdout.split(), dtype=np.float64) / 1000.0
    return t.reshape(repeats, len(steps))


def ctypes_timing(core: ccore.CCore, cal: Calibration, steps: list[tuple[Inputs, Memory]],
                  strategy: str) -> tuple[np.ndarray, np.ndarray]:
    """Per-call time through ctypes, and whether the step ran the engine (the ECMS search)."""
    out = np.empty(len(steps))
    on = np.zeros(len(steps), dtype=bool)
    clock = time.perf_counter_ns
    for k, (inp, mem) in enumerate(steps):
        t0 = clock()
        d, _ = core.decide(inp, mem, cal, strategy)
        out[k] = (clock() - t0) / 1000.0
        on[k] = d.engine_on
    return out, on


def pct(t: np.ndarray) -> str:
    p50, p99 = np.percentile(t, [50, 99])
    return f"p50 {p50:6.1f} us  p99 {p99:6.1f} us  max {t.max():7.1f} us  (n={t.size})"


def sizes() -> list[str]:
    objs = [str(BUILD / "obj" / f"{o}.o") for o in CORE_OBJECTS]
    return subprocess.run(["size", *objs], check=True, capture_output=True,
                          text=True).stdout.rstrip().splitlines()


def worst_stack() -> tuple[int, list[str]]:
    """Deepest path (sum of static frames) through the core's call graph, from ahs2_decide."""
    frame: dict[str, int] = {}
    edges: dict[str, set[str]] = {}
    for o in CORE_OBJECTS:
        text = (BUILD / "obj" / f"{o}.ci").read_text()
        for title, label in re.findall(r'node: \{ title: "([^"]+)" label: "([^"]+)"', text):
            m = re.search(r"\\n(\d+) bytes", label)
            frame[title] = int(m.group(1)) if m else 0
        for a, b in re.findall(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', text):
            edges.setdefault(a, set()).add(b)

    def deepest(f: str, seen: frozenset[str]) -> tuple[int, list[str]]:
        best: tuple[int, list[str]] = (0, [])
        for g in edges.get(f, ()):
            if g not in seen:
                best = max(best, deepest(g, seen | {g}), key=lambda x: x[0])
        return frame.get(f, 0) + best[0], [f"{f.split(':')[-1]} {frame.get(f, 0)}", *best[1]]

    return deepest("ahs2_decide", frozenset({"ahs2_decide"}))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cycle", default="ftp75")
    p.add_argument("--repeats", type=int, default=3, help="offline runs per core (best counts)")
    p.add_argument("--c-repeats", type=int, default=5,
                   help="passes of the C timing over the recorded steps (default 5)")
    p.add_argument("--strategy", action="append", choices=tuple(ccore.STRATEGY_IDS),
                   help="only this strategy (repeatable; default all)")
    a = p.parse_args()
    subprocess.run(["make", "-s", "-C", str(FIRMWARE), "lib", "bench", f"PYTHON={sys.executable}"],
                   check=True)
    cal = Calibration.load_default()
    core = ccore.load(BUILD / "libahs2core.so")
    print(f"machine: {machine()}")
    print(f"date: {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC; command: "
          f"python benchmarks/bench_firmware.py --cycle {a.cycle} --repeats {a.repeats}"
          + "".join(f" --strategy {s}" for s in a.strategy or ()))
    print(f"calibration {cal.hash:08x}; ECMS candidates per step {cal.ecms.candidate_count}")
    for strategy in a.strategy or tuple(ccore.STRATEGY_IDS):
        py_runs, c_runs = [], []
        for i in range(a.repeats):  # alternate, so that both cores see the same machine load
            py_runs.append(run_loop(cal, strategy, a.cycle, decide, record_inputs=(i == 0)))
            c_runs.append(run_loop(cal, strategy, a.cycle, core.decide))
        steps = py_runs[0].inputs
        py_s, c_s = min(r.wall_s for r in py_runs), min(r.wall_s for r in c_runs)
        mpg_py, mpg_c = py_runs[0].figures["mpg"], c_runs[0].figures["mpg"]
        t_all = c_timing(steps, strategy, a.c_repeats)
        t_c = t_all[0]
        t_min = t_all.min(axis=0)  # per step best of c_repeats: the work, not preemption
        t_ct, on = ctypes_timing(core, cal, steps, strategy)
        print(f"\n{strategy}: offline {a.cycle} run ({len(steps)} steps): Python core "
              f"{py_s:.2f} s, C core {c_s:.2f} s, speed-up x{py_s / c_s:.2f} "
              f"(MPG {mpg_py:.3f} vs {mpg_c:.3f})")
        print(f"  C decide(), all steps        {pct(t_c)}")
        # ecms-free searches with the engine off too (EV against engine on), so all steps count
        print(f"  same, per-step best of {a.c_repeats:<3d} {pct(t_min)}")
        if on.any():
            print(f"  C decide(), engine-on steps  {pct(t_c[on])}")
            print(f"  same, per-step best of {a.c_repeats:<3d} {pct(t_min[on])}")
        print(f"  via ctypes, all steps        {pct(t_ct)}")
    print("\nsize (text includes the const tables):")
    for line in sizes():
        print("  " + line)
    total, path = worst_stack()
    print(f"worst stack: {total} bytes along {' -> '.join(path)} (static frames, -fcallgraph-info)")


if __name__ == "__main__":
    main()
