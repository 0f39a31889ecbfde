"""How well a run kept its schedule: step period and lateness statistics.

Like ros2_control's periodicity statistics or openpilot's Ratekeeper: from the wall
time at which each step started, the actual step period (p50 / p99 / max) and the
lateness of each start against its absolute slot ``t0 + k * period``. A step is
*lagging* when it starts a whole period or more behind its slot (Ratekeeper's
"lagging"). In lock-step there is no schedule, so only the period (= wall time per
step) is reported there.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def schedule_figures(
    starts_s: np.ndarray, period_s: float, *, realtime: bool
) -> dict[str, Any]:
    """Schedule statistics from step start times (s, any clock, one per step run)."""
    t = np.asarray(starts_s, dtype=float)
    t = t[~np.isnan(t)]
    out: dict[str, Any] = {
        "what": "period = wall time between step starts; lateness = start - (t0 + k x period)",
        "period_target_ms": period_s * 1000.0,
        "period_p50_ms": None,
        "period_p99_ms": None,
        "period_max_ms": None,
        "lateness_p50_ms": None,
        "lateness_p99_ms": None,
        "lateness_max_ms": None,
        "lagging_steps": None,
    }
    if t.size >= 2:
        d = np.diff(t) * 1000.0
        out.update(
            period_p50_ms=float(np.percentile(d, 50)),
            period_p99_ms=float(np.percentile(d, 99)),
            period_max_ms=float(d.max()),
        )
    if realtime and t.size:
        late = (t - (t[0] + np.arange(t.size) * period_s)) * 1000.0
        late = np.maximum(late, 0.0)  # early is impossible: a step never starts before its slot
        out.update(
            lateness_p50_ms=float(np.percentile(late, 50)),
            lateness_p99_ms=float(np.percentile(late, 99)),
            lateness_max_ms=float(late.max()),
            lagging_steps=int((late >= period_s * 1000.0).sum()),
        )
    return out
