"""Fixed-point tables: integer lookup semantics, vectorised == scalar bit for bit, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.errors import TableError
from controller.tables import (
    DTYPE_RANGE,
    Axis,
    Table1D,
    Table2D,
    choose_scale,
    lerp_int,
    lerp_int_array,
)

AX = Axis("speed", "rpm", 1.0, 1000, 8, 5)          # 1000, 1256, 1512, 1768, 2024 rpm
AY = Axis("torque", "Nm", 1.0 / 16.0, -512, 7, 9)   # -32 .. +32 Nm every 8 Nm


def test_axis_breakpoints_and_units() -> None:
    assert list(AX.breakpoints_raw()) == [1000, 1256, 1512, 1768, 2024]
    assert AY.breakpoints()[0] == -32.0 and AY.breakpoints()[-1] == 32.0
    assert AY.to_raw(1.0) == 16 and AY.to_raw(-1.0) == -16
    assert AY.to_raw(0.03125) == 1          # ties round up (floor(x + 0.5))
    assert AY.to_raw(-0.03125) == 0


def test_locate_is_subtraction_and_shift_clamped() -> None:
    assert AX.locate(1000) == (0, 0)
    assert AX.locate(1255) == (0, 255)
    assert AX.locate(1256) == (1, 0)
    assert AX.locate(999) == (0, 0)              # below the first breakpoint: clamp
    assert AX.locate(2024) == (3, 256)           # last breakpoint = full weight on the last point
    assert AX.locate(10**9) == (3, 256)


def test_lerp_rounds_to_nearest_for_both_signs() -> None:
    for bias in (0, 32768):
        assert lerp_int(0, 10, 128, 8, bias) == 5
        assert lerp_int(0, 1, 128, 8, bias) == 1            # 0.5 -> 1 (ties up)
        assert lerp_int(10, 0, 0, 8, bias) == 10
        assert lerp_int(10, 0, 256, 8, bias) == 0
    assert lerp_int(-10, 10, 128, 8, 32768) == 0
    assert lerp_int(0, -1, 128, 8, 32768) == 0              # -0.5 -> 0 (ties up)
    assert lerp_int(-32768, 32767, 1 << 15, 15, 32768) == 32767   # extremes stay in range
    assert lerp_int(-32768, 32767, 0, 15, 32768) == -32768
    assert lerp_int(65535, 65535, 12345, 15, 0) == 65535


def test_1d_lookup_clamps_and_interpolates() -> None:
    t = Table1D("t", "Nm", "int16", 0.5, 0.0, AX, (0, 100, 200, 50, -40))
    assert t.lookup_int(1000) == 0
    assert t.lookup_int(1128) == 50
    assert t.lookup_int(500) == 0                   # clamped low
    assert t.lookup_int(5000) == -40                # clamped high
    assert t.lookup(1128.0) == 25.0                 # raw 50 * 0.5
    assert t.lookup(2024.0) == -20.0


def test_2d_lookup_is_bilinear_on_the_integers() -> None:
    raw = np.arange(45, dtype=np.int64).reshape(5, 9) * 100 - 2000
    t = Table2D("z", "W", "int16", 8.0, 0.0, AX, AY, tuple(tuple(int(v) for v in r) for r in raw))
    # the bilinear function of a linear grid is exact
    assert t.lookup_int(1128, -448) == int(raw[0, 0] + 0.5 * (raw[1, 0] - raw[0, 0])
                                           + 0.5 * (raw[0, 1] - raw[0, 0]))
    assert t.lookup_int(-10**6, 10**6) == raw[0, -1]
    assert t.lookup(1256.0, 0.0) == raw[1, 4] * 8.0


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(-32768, 32767), min_size=2, max_size=12),
       st.integers(0, 15), st.integers(-(2**20), 2**20),
       st.lists(st.integers(-(2**31), 2**31 - 1), min_size=1, max_size=50))
def test_vectorised_1d_equals_scalar_bit_exactly(vals: list[int], shift: int, x0: int,
                                                 xs: list[int]) -> None:
    ax = Axis("x", "u", 1.0, x0, shift, len(vals))
    t = Table1D("t", "u", "int16", 1.0, 0.0, ax, tuple(vals))
    edge = [x0 - 1, x0, ax.x_last_raw, ax.x_last_raw + 1, x0 + (1 << shift) // 2]
    xr = np.array(xs + edge, dtype=np.int64)
    assert list(t.lookup_int_array(xr)) == [t.lookup_int(int(x)) for x in xr]
    xf = np.concatenate([xr.astype(np.float64) * ax.scale, [1e12, -1e12, 0.37, -0.5]])
    np.testing.assert_array_equal(t.lookup_finite(xf), t.lookup_array(xf))


@settings(max_examples=100, deadline=None)
@given(st.integers(2, 6), st.integers(2, 6), st.integers(0, 15), st.integers(0, 15),
       st.sampled_from(["int16", "uint16"]), st.integers(0, 2**32 - 1))
def test_vectorised_2d_equals_scalar_bit_exactly(nx: int, ny: int, sx: int, sy: int, dtype: str,
                                                 seed: int) -> None:
    rng = np.random.default_rng(seed)
    lo, hi = (-32768, 32767) if dtype == "int16" else (0, 65535)
    raw = rng.integers(lo, hi + 1, size=(nx, ny))
    ax = Axis("x", "u", 1.0, int(rng.integers(-1000, 1000)), sx, nx)
    ay = Axis("y", "u", 0.25, int(rng.integers(-1000, 1000)), sy, ny)
    t = Table2D("t", "u", dtype, 1.0, 0.0, ax, ay, tuple(tuple(int(v) for v in r) for r in raw))
    xr = rng.integers(ax.x0 - 5, ax.x_last_raw + 6, size=300)
    yr = rng.integers(ay.x0 - 5, ay.x_last_raw + 6, size=300)
    vec = t.lookup_int_array(xr, yr)
    ref = [t.lookup_int(int(a), int(b)) for a, b in zip(xr, yr, strict=True)]
    assert list(vec) == ref
    assert all(lo <= v <= hi for v in ref)
    # the outer-product form (ECMS candidates) is the same lookup on every pair
    xs = xr[:17].astype(np.float64) * ax.scale
    ys = yr[:13].astype(np.float64) * ay.scale
    outer = t.lookup_outer(xs, ys)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    np.testing.assert_array_equal(outer, t.lookup_array(gx, gy))


def test_float_wrappers_agree_scalar_and_vector() -> None:
    rng = np.random.default_rng(1)
    raw = rng.integers(-30000, 30000, size=(5, 9))
    t = Table2D("t", "W", "int16", 3.0, 7.0, AX, AY, tuple(tuple(int(v) for v in r) for r in raw))
    xs = rng.uniform(800, 2200, 500)
    ys = rng.uniform(-40, 40, 500)
    assert list(t.lookup_array(xs, ys)) == [t.lookup(float(a), float(b)) for a, b in zip(xs, ys,
                                                                                       strict=True)]


def test_lerp_array_matches_scalar_on_extremes() -> None:
    a = np.array([-32768, 32767, 0, -1], dtype=np.int64)
    b = np.array([32767, -32768, -1, 0], dtype=np.int64)
    for f in (0, 1, 16383, 16384, 32767, 32768):
        ff = np.full(4, f, dtype=np.int64)
        assert list(lerp_int_array(a, b, ff, 15, 32768)) == [
            lerp_int(int(x), int(y), f, 15, 32768) for x, y in zip(a, b, strict=True)]


def test_from_float_quantizes_with_power_of_two_scale_and_offset() -> None:
    vals = [300.1, 305.2, 310.3, 315.4, 320.5]
    t = Table1D.from_float("voc", "V", AX, vals, "uint16", offset=256.0)
    assert math.log2(t.scale).is_integer()
    assert np.max(np.abs(t.values() - vals)) <= t.scale / 2 + 1e-12
    assert t.offset == 256.0


def test_choose_scale() -> None:
    assert choose_scale([0.0, 1.0], "uint16") == 2.0 ** -15     # 65535 * 2^-15 >= 1
    assert choose_scale([-100.0, 50.0], "int16") == 2.0 ** -8
    assert choose_scale([0.0, 0.0], "int16") == 1.0
    with pytest.raises(TableError):
        choose_scale([-1.0], "uint16")


@pytest.mark.parametrize("kwargs, match", [
    (dict(n=1), "n must be"),
    (dict(shift=16), "shift must be"),
    (dict(scale=0.0), "scale must be"),
    (dict(x0=1.5), "x0 must be an int"),
])
def test_axis_rejects_bad_parameters(kwargs: dict, match: str) -> None:
    base = dict(quantity="q", unit="u", scale=1.0, x0=0, shift=4, n=3)
    base.update(kwargs)
    with pytest.raises(TableError, match=match):
        Axis(**base)  # type: ignore[arg-type]


def test_table_rejects_out_of_range_and_bad_shape() -> None:
    with pytest.raises(TableError, match="outside uint16"):
        Table1D("t", "u", "uint16", 1.0, 0.0, AX, (0, 1, 2, 3, -1))
    with pytest.raises(TableError, match="5 breakpoints"):
        Table1D("t", "u", "int16", 1.0, 0.0, AX, (0, 1, 2))
    with pytest.raises(TableError, match="dtype"):
        Table1D("t", "u", "int32", 1.0, 0.0, AX, (0, 1, 2, 3, 4))
    with pytest.raises(TableError, match="raw shape"):
        Table2D("t", "u", "int16", 1.0, 0.0, AX, AY, ((0, 1),))


def _chain_1d(t: Table1D, x: float) -> float:
    return t.lookup_int(t.x.to_raw(x)) * t.scale + t.offset


def _chain_2d(t: Table2D, x: float, y: float) -> float:
    return t.lookup_int(t.x.to_raw(x), t.y.to_raw(y)) * t.scale + t.offset


def _probe_values(rng: np.random.Generator, ax: Axis) -> list[float]:
    """Random points over and past the axis, breakpoints, exact half-count ties, extremes."""
    lo, hi = ax.x_min, ax.x_max
    span = hi - lo
    ties = [(ax.x0 + k + 0.5) * ax.scale for k in range(-3, 4)]
    return (list(rng.uniform(lo - 0.2 * span, hi + 0.2 * span, 400)) + list(ax.breakpoints())
            + ties + [-0.0, 0.0, 1e12, -1e12, 3e9 * ax.scale, -3e9 * ax.scale])


@settings(max_examples=60, deadline=None)
@given(st.integers(2, 9), st.integers(0, 15), st.integers(-(2**20), 2**20),
       st.sampled_from([1.0, 0.25, 1.0 / 16.0, 3.0]), st.sampled_from(["int16", "uint16"]),
       st.integers(0, 2**32 - 1))
def test_scalar_lookup_equals_the_reference_chain(n: int, shift: int, x0: int, scale: float,
                                                  dtype: str, seed: int) -> None:
    """Table1D/Table2D.lookup (written out) == lookup_int(to_raw(x)) * scale + offset."""
    rng = np.random.default_rng(seed)
    lo, hi = DTYPE_RANGE[dtype]
    ax = Axis("x", "u", scale, x0, shift, n)
    ay = Axis("y", "u", 0.5, int(rng.integers(-500, 500)), int(rng.integers(0, 16)), 5)
    t1 = Table1D("a", "u", dtype, 0.125, -3.0, ax, tuple(int(v) for v in rng.integers(lo, hi, n)))
    raw = rng.integers(lo, hi + 1, size=(n, 5))
    t2 = Table2D("b", "u", dtype, 2.0, 1.5, ax, ay, tuple(tuple(int(v) for v in r) for r in raw))
    xs, ys = _probe_values(rng, ax), _probe_values(rng, ay)
    got = [t1.lookup(x) for x in xs]
    assert np.array(got).tobytes() == np.array([_chain_1d(t1, x) for x in xs]).tobytes()
    pairs = [(x, ys[k % len(ys)]) for k, x in enumerate(xs)]
    got = [t2.lookup(x, y) for x, y in pairs]
    assert np.array(got).tobytes() == np.array([_chain_2d(t2, x, y) for x, y in pairs]).tobytes()


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_scalar_lookup_rejects_non_finite_input_naming_the_axis(bad: float) -> None:
    t1 = Table1D("t", "Nm", "int16", 0.5, 0.0, AX, (0, 100, 200, 50, -40))
    t2 = Table2D("z", "W", "int16", 8.0, 0.0, AX, AY, tuple((0,) * 9 for _ in range(5)))
    with pytest.raises(TableError, match="'speed': non-finite"):
        t1.lookup(bad)
    with pytest.raises(TableError, match="'speed': non-finite"):
        t2.lookup(bad, 0.0)
    with pytest.raises(TableError, match="'torque': non-finite"):
        t2.lookup(1000.0, bad)


def test_axis_batch_locates_each_axis_as_it_would_alone() -> None:
    from controller.tables import AxisBatch

    rng = np.random.default_rng(5)
    axes = (AX, AY, Axis("w", "rad/s", 0.5, -40, 3, 12))
    batch = AxisBatch(axes)
    for shapes in [((2, 7), (2, 27), (2, 7)), ((3,), (1, 5), (4, 2)), ((2, 7), (2, 27), (2, 7))]:
        values = []
        for ax, shape in zip(axes, shapes, strict=True):
            span = ax.x_max - ax.x_min
            values.append(rng.uniform(ax.x_min - span, ax.x_max + span, shape))
        values[0].flat[0] = (AX.x0 + 0.5) * AX.scale  # a tie
        got = batch.locate(*values)
        for (i, f), ax, v in zip(got, axes, values, strict=True):
            ri, rf = ax.locate_values(v)
            assert i.shape == v.shape and np.array_equal(i, ri) and np.array_equal(f, rf)


def test_stacked_outer_lookup_is_each_block_alone() -> None:
    rng = np.random.default_rng(6)
    raw = rng.integers(-30000, 30000, size=(5, 9))
    t = Table2D("t", "W", "int16", 3.0, 7.0, AX, AY, tuple(tuple(int(v) for v in r) for r in raw))
    xs = rng.uniform(800, 2200, (2, 6))
    ys = rng.uniform(-40, 40, (2, 11))
    stacked = t.lookup_outer(xs, ys)
    assert stacked.shape == (2, 6, 11)
    for b in range(2):
        gx, gy = np.meshgrid(xs[b], ys[b], indexing="ij")
        assert stacked[b].tobytes() == t.lookup_array(gx, gy).tobytes()


def test_rows_against_fixed_column_planes_are_the_outer_lookup() -> None:
    rng = np.random.default_rng(8)
    raw = rng.integers(0, 65535, size=(5, 9))
    t = Table2D("t", "g/s", "uint16", 0.5, -1.0, AX, AY,
                tuple(tuple(int(v) for v in r) for r in raw))
    ys = np.concatenate([rng.uniform(-40, 40, 10), [AY.x_min, AY.x_max]])
    planes = t.column_planes(ys)
    xs = np.concatenate([rng.uniform(800, 2200, 30), [AX.x_min, AX.x_max]])
    i, f = t.x.locate_values(xs)
    assert t.lookup_rows(planes, i, f).tobytes() == t.lookup_outer(xs, ys).tobytes()
