"""``hil-run``: the bench's one command line.

hil-run paper                      # RB vs ECMS over the bus (auto: vcan0 or loopback)
hil-run paper --bus offline        # the same, in one process (still through the DBC codec)
hil-run cycle ftp75 --strategy ecms --bus vcan0 --out runs/ftp75-ecms
hil-run cycle my_cycle.csv --strategy rb --realtime
hil-run replay runs/paper/ftp75_ecms/can.blf --strategy ecms
hil-run calibrate --out my_cal.toml
hil-run report runs/paper
hil-run busload
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import time
from pathlib import Path
from types import FrameType

from controller.calibration import CalibrationError
from controller.interface import STRATEGIES
from dbc.errors import DbcError
from plant.errors import PlantError

from .errors import RunnerError

EPILOG = """\
buses (--bus):
  auto        vcan0 when it is up, else loopback (default)
  loopback    embedded python-can-remote hub on 127.0.0.1, no root, no kernel CAN
  offline     one process, every frame still through DBC encode/decode
  vcan0       Linux SocketCAN (socketcan:CHANNEL for others)
  IFACE:CH    any python-can interface, e.g. pcan:PCAN_USBBUS1 for a real ECU

Every run folder holds summary.json / run.json, timeseries.csv, can.blf + can.log
(replayable) and controller.log. Figures in summary.json name their cycle, SOC
start/end, charge balance, and what was timed on which bus.
"""


def _add_run_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--bus",
        default="auto",
        help="auto | loopback | offline | vcan0 | IFACE:CHANNEL (default auto)",
    )
    p.add_argument(
        "--out", type=Path, default=None, help="run folder (default runs/<command>-<time>)"
    )
    p.add_argument("--period-ms", type=float, default=100.0, help="control period (default 100 ms)")
    p.add_argument(
        "--deadline-ms", type=float, default=10.0, help="per-step deadline (default 10 ms)"
    )
    p.add_argument(
        "--response-timeout-ms",
        type=float,
        default=None,
        help="how long the plant waits for each step's command; a miss holds the last "
        "command, 4 misses in a row = safe state and the run stops (default: the deadline)",
    )
    p.add_argument(
        "--realtime",
        action="store_true",
        help="pace steps on the wall clock; a late command is replaced by the last valid one",
    )
    p.add_argument(
        "--duration-s",
        type=float,
        default=None,
        help="drive only the first N seconds of each cycle",
    )
    p.add_argument(
        "--soc-init", type=float, default=None, help="initial SOC (default from the plant config)"
    )
    p.add_argument(
        "--plant-config", type=Path, default=None, help="plant TOML (component files, parameters)"
    )
    p.add_argument("--quiet", action="store_true", help="no progress line; errors only")
    p.add_argument(
        "--no-balance",
        action="store_true",
        help="skip the offline SOC iteration that finds each run's charge-balanced start "
        "SOC (then runs start at --soc-init or the plant's default)",
    )
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="SPEC",
        help="inject a fault (repeatable): drop|corrupt|dup|replay|dlc=RATE, delay=DUR[..DUR], "
        "silence=DUR@STEP, kill@STEP, freeze[=DUR]@STEP; options ,dir=p2c|c2p|both ,msg=NAME; "
        "e.g. --fault drop=1%% --fault corrupt=0.01,dir=c2p --fault kill@300 "
        "(docs/reliability.md)",
    )
    p.add_argument(
        "--seed", type=int, default=0, help="seed of the fault injector's RNG (default 0)"
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hil-run",
        description="Firmware-in-the-loop bench for AHS-II hybrid energy management: drives the "
        "backward plant through EPA cycles in lock-step with an RB or ECMS controller "
        "over CAN, and reports fuel economy and per-step timing.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=EPILOG,
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser(
        "paper",
        help="RB vs ECMS on FTP-75 and HWFET, compared with the paper's Tables 3-6",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=EPILOG,
    )
    _add_run_options(p)

    p.add_argument(
        "--dp",
        action="store_true",
        help="also solve the dynamic-programming optimum of each cycle (about 20 s) "
        "and show DP / ECMS / RB",
    )

    p = sub.add_parser(
        "cycle",
        help="one cycle with one strategy",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=EPILOG,
    )
    p.add_argument(
        "cycle", help="ftp75 | udds | hwfet | us06 | path to a CSV with time_s,speed_mps[,grade]"
    )
    p.add_argument("--strategy", choices=STRATEGIES, required=True)
    _add_run_options(p)

    p = sub.add_parser(
        "replay", help="re-feed a log's plant frames to a controller and check its answers"
    )
    p.add_argument("log", type=Path, help="can.blf or can.log of an earlier run")
    p.add_argument("--strategy", choices=STRATEGIES, required=True)
    p.add_argument(
        "--calibration",
        type=Path,
        default=None,
        help="calibration TOML (default: calibration.toml beside the log)",
    )
    p.add_argument(
        "--bus", default="offline", help="offline (default) or a bus with a controller process"
    )

    p = sub.add_parser(
        "calibrate", help="build the controller calibration file from the plant's component data"
    )
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--plant-config", type=Path, default=None)
    p.add_argument("--header", type=Path, default=None, help="also write the tables as a C header")

    p = sub.add_parser(
        "report", help="regenerate report.md / report.html and figures from a run folder"
    )
    p.add_argument(
        "run_dir", type=Path, help="folder written by 'hil-run paper' or 'hil-run cycle'"
    )

    sub.add_parser("busload", help="bus load of the message set on a 500 kbit/s classic CAN bus")

    from .commands.dp import add_dp_parser
    from .commands.sweep import add_sweep_parser
    from .commands.tune import add_tune_parser

    add_dp_parser(sub)
    add_tune_parser(sub)
    add_sweep_parser(sub)
    return parser


def _default_out(command: str) -> Path:
    return Path("runs") / f"{command}-{time.strftime('%Y%m%d-%H%M%S')}"


def _on_sigterm(signum: int, frame: FrameType | None) -> None:
    from .loop.session import RunInterrupted

    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # once: let the cleanup finish
    raise RunInterrupted(signal.Signals(signum).name)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command in ("paper", "cycle"):
            from .commands.run import run_job

            previous = None
            with contextlib.suppress(ValueError):  # not the main thread: leave signals alone
                previous = signal.signal(signal.SIGTERM, _on_sigterm)
            try:
                return run_job(args, args.out or _default_out(args.command))
            finally:
                if previous is not None:
                    signal.signal(signal.SIGTERM, previous)
        if args.command == "replay":
            from .commands.replay import replay_main

            return replay_main(args)
        if args.command == "calibrate":
            from .commands.calibrate import calibrate_main

            return calibrate_main(args)
        if args.command == "report":
            from .report import report_main

            return report_main(args.run_dir)
        if args.command == "busload":
            from .commands.busload import busload_main

            return busload_main()
        if hasattr(args, "func"):
            return int(args.func(args))
    except (RunnerError, PlantError, CalibrationError, DbcError) as exc:
        print(f"hil-run: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        print(f"hil-run: interrupted ({exc or 'Ctrl-C'})", file=sys.stderr)
        return 130
    return 2


if __name__ == "__main__":
    sys.exit(main())
