"""The C core's decide() equals the Python strategy's on random and edge inputs."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from firmware_build import make, need_toolchain

from controller import ccore
from controller.calibration import Calibration
from controller.strategy import Inputs, Memory, decide


@pytest.fixture(scope="module")
def cal() -> Calibration:
    return Calibration.load_default()


def random_case(rng: np.random.Generator, k: int) -> tuple[Inputs, Memory]:
    v = float(rng.uniform(0.0, 35.0))
    per_v = 3.0 / 0.352
    # edges on purpose: band edges of Table 2 and of the switch, CAN-quantized SOC values
    soc = float(rng.choice([0.4, 0.45, 0.5, 0.55, 0.6, 20000 * 2e-05,
                            round(float(rng.uniform(0.35, 0.65)) / 2e-05) * 2e-05]))
    torque = float(rng.choice([0.0, 30.0, 50.0, 300.0, round(float(rng.uniform(-300, 450)), 1)]))
    on = bool(rng.random() < 0.7)
    n_e = float(rng.choice([0.0, 1000.0, round(float(rng.uniform(800.0, 5000.0)) * 4) / 4]))
    inp = Inputs(step=k, out_torque_req_nm=torque,
                 out_speed_radps=max(v * per_v * float(rng.uniform(0.9, 1.1)), 0.0),
                 veh_speed_mps=v, soc=soc, batt_voltage_v=300.0, batt_current_a=0.0,
                 engine_on=on, mode=int(rng.integers(1, 3)), eng_speed_rpm=n_e)
    mem = Memory(engine_on=bool(rng.random() < 0.6), mode=int(rng.integers(1, 3)),
                 engine_speed_rpm=n_e, engine_torque_nm=float(rng.uniform(0, 200)),
                 engine_steps=int(rng.choice([1, 19, 20, 21, 1_000_000])),
                 mode_steps=int(rng.choice([1, 9, 10, 11, 1_000_000])),
                 soc_latch=bool(rng.random() < 0.2),
                 # A-ECMS integrator: zero, inside and at the anti-windup clamp (+-15 SOC s)
                 soc_error_integral=float(rng.choice([0.0, 15.0, -15.0,
                                                      float(rng.uniform(-16.0, 16.0))])))
    return inp, mem


def _core_for(cal: Calibration, tmp_path_factory: pytest.TempPathFactory,
              name: str) -> ccore.CCore:
    """The C core built for another calibration (once per session and name)."""
    build = tmp_path_factory.getbasetemp() / f"{name}-core"
    lib = build / "libahs2core.so"
    if not lib.is_file():
        build.mkdir(exist_ok=True)
        cal.save(build / f"{name}.toml")
        error = make("lib", f"BUILD={build}", f"CALIBRATION={build / f'{name}.toml'}")
        assert error is None, error
    return ccore.load(lib)


RULE_REASONS = {"zero_demand", "soc_latch", "mode2", "mode1_low_speed"}
#: the reasons a sample must reach, or the comparison missed a branch of the strategy
EXERCISED = {"rb": RULE_REASONS, "ecms": RULE_REASONS, "aecms": RULE_REASONS,
             "ecms-free": {"ev_infeasible", "ev_headroom", "cranking", "cost_on", "cost_stop",
                           "cost_start", "cost_ev"}}


@pytest.mark.parametrize("strategy", ["rb", "ecms", "aecms", "ecms-free"])
def test_c_core_equals_python_on_random_inputs(c_core: ccore.CCore, cal: Calibration,
                                               strategy: str) -> None:
    rng = np.random.default_rng(14)
    diffs = []
    reasons = set()
    fallbacks = 0
    for k in range(1500):
        inp, mem = random_case(rng, k)
        py = decide(inp, mem, cal, strategy)
        c = c_core.decide(inp, mem, cal, strategy)
        reasons.add(py[0].reason)
        fallbacks += py[0].fallback
        if py != c:
            diffs.append((inp, mem, py, c))
    assert not diffs, f"{len(diffs)} of 1500 differ, first: {diffs[0]}"
    # the sample exercised the rules, not one corner
    assert EXERCISED[strategy] <= {r.split("+")[0] for r in reasons}
    if strategy == "ecms-free":  # its fallback costs are compared (a mode against a fallback)
        assert fallbacks > 0


@pytest.mark.parametrize("strategy", ["ecms", "ecms-free"])
@pytest.mark.parametrize("field", ["soc", "out_speed_radps", "eng_speed_rpm"])
def test_non_finite_inputs_give_the_same_safe_decision(c_core: ccore.CCore, cal: Calibration,
                                                       field: str, strategy: str) -> None:
    inp = Inputs(step=1, out_torque_req_nm=100.0, out_speed_radps=50.0, veh_speed_mps=6.0,
                 soc=0.5, batt_voltage_v=300.0, batt_current_a=0.0, engine_on=True, mode=2,
                 eng_speed_rpm=2000.0)
    bad = dataclasses.replace(inp, **{field: math.nan})
    mem = Memory(engine_on=True, mode=2, engine_steps=5, mode_steps=5)
    py, c = decide(bad, mem, cal, strategy), c_core.decide(bad, mem, cal, strategy)
    assert py == c
    assert c[0].fallback and c[0].reason == "bad_inputs" and not c[0].engine_on


def test_other_calibration_is_refused(c_core: ccore.CCore, cal: Calibration) -> None:
    other = dataclasses.replace(cal, ecms=dataclasses.replace(cal.ecms, s_dis=cal.ecms.s_dis + 0.1))
    assert other.hash != cal.hash
    inp, mem = random_case(np.random.default_rng(0), 0)
    with pytest.raises(ccore.CCoreError, match="built for calibration"):
        c_core.decide(inp, mem, other, "rb")


def test_unknown_strategy_is_refused(c_core: ccore.CCore, cal: Calibration) -> None:
    inp, mem = random_case(np.random.default_rng(0), 0)
    with pytest.raises(ccore.CCoreError, match="unknown strategy"):
        c_core.decide(inp, mem, cal, "dp")


@pytest.mark.parametrize("strategy", ["rb", "ecms"])
def test_c_core_reads_table2_on_wheel_torque_like_python(
    cal: Calibration, tmp_path_factory: pytest.TempPathFactory, strategy: str
) -> None:
    """rb.band_reading = wheel is compiled in (the band torque times K_f) and follows Python."""
    need_toolchain()
    wheel = dataclasses.replace(cal, rb=dataclasses.replace(cal.rb, band_reading="wheel"))
    core = _core_for(wheel, tmp_path_factory, "wheel")
    rng = np.random.default_rng(19)
    diffs, moved = [], 0
    for k in range(600):
        inp, mem = random_case(rng, k)
        py = decide(inp, mem, wheel, strategy)
        if py != decide(inp, mem, cal, strategy):
            moved += 1
        c = core.decide(inp, mem, wheel, strategy)
        if py != c:
            diffs.append((inp, mem, py, c))
    assert not diffs, f"{len(diffs)} of 600 differ, first: {diffs[0]}"
    assert moved > 0  # the wheel reading changed decisions: the comparison was not vacuous


def test_c_core_follows_another_ecms_free_calibration(
    cal: Calibration, tmp_path_factory: pytest.TempPathFactory
) -> None:
    """Every [ecms_free] value is compiled in from the calibration, none assumed."""
    need_toolchain()
    free = dataclasses.replace(cal, ecms_free=dataclasses.replace(
        cal.ecms_free, s0=1.2, kp=6.0, ki=0.05, integral_max=4.0, s_min=0.8, s_max=1.7,
        engine_inertia_kgm2=0.35, horizon_s=2.0, start_hysteresis_g=0.5,
        mode_hysteresis_gps=0.005, start_power_share=0.7, start_torque_share=0.8))
    core = _core_for(free, tmp_path_factory, "free")
    rng = np.random.default_rng(23)
    diffs, moved, shifted = [], 0, 0
    for k in range(1000):
        inp, mem = random_case(rng, k)
        py = decide(inp, mem, free, "ecms-free")
        if py != decide(inp, mem, cal, "ecms-free"):
            moved += 1
        shifted += py[0].engine_on and py[0].mode != mem.mode
        c = core.decide(inp, mem, free, "ecms-free")
        if py != c:
            diffs.append((inp, mem, py, c))
    assert not diffs, f"{len(diffs)} of 1000 differ, first: {diffs[0]}"
    assert moved > 0 and shifted > 0  # other gains mattered, and a mode change was compared


def test_ecms_free_costs_are_bit_exact(c_core: ccore.CCore, cal: Calibration,
                                       monkeypatch: pytest.MonkeyPatch) -> None:
    """The factor, J_ev, J_on and the start band, not only the decisions they lead to: an
    operand order differing by one rounding would flip a decision only rarely."""
    import ctypes

    from controller import ecms_free, strategy

    seen: list[ecms_free.FreeChoice] = []

    def spy(*args: object, **kwargs: object) -> ecms_free.FreeChoice:
        fc = ecms_free.free_decision(*args, **kwargs)  # type: ignore[arg-type]
        seen.append(fc)
        return fc

    monkeypatch.setattr(strategy, "free_decision", spy)
    lib = ctypes.CDLL(str(c_core.path))
    lib.ahs2_free_terms.argtypes = [ctypes.POINTER(ccore.CInputs), ctypes.POINTER(ccore.CMemory),
                                    ctypes.POINTER(ctypes.c_double)]
    terms = (ctypes.c_double * 4)()
    rng = np.random.default_rng(31)
    diffs, finite_on, finite_ev = [], 0, 0
    for k in range(800):
        inp, mem = random_case(rng, k)
        decide(inp, mem, cal, "ecms-free")
        fc = seen[-1]
        c_in = ccore.CInputs(out_torque_req_nm=inp.out_torque_req_nm,
                             out_speed_radps=inp.out_speed_radps, veh_speed_mps=inp.veh_speed_mps,
                             soc=inp.soc, batt_voltage_v=inp.batt_voltage_v,
                             batt_current_a=inp.batt_current_a, eng_speed_rpm=inp.eng_speed_rpm,
                             mode=inp.mode, engine_on=int(inp.engine_on))
        assert lib.ahs2_free_terms(ctypes.byref(c_in), ctypes.byref(ccore.to_c_memory(mem)),
                                   terms) == 0
        py = (fc.factor, fc.j_ev_gps, fc.j_on_gps,
              ecms_free.start_cost_g(cal, fc.factor) / cal.ecms_free.horizon_s)
        if py != tuple(terms):
            diffs.append((k, py, tuple(terms)))
        finite_on += math.isfinite(fc.j_on_gps)
        finite_ev += math.isfinite(fc.j_ev_gps)
    assert not diffs, f"{len(diffs)} of 800 differ, first: {diffs[0]}"
    assert finite_on > 100 and finite_ev > 100  # real costs compared, not infinities
