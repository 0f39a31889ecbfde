"""The plant-side script the controller is judged against: clean steps and four faults.

Each fault episode lasts longer than the hold the contract allows (``HOLD_STEPS``), so a
conformant controller must go from holding to its safe strategy inside it, and is
followed by clean steps in which it must recover. The schedule is fixed (no randomness):
two runs against the same controller see the same frames.
"""

from __future__ import annotations

from dataclasses import dataclass

from controller.node import HOLD_STEPS

CLEAN = "clean"
STALE = "stale"  #: one state message repeats its last frame (old data, same E2E counter)
CORRUPTED = "corrupted"  #: one state message arrives with a payload bit flipped (CRC fails)
MISSING = "missing"  #: one state message is not sent at all
SILENT = "silent"  #: the plant sends nothing (all four messages), in wall time too
CORRUPTED_DEMAND = "corrupted_demand"  #: the step's PLANT_DEMAND has a bad CRC

#: A fault episode runs this many steps: beyond the hold, with two safe steps to see.
EPISODE_STEPS = HOLD_STEPS + 3
#: Clean steps after an episode; the first two may still be degraded (RECOVERY_STEPS).
RECOVER_STEPS = 8
#: Steps after an episode in which the controller may still be degraded or silent: under
#: E2E Profile 2 the first frame after a gap longer than MaxDeltaCounter is dropped.
RECOVERY_STEPS = 2
WARMUP_STEPS = 40
TAIL_STEPS = 9


@dataclass(frozen=True)
class Episode:
    kind: str
    start: int
    steps: int
    message: str | None = None  #: the state message affected (None: all / the demand)

    @property
    def end(self) -> int:
        """First step after the episode."""
        return self.start + self.steps


def default_schedule() -> tuple[Episode, ...]:
    """Warm-up, then stale / corrupted / missing / silent episodes, a bad demand, a tail."""
    plan = [
        (STALE, EPISODE_STEPS, "PLANT_BATTERY"),
        (CORRUPTED, EPISODE_STEPS, "PLANT_POWERTRAIN"),
        (MISSING, EPISODE_STEPS, "PLANT_MG"),
        # 10 steps = 1 s of wall time: past any controller's own timeout (3 cycle times)
        (SILENT, 10, None),
        (CORRUPTED_DEMAND, 1, "PLANT_DEMAND"),
    ]
    out: list[Episode] = []
    k = WARMUP_STEPS
    for kind, n, msg in plan:
        out.append(Episode(kind, k, n, msg))
        k += n + RECOVER_STEPS
    return tuple(out)


def total_steps(schedule: tuple[Episode, ...]) -> int:
    return (schedule[-1].end if schedule else WARMUP_STEPS) + TAIL_STEPS


def episode_at(schedule: tuple[Episode, ...], step: int) -> Episode | None:
    for ep in schedule:
        if ep.start <= step < ep.end:
            return ep
    return None
