"""What the strategy reads, returns and remembers (re-exported by :mod:`controller.strategy`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from .frozen import fast_init

STEPS_SATURATED = 1_000_000   # step counters saturate here ("long ago")
#: the strategies ``controller.strategy.decide`` runs (the runner and the CLI list these)
STRATEGIES = ("rb", "ecms", "aecms", "ecms-free")
#: Decision reasons where a drivability rule overrode the strategy's own engine on/off rule:
#: EV cannot carry the demand (every strategy), or EV leaves no headroom for the crank
#: (ecms-free). Counted per run (docs/controller.md, "Drivability").
DRIVABILITY_REASONS = ("ev_infeasible", "ev_headroom")


@fast_init
@dataclass(frozen=True)
class Inputs:
    """One step's measured state and demand, as decoded from the plant frames."""

    step: int
    out_torque_req_nm: float    # transmission output shaft torque demand (before final drive)
    out_speed_radps: float      # transmission output shaft speed
    veh_speed_mps: float
    soc: float                  # 0..1
    batt_voltage_v: float
    batt_current_a: float       # positive = discharge
    engine_on: bool
    mode: int                   # 1 or 2, engaged
    eng_speed_rpm: float

    def finite(self) -> bool:
        f = math.isfinite  # each step: a chain, not a generator, costs a third
        return (f(self.out_torque_req_nm) and f(self.out_speed_radps) and f(self.veh_speed_mps)
                and f(self.soc) and f(self.batt_voltage_v) and f(self.batt_current_a)
                and f(self.eng_speed_rpm))


@fast_init
@dataclass(frozen=True)
class Decision:
    """The command for the coming step.

    ``fallback`` is True when the strategy could not find a feasible point (ECMS) or the
    inputs were unusable; ``reason`` is a short tag of the rule that decided the engine state
    (for logs and tests, not for control).
    """

    engine_on: bool
    mode: int
    engine_speed_rpm: float
    engine_torque_nm: float
    fallback: bool = False
    reason: str = ""


@fast_init
@dataclass(frozen=True)
class Memory:
    """Controller state carried from one step to the next (owned by the caller).

    ``engine_steps`` / ``mode_steps`` count the decisions since the engine state / the mode
    last changed (saturating); ``soc_latch`` is the paper's "SOC went above 0.6, keep the
    engine off until SOC < 0.55" latch; ``soc_error_integral`` (SOC s) is the A-ECMS PI
    integrator of ``soc_ref - SOC`` (0 for the other strategies).
    """

    engine_on: bool = False
    mode: int = 1
    engine_speed_rpm: float = 0.0
    engine_torque_nm: float = 0.0
    engine_steps: int = STEPS_SATURATED
    mode_steps: int = STEPS_SATURATED
    soc_latch: bool = False
    soc_error_integral: float = 0.0

    @classmethod
    def initial(cls) -> Memory:
        """Power-up state: engine off, mode 1, timers expired, latch clear."""
        return cls()
