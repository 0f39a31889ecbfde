"""``hil-run paper`` and ``hil-run cycle``: runs, their folder, summary and printed tables."""

from __future__ import annotations

import argparse
import dataclasses
import platform
import sys
import time
from pathlib import Path
from typing import Any

from tqdm import tqdm

from controller.calibration import Calibration
from dbc import dbc_hash
from dbc.codec import Codec
from plant.config import PlantConfig
from plant.cycles import load_cycle

from ..calibrate import build_calibration
from ..errors import RunnerError
from ..loop.buses import BusEndpoint, bus_endpoint, check_bus_name, open_bus, probe_bus
from ..loop.external import ExternalController, strategy_of
from ..loop.prespawn import NextController
from ..loop.session import (
    RunResult,
    RunSpec,
    decide_fn,
    fault_plan,
    faults_line,
    load_c_core,
    run_cycle,
    run_name,
)
from ..loop.stop import interrupted_reason, is_interrupted
from ..optimum.balance import Balance, balance_core, find_balances
from ..report.data import run_folder_name
from ..report.write import write_report
from ..results.atomic import write_json_atomic
from ..results.checks import job_suite
from ..results.junit import Suite, write_junit
from ..results.paper import comparison, dp_text, tables_text
from ..results.verdicts import TimingLimits, Verdict, broken, judge
from .inputs import InputError, check_run_options, claim_out
from .verdicts import check_options_apply, judge_runs, trace_text, unmeasured

#: how long --controller external waits for the ECU's CTRL_HELLO unless told
HELLO_TIMEOUT_S = 30.0

#: exit codes (documented in ``hil-run --help`` and the README)
EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_TIMING, EXIT_INTERRUPTED = 0, 1, 2, 3, 130

PAPER_RUNS = (("ftp75", "rb"), ("ftp75", "ecms"), ("hwfet", "rb"), ("hwfet", "ecms"))


def _specs(args: argparse.Namespace, strategy: str | None = None) -> list[RunSpec]:
    """The job's runs; ``strategy`` (an external controller's) restricts them to it."""
    common: dict[str, Any] = dict(
        control_period_s=args.period_ms / 1000.0,
        deadline_ms=args.deadline_ms,
        response_timeout_ms=args.response_timeout_ms,
        liveness_timeout_ms=args.liveness_timeout_ms,
        rt=args.rt,
        realtime=args.realtime,
        duration_s=args.duration_s,
        soc_init=args.soc_init,
        faults=tuple(getattr(args, "fault", None) or ()),
        seed=getattr(args, "seed", 0),
        core=args.core,
        xcp=getattr(args, "xcp", False),
        xcp_set=tuple(getattr(args, "xcp_set", None) or ()),
    )
    want = strategy or getattr(args, "strategy", None)
    if args.command == "paper":
        runs = [(c, s) for c, s in PAPER_RUNS if want is None or s == want]
        if want is not None and not runs:  # an external ECU's aecms or "other": its own runs
            runs = [(c, want) for c in dict.fromkeys(c for c, _ in PAPER_RUNS)]
    else:
        runs = [(args.cycle, want or "rb")]  # without a strategy: only checked (below)
    specs = [RunSpec(cycle=c, strategy=s, **common) for c, s in runs]
    # every input is checked before any work: one line and exit 2, nothing written
    offline = check_bus_name(args.bus) == "offline"
    for spec in specs:
        load_cycle(spec.cycle, dt_s=spec.control_period_s)
        fault_plan(spec, bus_run=not offline, controller_process=not _external(args))
    TimingLimits.from_args(args)
    if args.core == "c":  # not built: say so now (its calibration is checked once it is built)
        if _external(args):
            raise RunnerError("--core c runs the bench's own controller on the C core; an "
                              "external controller decides on its own (drop --core)")
        load_c_core()
    return specs


def _external(args: argparse.Namespace) -> bool:
    return getattr(args, "controller", "spawned") == "external"


def _check_controller_args(args: argparse.Namespace) -> None:
    """One-line errors for a controller choice that cannot work, before anything runs."""
    bus = check_bus_name(args.bus)
    if bus.split(":", 1)[0] == "virtual":
        raise InputError(f"--bus {args.bus}: a python-can virtual bus lives inside one process, "
                         "so no controller process can reach it; use --bus loopback (or "
                         "loopback:PORT for --controller external), or offline")
    if getattr(args, "xcp", False) and (_external(args) or bus == "offline"):
        raise InputError("--xcp: the bench's spawned controller serves XCP on a bus (the "
                         "Python node, or with --core c the C firmware's node and slave); "
                         "offline there is no bus, and an external controller is started "
                         "with its own --xcp")
    if getattr(args, "xcp_set", None):
        if not getattr(args, "xcp", False) and not _external(args):
            raise InputError("--xcp-set needs --xcp (the controller must serve XCP; an "
                             "external one announces it in its hello)")
        from controller.calibration import Calibration

        from ..loop.xcp_script import parse_xcp_set

        shape = Calibration.load_default()  # the page's layout; the run's has the same
        for text in args.xcp_set:
            parse_xcp_set(text, shape)
    if not _external(args):
        if args.command == "cycle" and args.strategy is None:
            raise RunnerError("hil-run cycle: --strategy is required (it is taken from the "
                              "controller's hello only with --controller external)")
        return
    if bus == "offline":
        raise RunnerError("--controller external needs a bus (it cannot run offline)")
    if bus == "loopback":
        raise RunnerError("--controller external cannot find an ephemeral hub: name its port "
                          "on both sides, e.g. --bus loopback:47100 and python -m controller "
                          "--bus loopback:47100")


def _external_strategy(
    args: argparse.Namespace, endpoint: BusEndpoint, ext: ExternalController, cal_hash: int
) -> str:
    """Ask the external controller what it runs (its hello), before the runs are named."""
    bus = open_bus(endpoint.spec)
    try:
        hello = ext.begin(bus, Codec(), dbc_hash(), label=endpoint.label,
                          strategy=getattr(args, "strategy", None), calibration_hash=cal_hash)
    finally:
        bus.shutdown()
    strategy = strategy_of(hello)
    assert strategy is not None  # begin() refuses a strategy the bench does not know
    if not args.quiet:
        same = "the bench's" if hello.calibration_hash == cal_hash & 0xFFFF else (
            f"not the bench's {cal_hash & 0xFFFF:04x}: its own")
        print(f"external controller on {endpoint.label}: {strategy}, DBC {hello.dbc_hash:06x}, "
              f"calibration {hello.calibration_hash:04x} ({same})")
    return strategy


def run_job(args: argparse.Namespace, out: Path | None) -> int:
    """Check every input, then claim ``out`` (None: a new default folder) and run the job.

    Nothing is created before the last check passed: options, cycles, faults, limits,
    plant config and its component files, the calibration (and the C core for it), and
    the bus (a hub's port, an interface that must open)."""
    check_run_options(args)
    _check_controller_args(args)
    specs = _specs(args)
    check_options_apply(args, specs)
    limits = TimingLimits.from_args(args)
    cfg = PlantConfig.from_toml(args.plant_config) if args.plant_config else PlantConfig.default()
    if getattr(args, "fixed_gears", False):
        cfg = dataclasses.replace(
            cfg, transmission=dataclasses.replace(cfg.transmission, fixed_gears=True)
        )
    if args.soc_init is not None:
        cfg.with_soc_init(args.soc_init)  # the plant's own rule for its SOC, checked now
    # reads every component file
    calibration = build_calibration(cfg, band_reading=getattr(args, "band_reading", "output_shaft"))
    if args.core != "python":  # a C core that is not built or not for this calibration: say so now
        decide_fn(args.core, calibration)
    bus_name = check_bus_name(args.bus)
    probe_bus(bus_name)  # vcan0 missing: now, not after the balance
    with bus_endpoint(bus_name) as endpoint:  # one endpoint (and hub: its port) for every run
        out, moved = claim_out(out, args.command, force=getattr(args, "force", False))
        summary = _start_summary(args, limits, moved)
        write_json_atomic(out / "summary.json", summary)
        results: list[RunResult] = []
        try:
            failed = _job(args, out, specs, endpoint, cfg, calibration, summary, results)
            if failed is None and getattr(args, "dp", False):
                summary["dp"] = _dp_runs(args, out, cfg, summary)
        except KeyboardInterrupt as exc:  # between runs, in the balance, in the DP
            failed = interrupted_reason(exc)
        except BaseException as exc:  # a crash still leaves a summary that says what happened
            summary.update(complete=False, reason=f"{type(exc).__name__}: {exc}".splitlines()[0],
                           finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
            write_json_atomic(out / "summary.json", summary)
            raise
        verdicts = _judge(results, limits, out)
        evidence = judge_runs(results, getattr(args, "max_trace_violations", 0))
        summary.update(comparison(summary))
        failed, report_md = _finish(out, summary, failed)
    if getattr(args, "junit", None):
        write_junit(args.junit, [_suite(args, summary, specs, verdicts)])
    if failed:
        print(f"hil-run: run failed: {failed} (partial results in {out})", file=sys.stderr)
        for r in results:
            line = faults_line(r.summary.get("faults", {}))
            if line:
                print(
                    f"hil-run: {r.summary['cycle']} {r.summary['strategy']} {line}", file=sys.stderr
                )
        return EXIT_INTERRUPTED if is_interrupted(failed) else EXIT_FAILED
    assert report_md is not None  # _finish wrote it
    if not args.quiet:
        _print_results(args, summary, results, out, report_md)
    bad = [v for vs in verdicts.values() for v in broken(vs)]
    lines = [v.line(str(out / v.run)) for v in bad] + unmeasured(verdicts, out) + evidence
    for line in lines:
        print(f"hil-run: {line}", file=sys.stderr)
    return EXIT_TIMING if lines else EXIT_OK


def _start_summary(
    args: argparse.Namespace, limits: TimingLimits, moved: Path | None
) -> dict[str, Any]:
    summary: dict[str, Any] = {
        "command": args.command,
        "complete": False,
        "reason": "running",
        "bus_requested": args.bus,
        "machine": {
            "host": platform.node(),
            "python": platform.python_version(),
            "platform": platform.platform(),
        },
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "runs": [],
    }
    if moved is not None:
        summary["previous_job_moved_to"] = str(moved)
    if not limits.empty:
        summary["timing_limits"] = limits.as_dict()
    return summary


def _finish(
    out: Path, summary: dict[str, Any], failed: str | None
) -> tuple[str | None, Path | None]:
    """The final summary and the report: ``complete: true`` only once the report is written.

    Interrupted, no report is drawn (it takes seconds; the job must end within one):
    ``hil-run report OUT`` draws it from what was saved. A signal while it is drawn
    ends the job the same way."""
    summary["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    later = f"not written: the job was interrupted; hil-run report {out} draws what was saved"
    if is_interrupted(failed):
        summary.update(complete=False, reason=failed, report=later)
        write_json_atomic(out / "summary.json", summary)
        return failed, None
    final = {**summary, "complete": failed is None, "reason": failed or "done"}
    # on disk until the report exists: not complete, and why
    summary.update(complete=False, reason=failed or "writing the report")
    write_json_atomic(out / "summary.json", summary)
    t0 = time.perf_counter()
    try:
        report_md = write_report(out, summary=final)
        if isinstance(final.get("phases_s"), dict):
            final["phases_s"]["report"] = round(time.perf_counter() - t0, 3)
    except KeyboardInterrupt as exc:
        failed = f"{interrupted_reason(exc)} while the report was written"
        summary.update(complete=False, reason=failed, report=later)
        write_json_atomic(out / "summary.json", summary)
        return failed, None
    except Exception as exc:  # the runs are kept; the summary says the report is why
        why = f"{type(exc).__name__}: {exc}".splitlines()[0]
        summary.update(complete=False, reason=f"the report failed: {why}")
        write_json_atomic(out / "summary.json", summary)
        raise
    summary.clear()
    summary.update(final)
    write_json_atomic(out / "summary.json", summary)
    return failed, report_md


def _job(
    args: argparse.Namespace,
    out: Path,
    specs: list[RunSpec],
    endpoint: BusEndpoint | None,
    cfg: PlantConfig,
    calibration: Calibration,
    summary: dict[str, Any],
    results: list[RunResult],
) -> str | None:
    cal_path = out / "calibration.toml"
    calibration.save(cal_path)
    summary["calibration_file"] = str(cal_path)
    summary["band_reading"] = calibration.rb.band_reading
    # the job's phases on the wall clock (imports and checks before them: the command's
    # wall time minus these)
    phases: dict[str, float] = summary.setdefault("phases_s", {})
    t0 = time.perf_counter()
    balances, ext = _prepare(args, specs, endpoint, cfg, calibration.hash, cal_path, summary)
    phases["balance"] = round(time.perf_counter() - t0, 3)
    write_json_atomic(out / "summary.json", summary)
    t0 = time.perf_counter()
    try:
        return _run_all(
            args, out, specs, endpoint, cfg, calibration, cal_path, summary, results, balances,
            ext,
        )
    finally:
        phases["runs"] = round(time.perf_counter() - t0, 3)


def _prepare(
    args: argparse.Namespace,
    specs: list[RunSpec],
    endpoint: BusEndpoint | None,
    cfg: PlantConfig,
    cal_hash: int,
    cal_path: Path,
    summary: dict[str, Any],
) -> tuple[list[Balance | None], ExternalController | None]:
    """The runs as they will run (``specs`` in place): an external controller's strategy,
    or balanced start SOCs."""
    balances: list[Balance | None] = [None] * len(specs)
    if _external(args):
        assert endpoint is not None  # _check_controller_args
        ext = ExternalController(args.hello_timeout_s or HELLO_TIMEOUT_S,
                                 args.expect_calibration_hash,
                                 needs_xcp=bool(getattr(args, "xcp_set", None)))
        specs[:] = _specs(args, _external_strategy(args, endpoint, ext, cal_hash))
        summary["controller"] = "external"
        summary["balance"] = (
            "skipped: an external controller cannot be run offline, so there is no SOC "
            "iteration; runs start at --soc-init or the plant's default SOC"
        )
        return [None] * len(specs), ext
    if args.soc_init is None and not args.no_balance:
        core, note = balance_core(args.core, cal_hash, {s.strategy for s in specs})
        summary["balance_core"] = core if note is None else f"{core} ({note})"
        if note is not None and not args.quiet:
            print(f"balance on the {core} core: {note}")
        balances = list(_balance(args, specs, cfg, cal_path, core))
        specs[:] = [
            dataclasses.replace(spec, soc_init=b.soc_start) if b and b.points else spec
            for spec, b in zip(specs, balances, strict=True)
        ]
        summary["balance"] = [b.as_dict() if b else None for b in balances]
    return balances, None


def _judge(
    results: list[RunResult], limits: TimingLimits, out: Path
) -> dict[str, list[Verdict]]:
    """Each completed run's timing verdicts, also kept in its run.json and summary."""
    verdicts: dict[str, list[Verdict]] = {}
    if limits.empty:
        return verdicts
    for r in results:
        name = run_name(r.spec)
        vs = judge(name, r.summary, limits)
        verdicts[name] = vs
        r.summary["timing_verdicts"] = [
            {"option": v.option, "limit": v.limit, "measured": v.measured, "status": v.status}
            for v in vs
        ]
        if r.out_dir is not None:
            write_json_atomic(r.out_dir / "run.json", r.summary)
    return verdicts


def _suite(
    args: argparse.Namespace,
    summary: dict[str, Any],
    specs: list[RunSpec],
    verdicts: dict[str, list[Verdict]],
) -> Suite:
    ran = [(run_name_of(s), s, verdicts.get(run_name_of(s), [])) for s in summary["runs"]]
    have = {name for name, _, _ in ran}
    not_run = [run_name(s) for s in specs if run_name(s) not in have]
    asked = args.soc_init is None and not args.no_balance and not _external(args)
    return job_suite(args.command, ran, balance_asked=asked, not_run=not_run)


def _print_results(
    args: argparse.Namespace,
    summary: dict[str, Any],
    results: list[RunResult],
    out: Path,
    report_md: Path,
) -> None:
    print()
    if args.command == "paper":
        print(tables_text(summary))
        if summary.get("dp"):
            print("\n" + dp_text(summary))
    for r in results:
        s = r.summary
        t = s["timing"]
        rtt = (
            ""
            if t["rtt_p99_ms"] is None
            else f", rtt p50/p99 {t['rtt_p50_ms']:.2f}/{t['rtt_p99_ms']:.2f} ms"
        )
        print(
            f"{s['cycle']} {s['strategy']}: {_mpg(s['mpg'])} MPG "
            f"(balanced {_mpg(s['mpg_balanced'])}"
            f"{', extrapolated' if s.get('balance_extrapolated') else ''}), "
            f"SOC {s['soc_start']:.3f}->{s['soc_end']:.3f}, "
            f"NEC {_nec(s['nec_share'])}, "
            f"trace misses {s['trace_misses']}, {trace_text(s)}; "
            f"exec p99 {_ms(t['exec_p99_ms'])} ms{rtt}, "
            f"deadline misses {t['misses']} of {t['steps']} "
            f"({t['mode']}, {t['deadline_ms']:.0f} ms, on {t['bus']})"
        )
        if t.get("lateness_max_ms") is not None:  # realtime: how well the schedule was kept
            print(
                f"  schedule: period p50/p99/max {_ms(t['period_p50_ms'])}/"
                f"{_ms(t['period_p99_ms'])}/{_ms(t['period_max_ms'])} ms "
                f"(target {t['period_target_ms']:.0f}), lateness p99/max "
                f"{_ms(t['lateness_p99_ms'])}/{_ms(t['lateness_max_ms'])} ms, "
                f"{t['lagging_steps']} steps a period or more behind"
            )
        line = faults_line(s.get("faults", {}))
        if line:
            print(f"  {line}")
    print(f"\nresults: {out / 'summary.json'}\nreport:  {report_md.with_suffix('.html')}")


def _ms(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.3f}"


def _dp_runs(
    args: argparse.Namespace, out: Path, cfg: PlantConfig, summary: dict[str, Any]
) -> list[dict[str, Any]]:
    """Each paper cycle's free DP optimum and rule DP, written beside the runs (OUT/<cycle>_dp/,
    OUT/<cycle>_dp_rules/); the rule DP obeys the rules of the runs' own calibration file.

    Both start and end at the SOC the cycle's ECMS run was balanced at (the config's SOC
    without one): the rules depend on SOC (below 0.55 they hold the engine on at 20-40 km/h),
    so the split of ECMS's gap is measured at ECMS's own SOC level."""
    from ..optimum.dp import DpGrid, run_dp
    from ..optimum.dp_rules_sim import run_dp_rules

    calibration = Calibration.load(summary["calibration_file"])
    runs = summary["runs"]

    keep = ("cycle", "mpg", "mpg_balanced", "soc_start", "soc_end", "nec_share", "trace_misses")
    out_rows = []
    for cycle in ("ftp75", "hwfet"):
        soc = next(
            (r["soc_start"] for r in runs if (r["cycle"], r["strategy"]) == (cycle, "ecms")),
            cfg.soc_init,
        )
        at = cfg.with_soc_init(float(soc))
        if not args.quiet:
            print(f"dynamic programming optimum on {cycle} at SOC {soc:.3f}: free, then under "
                  "the rules ...", flush=True)
        s = run_dp(cycle, at, DpGrid(), duration_s=args.duration_s, out_dir=out)
        r = run_dp_rules(cycle, at, calibration, DpGrid(), duration_s=args.duration_s,
                         out_dir=out)
        rules = {k: r.get(k) for k in keep if k != "cycle"}
        rules |= {"solve_s": r["dp"]["solve_s"], "rule_violations": r["dp"]["rule_violations"]}
        out_rows.append(
            {k: s.get(k) for k in keep}
            | {"cycle": cycle, "solve_s": s["dp"]["solve_s"], "rules": rules}
        )
    return out_rows


def run_name_of(run: dict[str, Any]) -> str:
    return run_folder_name(str(run.get("cycle", "?")), str(run.get("strategy", "?")))


def _nec(share: float | None) -> str:
    """None when no fuel was burnt (the share is then infinite): say so, do not crash."""
    return "n/a (no fuel burnt)" if share is None else f"{share * 100:+.2f} % of fuel"


def _mpg(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.1f}"


def _balance(
    args: argparse.Namespace, specs: list[RunSpec], cfg: PlantConfig, cal_path: Path, core: str
) -> list[Balance]:
    """Each run's charge-balanced start SOC, by offline SOC iteration (worker processes:
    :func:`~..optimum.balance.balance_workers`) on ``core`` (:func:`balance_core`)."""
    if not args.quiet:
        print(
            "finding each run's charge-balanced start SOC (offline SOC iteration, SAE J1711 style)"
        )
    t0 = time.perf_counter()
    clean = [dataclasses.replace(s, faults=(), realtime=False, core=core) for s in specs]
    balances = find_balances(clean, cfg, cal_path)
    if not args.quiet:
        for b in balances:
            if not b.points:  # its first offline run did not complete: the bus run will say why
                print(f"  {b.cycle} {b.strategy}: no balanced start SOC (the offline run "
                      "did not complete)")
                continue
            its = " -> ".join(f"{p.soc_start:.3f}" for p in b.points)
            print(
                f"  {b.cycle} {b.strategy}: start SOC {its}, "
                f"NEC {b.points[-1].nec_share * 100:+.2f} % of fuel"
                + ("" if b.converged else " (did not converge)")
            )
        print(f"  ({time.perf_counter() - t0:.0f} s on the {core} core)")
    return balances


def _run_all(
    args: argparse.Namespace,
    out: Path,
    specs: list[RunSpec],
    endpoint: BusEndpoint | None,
    cfg: PlantConfig,
    calibration: Any,
    cal_path: Path,
    summary: dict[str, Any],
    results: list[RunResult],
    balances: list[Balance | None],
    external: ExternalController | None,
) -> str | None:
    failed: str | None = None
    nxt = NextController(specs, endpoint, cal_path, out, external)
    try:
        for i, (spec, balance) in enumerate(zip(specs, balances, strict=True)):
            failed = _run_one(args, out, i, spec, balance, endpoint, cfg, calibration, cal_path,
                              summary, results, external, nxt)
            if failed is not None:
                break
    finally:
        nxt.discard()  # a run that failed or was interrupted: its successor's is reaped
    return failed


def _run_one(
    args: argparse.Namespace, out: Path, i: int, spec: RunSpec, balance: Balance | None,
    endpoint: BusEndpoint | None, cfg: PlantConfig, calibration: Any, cal_path: Path,
    summary: dict[str, Any], results: list[RunResult], external: ExternalController | None,
    nxt: NextController,
) -> str | None:
    """Run ``spec`` (the job's run number ``i``), record it; one line if it did not complete."""
    bar = (
        None
        if args.quiet or not sys.stderr.isatty()  # progress: a terminal's stderr only
        else tqdm(
            total=1,
            file=sys.stderr,
            unit="step",
            leave=True,
            dynamic_ncols=True,
            desc=f"{spec.cycle} {spec.strategy}",
            bar_format="{percentage:3.0f}%|{bar:24}| {desc}",
        )
    )

    def progress(
        k: int, n: int, wall_s: float, bar: Any = bar, spec: RunSpec = spec
    ) -> None:
        if bar is None:
            return
        bar.total = n
        bar.n = k
        bar.set_description_str(
            f"{spec.cycle} {spec.strategy}: step {k}/{n}, "
            f"sim {k * spec.control_period_s:.0f} s, "
            f"wall {wall_s:.1f} s",
            refresh=True,
        )

    res = run_cycle(
        spec,
        endpoint,
        plant_config=cfg,
        calibration=calibration,
        calibration_path=cal_path,
        out_dir=out / run_name(spec),
        progress=progress,
        external=external,
        controller=nxt.take(),
        after_drive=lambda run: nxt.start_after(i, run),
    )
    if bar is not None:
        bar.close()
    if balance is not None and balance.points and not spec.faults:
        # The run starts at the balanced SOC; its charge-balanced MPG is the SOC
        # iteration's (same numbers offline and on the bus).
        res.summary["mpg_balanced"] = balance.mpg_at_zero_nec
        res.summary["balance_method"] = balance.method
        res.summary["balance_extrapolated"] = balance.extrapolated
    results.append(res)
    summary["runs"].append(res.summary)
    write_json_atomic(out / "summary.json", summary)
    if not res.complete:
        return f"{run_name(spec)}: {res.error}"
    return None
