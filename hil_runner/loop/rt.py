"""Opt-in real-time hygiene (``--rt``): the plant and the controller on separate CPUs,
SCHED_FIFO where the OS permits it.

Nothing here is needed for correct results (lock-step does not depend on timing); it
only reduces deadline misses under load. Every step that is not permitted becomes one
warning line; nothing raises.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass, field

#: SCHED_FIFO priorities: the plant waits on the controller, so the controller goes higher.
PLANT_PRIORITY = 10
CONTROLLER_PRIORITY = 20


@dataclass(frozen=True)
class RtPlan:
    plant_cpus: frozenset[int]
    controller_cpus: frozenset[int]
    warnings: tuple[str, ...] = field(default=())


def plan_cpus(available: set[int] | frozenset[int]) -> RtPlan:
    """Split the CPUs this process may use: the last one for the controller, the rest for
    the plant (with one CPU both share it, and that is a warning)."""
    cpus = sorted(available)
    if not cpus:
        raise ValueError("no CPU available")
    if len(cpus) == 1:
        one = frozenset(cpus)
        return RtPlan(one, one, (f"--rt: only CPU {cpus[0]} is available; plant and "
                                 "controller share it",))
    return RtPlan(frozenset(cpus[:-1]), frozenset(cpus[-1:]))


def available_cpus() -> frozenset[int]:
    return frozenset(os.sched_getaffinity(0))


def apply_rt(pid: int, cpus: frozenset[int], priority: int) -> list[str]:
    """Pin ``pid`` (0 = this process) to ``cpus`` and ask for SCHED_FIFO ``priority``.

    Returns the warnings (one line each) for what the OS refused.
    """
    warnings = []
    who = "this process" if pid == 0 else f"pid {pid}"
    try:
        os.sched_setaffinity(pid, cpus)
    except OSError as exc:
        warnings.append(f"--rt: cannot pin {who} to CPUs {sorted(cpus)}: {exc.strerror}")
    try:
        os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        why = getattr(exc, "strerror", None) or str(exc)
        warnings.append(
            f"--rt: SCHED_FIFO refused for {who} ({why}); running at normal priority "
            "(needs CAP_SYS_NICE or an rtprio limit)"
        )
    return warnings


def reset_scheduler(pid: int = 0) -> None:
    """Back to SCHED_OTHER (best effort): the runner's work after the timed loop is not RT."""
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(pid, os.SCHED_OTHER, os.sched_param(0))


class RtSession:
    """``--rt`` for one run: pin the plant (this thread), then the controller process; undo
    the plant's part at the end. ``warnings`` collects what the OS refused (one line each)."""

    def __init__(self) -> None:
        self._affinity = available_cpus()
        self.plan = plan_cpus(self._affinity)
        self._warnings: list[str] = list(self.plan.warnings)

    @property
    def warnings(self) -> list[str]:
        return list(dict.fromkeys(self._warnings))

    def pin_plant(self) -> None:
        self._warnings += apply_rt(0, self.plan.plant_cpus, PLANT_PRIORITY)

    def pin_controller(self, pid: int) -> None:
        self._warnings += apply_rt(pid, self.plan.controller_cpus, CONTROLLER_PRIORITY)

    def release(self) -> None:
        reset_scheduler(0)
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, self._affinity)

    def as_dict(self) -> dict[str, object]:
        return {
            "plant_cpus": sorted(self.plan.plant_cpus),
            "controller_cpus": sorted(self.plan.controller_cpus),
            "warnings": self.warnings,
        }
