"""``hil-run conformance``: the acceptance suite against a spawned or an external controller."""

from __future__ import annotations

import argparse
import contextlib
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from controller.calibration import Calibration
from controller.interface import STRATEGIES
from dbc.codec import Codec

from ...errors import BusOpenError
from ...loop.buses import bus_endpoint, open_bus, resolve_bus_name
from ...loop.controller_proc import ControllerProcess
from ...results.atomic import json_safe, write_json_atomic
from ...results.junit import Case, Suite, write_junit
from .cases import judge
from .tester import ConformanceConfig, ConformanceSession
from .verdict import CASE_NAMES, CaseResult, Contract


def add_conformance_parser(sub: Any) -> None:
    p = sub.add_parser(
        "conformance",
        help="acceptance suite: does a controller on the bus speak the bench protocol "
        "(docs/ecu.md)?",
        description="Plays bench and plant against a controller on the bus: handshake and a "
        "refused DBC hash, E2E CRC and counters, step echo, deadline, DBC ranges, reactions "
        "to stale / corrupted / missing frames and a silent plant, recovery, shutdown. One "
        "line per case; exit 0 only when every case passes.",
    )
    p.add_argument("--controller", choices=("spawned", "external"), default="spawned",
                   help="spawned: start python -m controller (default); external: a "
                   "controller already on the bus (a real ECU, a firmware build)")
    p.add_argument("--strategy", choices=STRATEGIES, default=None,
                   help="spawned only: the strategy to start (required there)")
    p.add_argument("--bus", default="auto",
                   help="auto | loopback (spawned) | loopback:PORT | vcan0 | IFACE:CHANNEL")
    p.add_argument("--deadline-ms", type=float, default=10.0,
                   help="round-trip deadline per step (default 10 ms)")
    p.add_argument("--realtime", action="store_true",
                   help="steps at 100 ms on the wall clock (for an ECU that judges "
                   "freshness on its own clock)")
    p.add_argument("--hello-timeout-s", type=float, default=30.0,
                   help="how long to wait for CTRL_HELLO (default 30 s)")
    p.add_argument("--no-xcp", action="store_true",
                   help="spawned only: start the controller without XCP (its XCP cases are "
                   "then skipped, as for an ECU without XCP)")
    p.add_argument("--calibration", type=Path, default=None,
                   help="external only: the calibration file the ECU runs, for the XCP "
                   "upload case (default: the shipped one)")
    p.add_argument("--junit", type=Path, default=None, help="write the cases as JUnit XML")
    p.add_argument("--out", type=Path, default=None,
                   help="folder for conformance.json and controller.log")
    p.set_defaults(func=conformance_main)


@contextlib.contextmanager
def _spawned(args: argparse.Namespace, spec: Any, out: Path) -> Iterator[ControllerProcess]:
    from plant.config import PlantConfig

    from ...calibrate import build_calibration

    cal_path = out / "calibration.toml"
    args.built_calibration = build_calibration(PlantConfig.default())
    args.built_calibration.save(cal_path)
    # lock-step: the controller judges freshness on step time, as in a run
    step_clock_ms = None if args.realtime else ConformanceConfig().control_period_s * 1000.0
    with ControllerProcess(strategy=args.strategy, calibration=cal_path, spec=spec,
                           log_path=out / "controller.log", deadline_ms=args.deadline_ms,
                           step_clock_ms=step_clock_ms, xcp=not args.no_xcp) as p:
        yield p


def conformance_main(args: argparse.Namespace) -> int:
    if args.controller == "spawned" and args.strategy is None:
        print("hil-run conformance: --controller spawned needs --strategy rb|ecms|aecms|ecms-free",
              file=sys.stderr)
        return 2
    bus_name = resolve_bus_name(args.bus)
    if bus_name == "offline":
        print("hil-run conformance: needs a bus, not --bus offline", file=sys.stderr)
        return 2
    if args.controller == "external" and bus_name == "loopback":
        print("hil-run conformance: an external controller cannot find an ephemeral hub; "
              "name its port on both sides: --bus loopback:PORT", file=sys.stderr)
        return 2
    out = args.out or Path(tempfile.mkdtemp(prefix="hil-conformance-"))
    out.mkdir(parents=True, exist_ok=True)
    cfg = ConformanceConfig(deadline_ms=args.deadline_ms, realtime=args.realtime,
                            hello_timeout_s=args.hello_timeout_s)
    with bus_endpoint(bus_name) as endpoint:
        if endpoint is None:
            raise BusOpenError("conformance needs a bus")
        with contextlib.ExitStack() as stack:
            exit_code = None
            who = "external controller"
            if args.controller == "spawned":
                proc = stack.enter_context(_spawned(args, endpoint.controller_spec, out))
                exit_code = proc.proc.poll
                who = f"python -m controller --strategy {args.strategy}"
            bus = open_bus(endpoint.spec)
            stack.callback(bus.shutdown)
            cal = getattr(args, "built_calibration", None) or (
                Calibration.load(args.calibration) if args.calibration
                else Calibration.load_default())
            session = ConformanceSession(bus, endpoint.label, cfg, exit_code=exit_code,
                                         calibration=cal)
            trace = session.run()
    results = judge(trace, Contract.from_codec(Codec(), args.deadline_ms), session.schedule)
    for r in results:
        print(r.text())
    passed = sum(r.passed for r in results)
    skipped = sum(r.skipped for r in results)
    print(f"conformance: {passed} of {len(results)} cases passed against {who} on "
          f"{endpoint.label}"
          + (f", {skipped} of them skipped (the ECU announces no XCP)" if skipped else "")
          + (f" (stopped early: {trace.aborted})" if trace.aborted else ""))
    write_json_atomic(out / "conformance.json", json_safe({
        "controller": who, "bus": endpoint.label, "deadline_ms": args.deadline_ms,
        "mode": "realtime" if args.realtime else "lock-step", "aborted": trace.aborted,
        "passed": passed == len(results),
        "cases": [{"name": r.name, "passed": r.passed, "error": r.error, "line": r.line,
                   "skipped": r.skipped} for r in results],
    }))
    if args.junit is not None:
        tag = args.strategy if args.controller == "spawned" else "external"
        write_junit(args.junit, [junit_suite(results, f"conformance.{tag}")])
    return 0 if passed == len(results) == len(CASE_NAMES) else 1


def junit_suite(results: list[CaseResult], classname: str) -> Suite:
    """One JUnit test case per conformance case; a failure or error carries its one line."""
    cases = [
        Case(
            name=r.name,
            classname=classname,
            failure=None if r.passed or r.error else r.line,
            error=r.line if r.error else None,
            skipped=r.line if r.skipped else None,
            output=r.line if r.passed and not r.skipped else "",
        )
        for r in results
    ]
    return Suite(classname, cases)
