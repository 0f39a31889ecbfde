"""C core vs Python strategy on every step of FTP-75 and HWFET, fed the same plant frames.

The Python controller drives the offline plant loop and the C core decides in its shadow on
the same decoded inputs and memory at every step: RB, ECMS and A-ECMS must give identical decisions
(set-points, mode, fallback, reason) and identical next memory, on the whole cycle; ecms-free
on the first stretch of every packaged cycle (US06 and UDDS included). Then the C core drives the
loop itself and its MPG must be within 0.1 % of Python's. The comparison runs against
whatever controller/ Python code is in the tree, so a change on either side shows here.
"""

from __future__ import annotations

from collections import Counter

import pytest
from firmware_loop import LoopResult, run_loop

from controller import ccore
from controller.calibration import Calibration
from controller.strategy import Decision, Inputs, Memory, decide

pytestmark = pytest.mark.slow

FREE_STRETCH_S = 300.0
#: (cycle, strategy, duration in s or None for the whole cycle)
CASES = ([(c, s, None) for c in ("ftp75", "hwfet") for s in ("rb", "ecms", "aecms")]
         + [(c, "ecms-free", FREE_STRETCH_S) for c in ("ftp75", "hwfet", "udds", "us06")])
DURATION = {(c, s): d for c, s, d in CASES}


@pytest.fixture(scope="module")
def cal() -> Calibration:
    return Calibration.load_default()


@pytest.fixture(scope="module")
def reasons() -> dict[tuple[str, str], Counter[str]]:
    return {}


@pytest.fixture(scope="module")
def shadow_runs(c_core: ccore.CCore, cal: Calibration,
                reasons: dict[tuple[str, str], Counter[str]]
                ) -> dict[tuple[str, str], LoopResult]:
    runs = {}
    for c, s, dur in CASES:
        seen = reasons.setdefault((c, s), Counter())

        def counted(i: Inputs, m: Memory, k: Calibration, st: str,
                    seen: Counter[str] = seen) -> tuple[Decision, Memory]:
            d, nm = decide(i, m, k, st)
            seen[d.reason.split("+")[0]] += 1
            return d, nm

        runs[(c, s)] = run_loop(cal, s, c, counted, shadow=c_core.decide, duration_s=dur)
    return runs


def describe(r: LoopResult, limit: int = 15) -> str:
    lines = [f"{r.cycle} {r.strategy}: {len(r.differences)} differences on {r.differing_steps} "
             f"of {r.compared} steps"]
    lines += [f"  step {d.step} {d.what}: python {d.driver!r} c {d.shadow!r}"
              + (f" (|diff| {d.size:.3g})" if d.size is not None else "")
              for d in r.differences[:limit]]
    return "\n".join(lines)


@pytest.mark.parametrize(("cycle", "strategy", "duration"), CASES)
def test_c_core_decides_as_python_on_every_step(
        shadow_runs: dict[tuple[str, str], LoopResult],
        reasons: dict[tuple[str, str], Counter[str]], cycle: str, strategy: str,
        duration: float | None) -> None:
    r = shadow_runs[(cycle, strategy)]
    assert r.compared == r.steps > (5000 if duration is None else 0.9 * duration / 0.1)
    assert not r.differences, describe(r)
    if strategy == "ecms-free":  # the stretch started and stopped the engine on cost
        assert {"cost_start", "cost_stop", "cost_on", "cost_ev"} <= set(reasons[(cycle,
                                                                                 strategy)])


# equal decisions on every step are shown above; driving the loop once per strategy shows
# the C core's wiring as the driver (HWFET: the shorter cycle)
@pytest.mark.parametrize(("cycle", "strategy"),
                         [("hwfet", s) for s in ("rb", "ecms", "aecms", "ecms-free")])
def test_c_core_in_the_loop_gives_python_mpg(
        shadow_runs: dict[tuple[str, str], LoopResult], c_core: ccore.CCore, cal: Calibration,
        cycle: str, strategy: str) -> None:
    py = shadow_runs[(cycle, strategy)].figures
    c = run_loop(cal, strategy, cycle, c_core.decide, duration_s=DURATION[(cycle, strategy)]
                 ).figures
    assert py["mpg"] > 10.0
    assert abs(c["mpg"] - py["mpg"]) <= 1e-3 * py["mpg"], (
        f"{cycle} {strategy}: C {c['mpg']:.4f} mpg vs Python {py['mpg']:.4f} mpg "
        f"(SOC {c['soc_start']:.3f} -> C {c['soc_end']:.4f} / Python {py['soc_end']:.4f})")
