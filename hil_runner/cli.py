"""``hil-run``: the bench's one command line.

hil-run paper                      # RB vs ECMS over the bus (auto: vcan0 or loopback)
hil-run paper --bus offline        # the same, in one process (still through the DBC codec)
hil-run cycle ftp75 --strategy ecms --bus vcan0 --out runs/ftp75-ecms
hil-run cycle my_cycle.csv --strategy rb --realtime
hil-run replay runs/paper/ftp75_ecms/can.blf --strategy ecms
hil-run calibrate --out my_cal.toml
hil-run report runs/paper
hil-run timing runs/paper --max-misses 0 --junit timing.xml
hil-run busload
hil-run a2l --out ahs2.a2l
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from controller.calibration import BAND_READINGS, CalibrationError
from controller.interface import STRATEGIES
from dbc.errors import DbcError
from plant.errors import PlantError

from .commands.inputs import check_junit_path
from .commands.limits import add_limit_options
from .commands.verdicts import add_verdict_options
from .errors import ControllerStartError, RunnerError, SessionIntegrityError

EPILOG = """\
buses (--bus):
  auto        vcan0 when it is up, else loopback (default)
  loopback    embedded python-can-remote hub on 127.0.0.1, no root, no kernel CAN
  loopback:PORT  the same hub on a port another terminal names (--controller external)
  offline     one process, every frame still through DBC encode/decode
  vcan0       Linux SocketCAN (socketcan:CHANNEL for others)
  IFACE:CH    any python-can interface, e.g. pcan:PCAN_USBBUS1 for a real ECU

Every run folder holds summary.json / run.json, timeseries.csv, can.blf + can.log, run.mf4
(replayable) and controller.log (spawned controllers). Figures in summary.json name
their cycle, SOC start/end, charge balance, and what was timed on which bus.

exit codes:
  0    ok (every run completed and followed the trace; no E2E error beyond the injected
       faults; every timing limit given was met)
  1    a run failed (controller not starting or lost, plant error, ...): results so far kept
  2    bad input (options, cycle file, fault spec, plant config, bus name; an option that
       cannot apply): nothing ran; replay/report/timing: bad evidence (cut or unreadable
       log, short time series, a limit the run did not measure)
  3    a verdict was broken (a --max-... timing limit, the trace tolerance beyond
       --max-trace-violations, the distance, E2E integrity): the runs completed and wrote
       everything
  130  interrupted (Ctrl-C, SIGTERM): partial results are kept
"""


def _add_run_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--bus",
        default="auto",
        help="auto | loopback | offline | vcan0 | IFACE:CHANNEL (default auto)",
    )
    p.add_argument(
        "--out", type=Path, default=None, metavar="DIR",
        help="folder for summary.json and one folder per run; must be new or empty (default "
        "a new runs/<command>-<time>[-N])",
    )
    p.add_argument(
        "--force", action="store_true",
        help="--out DIR holds an earlier job: move it aside to DIR.old-<time> first "
        "(never mixed, never deleted)",
    )
    p.add_argument("--period-ms", type=float, default=100.0, help="control period (default 100 ms)")
    p.add_argument(
        "--deadline-ms", type=float, default=10.0,
        help="per-step deadline the timing is judged against (default 10 ms)",
    )
    p.add_argument(
        "--liveness-timeout-ms",
        type=float,
        default=2000.0,
        help="lock-step: how long the plant waits for a step's command before it counts as "
        "missing (a late command is applied and counted as a deadline miss; a lost one is "
        "noticed at once from its CTRL_DIAG); 4 missing in a row = safe state, the run "
        "stops (default 2000 ms)",
    )
    p.add_argument(
        "--response-timeout-ms",
        type=float,
        default=None,
        help="--realtime only: how long the plant waits for each step's command before it "
        "holds the last one (default: the deadline)",
    )
    p.add_argument(
        "--realtime",
        action="store_true",
        help="pace steps on the wall clock; a late command is replaced by the last valid one",
    )
    p.add_argument(
        "--rt",
        action="store_true",
        help="real-time hygiene: plant and controller pinned to separate CPUs, SCHED_FIFO "
        "where permitted (one warning line where not)",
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
    _add_band_reading(p)
    p.add_argument(
        "--plant-config", type=Path, default=None, help="plant TOML (component files, parameters)"
    )
    _add_fixed_gears(p)
    p.add_argument(
        "--quiet", action="store_true",
        help="print errors and broken timing limits only (no tables, no progress)",
    )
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
    p.add_argument(
        "--core",
        choices=("python", "c"),
        default="python",
        help="the controller's decide(): python (default) or c, the C firmware core (same "
        "decisions, faster offline and balance runs; built on first use, needs gcc and make)",
    )
    _add_controller_options(p)
    add_limit_options(p)
    add_verdict_options(p)
    _add_junit(p, "also write JUnit XML: one testcase per run and check (completed, "
               "charge-balanced, trace misses, each timing limit)")


def _add_fixed_gears(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--fixed-gears", action="store_true",
        help="the plant's fixed gears FG1-FG4 (plant option [transmission] fixed_gears = true; "
        "off by default: the paper's equations cover the eCVT modes only)",
    )


def _add_controller_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--xcp",
        action="store_true",
        help="the spawned controller serves XCP on CAN (python -m controller --xcp): an XCP "
        "master can measure and calibrate during the run; run.json records every calibration "
        "change (docs/xcp.md)",
    )
    p.add_argument(
        "--xcp-set", action="append", default=None, metavar="STEP:NAME=VALUE",
        help="with --xcp (or an external ECU whose hello announces XCP): the runner DOWNLOADs "
        "a scalar characteristic before step STEP, e.g. 300:ecms.soc_ref=0.58 (repeatable); "
        "in lock-step the change acts from exactly that step; run.json records its old and "
        "new value",
    )
    p.add_argument(
        "--controller",
        choices=("spawned", "external"),
        default="spawned",
        help="spawned: the runner starts python -m controller per run (default); external: a "
        "controller already on the bus (a real ECU, a firmware build, one started by hand; "
        "docs/ecu.md): no process is started, the strategy is the one its CTRL_HELLO announces",
    )
    p.add_argument(
        "--hello-timeout-s",
        type=float,
        default=None,
        help="--controller external: how long to wait for its CTRL_HELLO (default 30 s; "
        "a spawned controller's start is watched through its process instead)",
    )
    p.add_argument(
        "--expect-calibration-hash",
        type=lambda text: int(text, 16),
        default=None,
        metavar="HEX",
        help="--controller external: refuse a controller whose HelloCalibrationHash (low 16 "
        "bits) differs (default: the ECU's own calibration is recorded, not refused)",
    )


def _add_out_quiet(p: argparse.ArgumentParser, out_help: str) -> None:
    """The two options every subcommand has: where its files go, and silence."""
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help=out_help)
    p.add_argument("--quiet", action="store_true", help="print errors only")


def _add_junit(p: argparse.ArgumentParser, text: str) -> None:
    p.add_argument("--junit", type=Path, default=None, metavar="FILE", help=text)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hil-run",
        description="Firmware-in-the-loop bench for AHS-II hybrid energy management: drives the "
        "backward plant through EPA cycles in lock-step with an RB or ECMS controller "
        "over CAN, and reports fuel economy and per-step timing.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=EPILOG,
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_paper_cycle(sub)
    _add_replay(sub)
    _add_calibrate(sub)
    _add_report(sub)
    _add_busload(sub)
    _add_timing(sub)

    from .commands.a2l import add_a2l_parser
    from .commands.conformance.command import add_conformance_parser
    from .commands.dp import add_dp_parser
    from .commands.sweep import add_sweep_parser
    from .commands.tune import add_tune_parser

    add_dp_parser(sub)
    add_tune_parser(sub)
    add_sweep_parser(sub)
    add_conformance_parser(sub)
    add_a2l_parser(sub)
    return parser


def _add_paper_cycle(sub: Any) -> None:
    p = sub.add_parser(
        "paper",
        help="RB vs ECMS on FTP-75 and HWFET, compared with the paper's Tables 3-6",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=EPILOG,
    )
    _add_run_options(p)
    p.add_argument(
        "--strategy",
        choices=STRATEGIES,
        default=None,
        help="only this strategy's runs (an external ECU runs one strategy: default the one "
        "its hello announces)",
    )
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
    p.add_argument(
        "--strategy", choices=STRATEGIES, default=None,
        help="rb = the paper's rule-based baseline; ecms = equivalent consumption "
        "minimisation; aecms = adaptive ECMS; ecms-free = ECMS that also decides engine "
        "on/off and the mode (required unless --controller external: then "
        "taken from its hello, or checked against it)",
    )
    _add_run_options(p)


def _add_replay(sub: Any) -> None:
    p = sub.add_parser(
        "replay", help="re-feed a log's plant frames to a controller and check its answers"
    )
    p.add_argument("log", type=Path, help="can.blf or can.log of an earlier run")
    p.add_argument("--strategy", choices=STRATEGIES, required=True,
                   help="the strategy the controller runs for the replay")
    p.add_argument(
        "--calibration",
        type=Path,
        default=None,
        help="calibration TOML (default: calibration.toml beside the log)",
    )
    p.add_argument(
        "--bus", default="offline", help="offline (default) or a bus with a controller process"
    )
    _add_out_quiet(p, "also write the comparison to DIR/replay.json")


def _add_calibrate(sub: Any) -> None:
    p = sub.add_parser(
        "calibrate", help="build the controller calibration file from the plant's component data"
    )
    _add_out_quiet(p, "folder for calibration.toml (or a .toml file name; default .)")
    p.add_argument("--plant-config", type=Path, default=None,
                   help="plant TOML whose component files the tables come from")
    p.add_argument("--header", type=Path, default=None, metavar="FILE",
                   help="also write the tables as a C header to FILE")
    _add_band_reading(p)


def _add_band_reading(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--band-reading", choices=BAND_READINGS, default=BAND_READINGS[0],
        help="torque Table 2's bands are read on: output_shaft (before the final drive, the "
        "default) or wheel (after it, K_f times larger); the paper's header is ambiguous",
    )


def _add_report(sub: Any) -> None:
    p = sub.add_parser(
        "report", help="regenerate report.md / report.html and figures from a run folder"
    )
    p.add_argument(
        "run_dir", type=Path, help="folder written by 'hil-run paper' or 'hil-run cycle'"
    )
    _add_out_quiet(p, "folder for report.md / report.html / figures (default RUN_DIR)")


def _add_busload(sub: Any) -> None:
    p = sub.add_parser(
        "busload", help="bus load of the message set on a 500 kbit/s classic CAN bus"
    )
    _add_out_quiet(p, "also write the table to DIR/busload.txt")


def _add_timing(sub: Any) -> None:
    p = sub.add_parser(
        "timing",
        help="judge a finished run folder's timing against limits again (no re-run)",
        epilog="exit codes: 0 every limit met, 1 a run in the folder did not complete, "
        "2 bad input or evidence (unreadable folder, a time series shorter than steps_run, "
        "a limit the runs did not measure), 3 a limit broken",
    )
    p.add_argument("run_dir", type=Path, help="folder written by 'hil-run paper' or 'cycle'")
    add_limit_options(p)
    _add_junit(p, "also write the verdicts as JUnit XML")
    _add_out_quiet(p, "also write the verdicts to DIR/timing.json")


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("ahs2-hil-bench")
    except PackageNotFoundError:
        return "unknown (not installed)"


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        # every command that writes JUnit: into an existing folder only (checked first)
        check_junit_path(getattr(args, "junit", None))
        if args.command in ("paper", "cycle"):
            from .commands.run import run_job
            from .loop.stop import stop_signals

            with stop_signals():  # SIGINT / SIGTERM: out within a second, reason written
                return run_job(args, args.out)
        if args.command == "replay":
            from .commands.replay import replay_main

            return replay_main(args)
        if args.command == "calibrate":
            from .commands.calibrate import calibrate_main

            return calibrate_main(args)
        if args.command == "report":
            from .report import report_main

            return report_main(args.run_dir, args.out, quiet=args.quiet)
        if args.command == "busload":
            from .commands.busload import busload_main

            return busload_main(args)
        if args.command == "timing":
            from .commands.timing import timing_main

            return timing_main(args)
        if hasattr(args, "func"):
            return int(args.func(args))
    except (SessionIntegrityError, ControllerStartError) as exc:
        # a second controller, or none that starts or answers: the work failed, not its
        # input (the folder and its complete: false summary exist), so 1, not 2
        print(f"hil-run: run failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    except (RunnerError, PlantError, CalibrationError, DbcError) as exc:
        print(f"hil-run: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # e.g. an --out folder that cannot be written: one line, no traceback
        where = f" {exc.filename}" if exc.filename else ""
        print(f"hil-run: cannot write or read{where}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        print(f"hil-run: interrupted ({str(exc) or 'Ctrl-C'})", file=sys.stderr)
        return 130
    return 2


if __name__ == "__main__":
    sys.exit(main())
