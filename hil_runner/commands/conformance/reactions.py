"""The reaction cases: stale, corrupted and missing state frames, a silent plant, recovery.

A fault episode of the schedule is judged step by step: answered, flagged stale (and the
kind's own bit), held on the first step, in the safe strategy with the safe command by
the (HOLD_STEPS + 1)-th step and until the episode ends; then back to normal.
"""

from __future__ import annotations

from .schedule import CORRUPTED, CORRUPTED_DEMAND, MISSING, RECOVERY_STEPS, SILENT, STALE, Episode
from .trace import Trace
from .verdict import (
    CaseResult,
    Contract,
    episode_windows,
    err,
    fail,
    first_of,
    is_safe_command,
    ok,
    strategy_name,
)


def _reaction(trace: Trace, c: Contract, schedule: tuple[Episode, ...], kind: str,
              name: str, extra_bit: int = 0) -> CaseResult:
    ws = episode_windows(trace, schedule, kind)
    if isinstance(ws, str):
        return err(name, ws)
    ep = next(e for e in schedule if e.kind == kind)
    hello = trace.hello()
    normal = int(hello.signal("HelloStrategyId")) if hello is not None else None
    problems: list[str] = []
    first_safe: int | None = None
    for w in ws:
        cmd, diag = w.command(), w.diag()
        if cmd is None or diag is None:
            problems.append(f"step {w.step}: not answered (its PLANT_DEMAND was intact)")
            continue
        flags, sid = int(diag.signal("FaultFlags")), int(diag.signal("StrategyId"))
        need = c.bit_stale | extra_bit
        if flags & need != need:
            problems.append(f"step {w.step}: FaultFlags 0x{flags:02x} lacks 0x{need:02x}")
        if w.step == ep.start and sid != normal:
            problems.append(f"step {w.step}: strategy {sid} on the first stale step, "
                            f"expected the hold ({normal})")
        if sid == c.safe_id:
            first_safe = w.step if first_safe is None else first_safe
            if not flags & c.bit_fallback or not is_safe_command(cmd):
                problems.append(f"step {w.step}: safe strategy without the fallback flag and "
                                "the safe command (engine off, mode 1, zero set-points)")
        elif first_safe is not None:
            problems.append(f"step {w.step}: left the safe strategy while data still stale")
    latest = ep.start + c.hold_steps
    if first_safe is None or first_safe > latest:
        problems.append(f"no safe strategy (StrategyId {c.safe_id}) by step {latest} "
                        f"({c.hold_steps} held steps at most)")
    if problems:
        return fail(name, first_of(problems, f"{ep.message} {kind}: "))
    held = first_safe - ep.start if first_safe is not None else 0
    return ok(name, f"{ep.message} {kind} from step {ep.start}: held {held} steps flagged "
                    f"stale, then safe strategy {c.safe_id} flagged in CTRL_DIAG")


def reaction_stale(trace: Trace, c: Contract, schedule: tuple[Episode, ...]) -> CaseResult:
    return _reaction(trace, c, schedule, STALE, "reaction.stale_frame", c.bit_counter)


def reaction_corrupted(trace: Trace, c: Contract, schedule: tuple[Episode, ...]) -> CaseResult:
    name = "reaction.corrupted_frame"
    res = _reaction(trace, c, schedule, CORRUPTED, name, c.bit_crc)
    ws = episode_windows(trace, schedule, CORRUPTED_DEMAND)
    if isinstance(ws, str):
        return err(name, ws) if res.passed else res
    answered = [w.step for w in ws if w.command() is not None]
    if answered:
        return fail(name, f"step {answered[0]}: a command answered a PLANT_DEMAND with a "
                          "bad CRC")
    if not res.passed:
        return res
    return ok(name, res.line + f"; no command for the corrupted PLANT_DEMAND of step "
                                f"{ws[0].step}")


def reaction_missing(trace: Trace, c: Contract, schedule: tuple[Episode, ...]) -> CaseResult:
    return _reaction(trace, c, schedule, MISSING, "reaction.missing_frame")


def reaction_silent(trace: Trace, c: Contract, schedule: tuple[Episode, ...]) -> CaseResult:
    name = "reaction.silent_plant"
    ws = episode_windows(trace, schedule, SILENT)
    if isinstance(ws, str):
        return err(name, ws)
    problems: list[str] = []
    sent = 0
    for w in ws:
        for r in w.valid("CTRL_COMMAND"):
            sent += 1
            d = w.diag()
            flags = int(d.signal("FaultFlags")) if d is not None else 0
            safe = d is not None and int(d.signal("StrategyId")) == c.safe_id
            if not (safe and is_safe_command(r) and flags & c.bit_fallback):
                problems.append(f"step {w.step}: a command without a demand that is not the "
                                "flagged safe command")
    if problems:
        return fail(name, first_of(problems))
    how = "no command without a demand" if not sent else f"{sent} safe commands, flagged"
    return ok(name, f"plant silent {len(ws)} steps from step {ws[0].step}: {how}")


def recovery(trace: Trace, c: Contract, schedule: tuple[Episode, ...]) -> CaseResult:
    name = "recovery"
    hello = trace.hello()
    if hello is None:
        return err(name, "no hello: the normal strategy is unknown")
    normal = int(hello.signal("HelloStrategyId"))
    problems: list[str] = []
    took: list[int] = []
    ends = [(ep, nxt.start if nxt else None)
            for ep, nxt in zip(schedule, [*schedule[1:], None], strict=True)]
    for ep, stop in ends:
        ws = [w for w in trace.windows if w.step >= ep.end and (stop is None or w.step < stop)]
        if len(ws) <= RECOVERY_STEPS:
            return err(name, f"the schedule stopped before recovery from {ep.kind}: "
                             f"{trace.aborted or 'unknown'}")
        back: int | None = None
        for w in ws:
            d = w.diag()
            good = (
                w.command() is not None and d is not None
                and int(d.signal("StrategyId")) == normal
                and not int(d.signal("FaultFlags")) & (c.bit_stale | c.bit_fallback)
            )
            if good and back is None:
                back = w.step - ep.end
            if not good and w.step - ep.end >= RECOVERY_STEPS:
                problems.append(f"step {w.step} ({w.step - ep.end} after the {ep.kind} "
                                f"episode): not back to strategy {normal} with stale/fallback "
                                "flags clear")
                break
        took.append(back if back is not None else len(ws))
    if problems:
        return fail(name, first_of(problems))
    return ok(name, f"back to strategy {normal} ({strategy_name(c, normal)}), flags clear, "
                    f"after each of {len(took)} episodes within {max(took)} steps "
                    f"(at most {RECOVERY_STEPS} allowed)")

