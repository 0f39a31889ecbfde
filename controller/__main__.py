"""``python -m controller``: the energy-management ECU firmware as its own process.

It owns its loop: receive a frame, check it (E2E CRC/counter), decide, send the
command and a diagnostics frame with its own execution time. It knows the plant
only through the DBC and its calibration file.

Examples::

    python -m controller --strategy ecms --bus vcan0
    python -m controller --strategy rb --calibration my_cal.toml --bus socketcan:can0
    python -m controller --strategy ecms --core c --bus vcan0   # decide() in the C firmware core
    python -m controller export-c --calibration my_cal.toml --out ahs2_cal.h
"""

from __future__ import annotations

import argparse
import gc
import json
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING

from .busspec import BusSpec, BusSpecError, parse_bus_spec
from .interface import STRATEGIES

if TYPE_CHECKING:
    import can

    from .calibration import Calibration
    from .firmware.host import FirmwareNode
    from .node import ControllerNode

#: Prefix of the exit log line carrying the node's counters as JSON.
RX_COUNTERS_PREFIX = "controller: counters "


def _build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m controller",
        description="AHS-II energy-management controller (rule-based or ECMS) on a CAN bus. "
        "It answers each step's plant frames with a CTRL_COMMAND and a CTRL_DIAG "
        "frame, and exits on a BENCH_CONTROL shutdown frame or SIGTERM.",
        epilog="Subcommand: 'python -m controller export-c --calibration FILE --out FILE.h' writes "
        "the calibration tables as a C header for a real ECU.",
    )
    p.add_argument(
        "--strategy",
        choices=STRATEGIES,
        required=True,
        help="rb = the paper's Table 2 rules; ecms = equivalent consumption minimisation; "
        "aecms = ECMS with the equivalence factor from a PI on SOC; ecms-free = ECMS that "
        "also decides engine on/off and the mode from the same cost",
    )
    p.add_argument(
        "--calibration",
        type=Path,
        default=None,
        help="calibration TOML (default: the one shipped with the package)",
    )
    p.add_argument(
        "--bus",
        default="vcan0",
        help="vcan0 | socketcan:CHANNEL | loopback:PORT (the runner's hub on 127.0.0.1) | "
        "remote:ws://127.0.0.1:PORT/ | INTERFACE:CHANNEL (default vcan0)",
    )
    p.add_argument("--dbc", type=Path, default=None, help="DBC file (default: the packaged one)")
    p.add_argument(
        "--deadline-ms",
        type=float,
        default=10.0,
        help="execution-time budget per step; longer steps count as overruns (default 10)",
    )
    p.add_argument(
        "--core",
        choices=("python", "c"),
        default="python",
        help="python = controller/strategy.py (default); c = the C firmware core, built on "
        "first use into the user cache (needs a C compiler and make; same decisions, faster); "
        "with --xcp the firmware's whole node and XCP slave (ahs2_node.c, ahs2_xcp.c) serve "
        "the bus, as the ECU binary does on SocketCAN",
    )
    p.add_argument(
        "--wait-for-bus-s",
        type=float,
        default=60.0,
        help="loopback:PORT only: keep trying to reach the bench's hub for this long, so the "
        "controller can be started before the runner (default 60)",
    )
    p.add_argument(
        "--hub-secret-file",
        type=Path,
        default=None,
        metavar="FILE",
        help="loopback:PORT only: the hub's secret (default: the file the runner names when "
        "its hub starts, $XDG_RUNTIME_DIR/ahs2-bench/hub-PORT.secret or "
        "~/.cache/ahs2-bench/hub-PORT.secret; it must be 0600 and yours)",
    )
    p.add_argument(
        "--serve",
        action="store_true",
        help="stay up after a BENCH_CONTROL shutdown and wait for the next start, as an ECU "
        "does; on loopback:PORT also rejoin the next runner's hub (default: exit, so a "
        "spawned controller ends with its run)",
    )
    p.add_argument(
        "--step-clock-ms",
        type=float,
        default=None,
        metavar="MS",
        help="lock-step: judge data freshness on step time, (last step + 1) x MS, instead of "
        "the wall clock (the bench waits between steps; default: wall clock)",
    )
    p.add_argument(
        "--xcp",
        action="store_true",
        help="serve XCP on CAN (ids XCP_CMD / XCP_RES of the DBC): calibration page, "
        "measurements, DAQ on the control step; see docs/xcp.md and 'hil-run a2l'",
    )
    p.add_argument(
        "--idle-exit-s",
        type=float,
        default=0.0,
        help="exit if no frame arrives for this long (0 = wait forever)",
    )
    return p


def _export_c(argv: list[str]) -> int:
    from .calibration import Calibration
    from .export_c import export_c_header

    p = argparse.ArgumentParser(
        prog="python -m controller export-c",
        description="Write the calibration tables as a C header.",
    )
    p.add_argument("--calibration", type=Path, default=None)
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args(argv)
    cal = Calibration.load(a.calibration) if a.calibration else Calibration.load_default()
    a.out.write_text(export_c_header(cal), encoding="utf-8")
    print(f"wrote {a.out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "export-c":
        return _export_c(argv[1:])
    args = _build_parser().parse_args(argv)
    return run(args)


class _SetupError(Exception):
    """A start-up failure of the controller process (one line, exit 2)."""


def _build_node(args: argparse.Namespace) -> tuple[ControllerNode | FirmwareNode, BusSpec]:
    """The node for ``args``: DBC, calibration, bus spec and decide() core, or ``_SetupError``."""
    from dbc import dbc_hash, load_database
    from dbc.codec import Codec
    from dbc.errors import DbcError

    from .calibration import Calibration, CalibrationError
    from .node import ControllerNode, DecideFn
    from .strategy import decide

    try:
        db = load_database(args.dbc)
        calibration = (
            Calibration.load(args.calibration) if args.calibration else Calibration.load_default()
        )
        spec = parse_bus_spec(args.bus)
    except (DbcError, CalibrationError, BusSpecError, OSError) as exc:
        raise _SetupError(str(exc)) from exc
    if getattr(args, "xcp", False) and args.core == "c":
        # the C ECU's own node and XCP slave (ahs2_node.c, ahs2_xcp.c), not the Python one
        return _firmware_node(args, calibration), spec
    decide_fn: DecideFn = decide
    if args.core == "c":
        from .ccore import CCoreError, load

        try:
            core = load()
            core.check_calibration(calibration)
        except CCoreError as exc:
            raise _SetupError(str(exc)) from exc
        decide_fn = core.decide
    xcp = None
    if getattr(args, "xcp", False):
        from .xcp.endpoint import CMD_MESSAGE, RES_MESSAGE, XcpEndpoint

        xcp = XcpEndpoint(calibration, db.get_message_by_name(CMD_MESSAGE).frame_id,
                          db.get_message_by_name(RES_MESSAGE).frame_id,
                          ident=f"AHS2 controller {args.strategy} ({args.core} core)")
    node = ControllerNode(
        calibration,
        args.strategy,
        Codec(db),
        dbc_hash=dbc_hash(args.dbc),
        deadline_s=args.deadline_ms / 1000.0,
        decide_fn=decide_fn,
        step_clock_s=None if args.step_clock_ms is None else args.step_clock_ms / 1000.0,
        xcp=xcp,
    )
    return node, spec


def _firmware_node(args: argparse.Namespace, calibration: Calibration) -> FirmwareNode:
    from dbc import dbc_hash

    from .ccore import CCoreError
    from .firmware.host import FirmwareNode

    try:
        return FirmwareNode(calibration, args.strategy, dbc_hash(args.dbc),
                            args.deadline_ms / 1000.0,
                            None if args.step_clock_ms is None else args.step_clock_ms / 1000.0,
                            ident=f"AHS2 C firmware {args.strategy}")
    except CCoreError as exc:
        raise _SetupError(str(exc)) from exc


def _print_counters(node: ControllerNode | FirmwareNode, args: argparse.Namespace) -> None:
    s = node.stats
    # one machine-readable line first (the runner's summary reads it), the human line last
    print(f"{RX_COUNTERS_PREFIX}{json.dumps(node.report(), sort_keys=True)}", file=sys.stderr)
    print(
        f"controller: {args.strategy} ({args.core} core) stopped after {s.steps} steps, "
        f"{s.overruns} overruns, "
        f"{s.fallback_steps} safe-fallback steps, rx errors {dict(s.rx_errors) or 0}",
        file=sys.stderr,
    )


def run(args: argparse.Namespace) -> int:
    import can

    def fail(text: str) -> int:
        print(f"controller: {text}", file=sys.stderr)
        return 2

    try:
        node, spec = _build_node(args)
    except _SetupError as exc:
        return fail(str(exc))
    if args.hub_secret_file is not None and spec.hub_port is None:
        return fail(f"--hub-secret-file is for --bus loopback:PORT, not {spec.label}")
    try:
        bus = _open_bus(spec, args.wait_for_bus_s if spec.hub_port is not None else 0.0,
                        secret_file=args.hub_secret_file)
    except Exception as exc:
        return fail(f"cannot open CAN bus {spec.label}: {exc}")

    stop = False

    def on_sigterm(signum: int, frame: FrameType | None) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_sigterm)
    signal.signal(signal.SIGINT, on_sigterm)
    code = 0
    # Everything loaded so far lives for the whole run: keep it out of the collector's
    # scans so a full collection cannot stall a step (an ECU has no GC pauses either).
    gc.freeze()
    try:
        bus.send(node.hello())
        last_rx = time.monotonic()
        while not stop and not (node.shutdown_requested and not args.serve):
            try:
                msg = bus.recv(timeout=0.2)
            except can.CanError:
                raise
            except Exception as exc:  # python-can-remote: the hub went away (WebsocketClosed)
                if spec.hub_port is None or not args.serve:
                    raise can.CanError(f"connection lost ({type(exc).__name__}: {exc})") from exc
                bus = _rejoin(bus, spec, args.wait_for_bus_s, lambda: stop, args.hub_secret_file)
                continue
            now = time.monotonic()
            if msg is None:
                if args.idle_exit_s and now - last_rx > args.idle_exit_s:
                    print(
                        f"controller: no frame for {args.idle_exit_s:.1f} s on {spec.label}, "
                        "exiting",
                        file=sys.stderr,
                    )
                    code = 3
                    break
                continue
            last_rx = now
            refused = node.stats.refused_starts
            for out in node.on_message(msg, now):
                bus.send(out)
            for out in node.poll_xcp():  # after the step's own frames: DAQ never delays them
                bus.send(out)
            if node.stats.refused_starts != refused:
                print(f"controller: {node.refusal}", file=sys.stderr)
    except can.CanError as exc:
        code = fail(f"CAN error on {spec.label}: {exc}")
    except OSError as exc:  # --serve: no next hub came (or SIGTERM while waiting for it)
        code = 0 if stop else fail(f"cannot rejoin {spec.label}: {exc}")
    finally:
        _drop(bus)
    _print_counters(node, args)
    return code


def _drop(bus: can.BusABC) -> None:
    """Shut a bus down whose connection may already be gone.

    python-can-remote's shutdown fails on a closed socket before it marks the bus shut, so
    python-can would try again from ``__del__`` and print a traceback at exit."""
    try:
        bus.shutdown()
    except Exception:
        bus._is_shutdown = True  # noqa: SLF001 - the connection is gone: nothing left to close


def _rejoin(
    bus: can.BusABC, spec: BusSpec, wait_s: float, stopped: Callable[[], bool],
    secret_file: Path | None,
) -> can.BusABC:
    """--serve on loopback:PORT: the runner (and its hub) left; wait for the next one."""
    print(f"controller: the hub on {spec.label} closed; waiting for the next runner",
          file=sys.stderr)
    _drop(bus)
    time.sleep(0.2)
    return _open_bus(spec, wait_s, stopped, secret_file)


def _open_bus(
    spec: BusSpec, wait_s: float, stopped: Callable[[], bool] = lambda: False,
    secret_file: Path | None = None,
) -> can.BusABC:
    """Open the bus; for the loopback hub retry until it is up (the runner hosts it) and
    its secret is there (read again at each try: a new runner writes a new one)."""
    from .hubsecret import HubRefused, connect

    t_end = time.monotonic() + wait_s
    said = False
    refused = False
    while True:
        try:
            return connect(spec, secret_file)
        except OSError as exc:
            if time.monotonic() >= t_end or stopped():
                raise
            if isinstance(exc, HubRefused) and not refused:
                print(f"controller: {exc}; retrying for up to {wait_s:.0f} s", file=sys.stderr)
                refused = said = True
            if not said:
                print(f"controller: waiting up to {wait_s:.0f} s for the hub on {spec.label}",
                      file=sys.stderr)
                said = True
            time.sleep(0.2)


def entry() -> int:
    """``python -m controller`` and ``hil-controller``: :func:`main` in a process of its own.

    python-can (4.6) imports asammdf in ``can.io.mf4`` whenever it is installed, which
    costs 0.4-0.9 s per start here; the controller never reads or writes MF4 (the runner
    does), and an ECU process should be up at once. A ``None`` in ``sys.modules`` makes that
    import fail as if asammdf were absent, for this process only (not for callers of
    :func:`main` in a process that has its own use for it).
    """
    if "asammdf" not in sys.modules:
        sys.modules["asammdf"] = None  # type: ignore[assignment]  # the import system's "absent"
    return main()


if __name__ == "__main__":
    sys.exit(entry())
