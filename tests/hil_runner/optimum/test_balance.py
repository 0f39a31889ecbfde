from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import pytest

from hil_runner.calibrate import build_calibration
from hil_runner.loop.session import RunSpec
from hil_runner.optimum.balance import (
    NEC_TOLERANCE,
    BalancePoint,
    balance_core,
    balance_workers,
    find_balance,
    mpg_at_zero_nec,
)
from hil_runner.results.metrics import mpg_from
from plant.config import PlantConfig

FUEL_J = 0.8 * 42.6e6


def pt(nec_share: float, fuel_kg: float) -> BalancePoint:
    return BalancePoint(
        soc_start=0.5,
        soc_end=0.5,
        fuel_kg=fuel_kg,
        distance_km=17.77,
        nec_j=nec_share * FUEL_J,
        nec_share=nec_share,
        mpg=mpg_from(fuel_kg, 17770.0),
    )


def test_bracketing_runs_are_interpolated_to_zero_nec() -> None:
    mpg, extrapolated = mpg_at_zero_nec((pt(0.03, 0.90), pt(-0.01, 0.70)))
    assert not extrapolated
    assert mpg == pytest.approx(mpg_from(0.75, 17770.0))


def test_a_run_within_one_percent_needs_no_correction() -> None:
    mpg, extrapolated = mpg_at_zero_nec((pt(0.04, 0.9), pt(0.008, 0.8)))
    assert (mpg, extrapolated) == (mpg_from(0.8, 17770.0), False)


def test_extrapolation_is_flagged_and_degenerate_lines_give_none() -> None:
    mpg, extrapolated = mpg_at_zero_nec((pt(0.04, 0.9), pt(0.02, 0.8)))
    assert extrapolated and mpg == pytest.approx(mpg_from(0.7, 17770.0))
    assert mpg_at_zero_nec((pt(0.03, 0.9), pt(0.0305, 0.9))) == (None, True)


@pytest.mark.parametrize("strategy", ["rb", "ecms"])
def test_soc_iteration_finds_a_charge_balanced_start(strategy: str, tmp_path: Path) -> None:
    cfg = PlantConfig.default()
    cal = build_calibration(cfg)
    cal.save(tmp_path / "cal.toml")
    b = find_balance(RunSpec("ftp75", strategy, duration_s=300.0), cfg, cal, tmp_path / "cal.toml")
    assert b.converged, b
    assert abs(b.points[-1].nec_share) <= NEC_TOLERANCE
    assert b.points[0].soc_start == cfg.soc_init
    assert b.soc_start == b.points[-1].soc_start
    assert b.mpg_at_zero_nec is not None


def test_no_extrapolation_from_far_away_runs() -> None:
    assert mpg_at_zero_nec((pt(0.40, 0.9), pt(0.30, 0.8))) == (None, True)


def test_a_cycling_iteration_is_bisected_to_a_balanced_start(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """A strategy whose end SOC mirrors its start about 0.583 never settles by iteration
    (0.570 -> 0.596 -> 0.570 ...); bisection between the bracketing starts finds 0.583."""
    from hil_runner.optimum import balance

    def fake_run(spec: RunSpec, *_: object, **__: object) -> SimpleNamespace:
        s0 = float(spec.soc_init)
        s1 = 0.583 - (s0 - 0.583)
        nec_share = (s1 - s0) * 0.5  # NEC follows the SOC change
        summary = {"soc_start": s0, "soc_end": s1, "fuel_kg": 0.8 - nec_share,
                   "distance_km": 17.77, "nec_j": nec_share * FUEL_J, "nec_share": nec_share,
                   "mpg": mpg_from(0.8 - nec_share, 17770.0)}
        return SimpleNamespace(complete=True, summary=summary)

    monkeypatch.setattr(balance, "run_cycle", fake_run)
    cfg = PlantConfig.default().with_soc_init(0.570)
    b = find_balance(RunSpec("hwfet", "rb"), cfg, None, tmp_path / "cal.toml")  # type: ignore[arg-type]
    starts = [round(p.soc_start, 4) for p in b.points]
    assert starts[:2] == [0.57, 0.596]  # the plain iteration would cycle: not run again
    assert b.converged and abs(b.soc_start - 0.583) < 1e-3
    assert abs(b.points[-1].nec_share) <= NEC_TOLERANCE


def test_a_bisection_that_cannot_move_its_bracket_stops_instead_of_repeating_a_run(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """NEC not monotone in the start SOC (RB on HWFET: +1.26 % from 0.583, -1.85 % from
    0.589, -1.53 % from 0.596): the midpoint's run lands outside the bracket, the bracket
    stays, and the next midpoint is the same start SOC; the runs are deterministic, so a
    repeat only costs time."""
    from hil_runner.optimum import balance

    starts: list[float] = []

    def fake_run(spec: RunSpec, *_: object, **__: object) -> SimpleNamespace:
        s0 = float(spec.soc_init)
        starts.append(s0)
        nec_share = (0.013 if s0 < 0.575 else 0.012 if s0 < 0.585
                     else -0.018 if s0 < 0.593 else -0.015)
        s1 = 0.596 if nec_share > 0 else 0.570
        summary = {"soc_start": s0, "soc_end": s1, "fuel_kg": 0.8 + nec_share,
                   "distance_km": 16.5, "nec_j": nec_share * FUEL_J, "nec_share": nec_share,
                   "mpg": mpg_from(0.8 + nec_share, 16500.0)}
        return SimpleNamespace(complete=True, summary=summary)

    monkeypatch.setattr(balance, "run_cycle", fake_run)
    cfg = PlantConfig.default().with_soc_init(0.570)
    b = find_balance(RunSpec("hwfet", "rb"), cfg, None, tmp_path / "cal.toml")  # type: ignore[arg-type]
    assert [round(s, 4) for s in starts] == [0.57, 0.596, 0.583, 0.5895]
    assert len(b.run_wall_s) == len(b.points) == 4
    assert not b.converged and b.soc_start == starts[2]  # the closest to NEC = 0


@pytest.mark.parametrize("strategy", ["rb", "ecms"])
def test_a_balance_on_the_c_core_equals_the_python_cores(strategy: str, tmp_path: Path) -> None:
    """The bench's Python controller is balanced on the C core when it is there: it must
    find the same start SOC float, the same runs and the same MPG at NEC = 0."""
    cfg = PlantConfig.default()
    cal = build_calibration(cfg)
    cal.save(tmp_path / "cal.toml")
    core, note = balance_core("python", cal.hash, [strategy])
    if core != "c":
        pytest.skip(f"the C core is not available here: {note}")
    spec = RunSpec("ftp75", strategy, duration_s=150.0)
    py = find_balance(spec, cfg, cal, tmp_path / "cal.toml")
    c = find_balance(replace(spec, core="c"), cfg, cal, tmp_path / "cal.toml")
    assert (py.core, c.core) == ("python", "c")
    assert len(py.points) >= 2  # an iteration, not one run that happened to be balanced
    assert c.soc_start == py.soc_start and c.mpg_at_zero_nec == py.mpg_at_zero_nec
    assert c.points == py.points and c.converged == py.converged


def test_the_balance_falls_back_to_the_python_core_with_the_reason(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from controller import ccore

    cal_hash = build_calibration(PlantConfig.default()).hash
    assert balance_core("c", cal_hash, ["rb"]) == ("c", None)  # the job's own choice stands
    core, note = balance_core("python", cal_hash, ["rb", "other"])
    assert core == "python" and note is not None and "other" in note
    # no compiler (nothing cached under an empty cache folder, no gcc or make on PATH)
    monkeypatch.delenv(ccore.LIB_ENV, raising=False)
    monkeypatch.setenv(ccore.CACHE_ENV, str(tmp_path / "cache"))
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    core, note = balance_core("python", cal_hash, ["rb", "ecms"])
    assert core == "python" and note is not None and "not found" in note and "\n" not in note
    # a library built for another calibration
    monkeypatch.setattr(ccore, "load", lambda: SimpleNamespace(
        calibration_crc32=cal_hash ^ 1, path=tmp_path / "lib.so"))
    core, note = balance_core("python", cal_hash, ["rb"])
    assert core == "python" and note is not None and f"{cal_hash:08x}" in note


def test_one_worker_per_balance_up_to_twice_the_cpus() -> None:
    assert balance_workers(4, cpus=2) == 4  # the paper job on this bench's 2 CPUs
    assert balance_workers(6, cpus=2) == 4
    assert balance_workers(4, cpus=16) == 4
    assert balance_workers(1, cpus=1) == 1
    assert balance_workers(0, cpus=2) == 1
