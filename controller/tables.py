"""Fixed-point calibration tables an integer-only ECU can reproduce bit for bit.

Storage
    Every table stores its values as 16-bit integers (``int16`` or ``uint16``) with an
    explicit ``scale`` and ``offset``: ``physical = raw * scale + offset``.

Axes
    An :class:`Axis` works in *counts* of its own unit: ``x_phys = x_raw * axis.scale``
    (``axis.unit`` names the physical unit, e.g. ``rpm`` with scale 1, or ``Nm`` with scale
    1/16, i.e. counts of 1/16 Nm).  Breakpoints are evenly spaced, ``x_raw[i] = x0 + i *
    2**shift``, so locating a value is one subtraction and one shift::

        d = clamp(x_raw - x0, 0, (n - 1) << shift)
        i = min(d >> shift, n - 2)          # segment index
        f = d - (i << shift)                # 0 .. 2**shift, weight of the upper point

    Inputs below the first breakpoint read the first value, inputs above the last one read
    the last value (clamped, never extrapolated).

Interpolation (all integer)
    ``lerp(a, b, f, s) = (((a + B) * (2**s - f) + (b + B) * f + 2**(s-1)) >> s) - B``

    with ``B = 32768`` for ``int16`` and ``B = 0`` for ``uint16``: the bias makes every
    operand non-negative, so the shift is an unsigned shift (well defined in C) and the
    result is ``a + (b - a) * f / 2**s`` rounded to nearest, ties upward.  With ``s <= 15``
    every intermediate fits in an unsigned 32-bit word.  2-D tables interpolate along x
    first (at the two bracketing y breakpoints), then along y; each stage rounds, so a 2-D
    lookup is within 1 count of the exact bilinear value of the stored integers.

The scalar ``lookup_int`` is the reference; ``lookup_int_array`` is the same arithmetic on
numpy ``int64`` arrays (bit-identical, tested) for the ECMS hot path. ``lookup`` /
``lookup_array`` are float wrappers: ``x_raw = floor(x / axis.scale + 0.5)``, then the
integer lookup, then ``raw * scale + offset``. The scalar ``lookup`` is that chain written
out in one function over constants bound at construction (every strategy step makes a
dozen of them; the layers of calls cost more than the arithmetic), the same integers and
the same two float operations; tests compare it with the chain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from .errors import TableError

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

DTYPE_RANGE: dict[str, tuple[int, int]] = {"int16": (-32768, 32767), "uint16": (0, 65535)}
DTYPE_BIAS: dict[str, int] = {"int16": 32768, "uint16": 0}
MAX_SHIFT = 15
_I32_MIN, _I32_MAX = -(2**31), 2**31 - 1


def _is_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def lerp_int(a: int, b: int, f: int, s: int, bias: int) -> int:
    """Integer interpolation between ``a`` (weight ``2**s - f``) and ``b`` (weight ``f``)."""
    w = (a + bias) * ((1 << s) - f) + (b + bias) * f + ((1 << s) >> 1)
    return (w >> s) - bias


def lerp_int_array(a: IntArray, b: IntArray, f: IntArray, s: int, bias: int = 0) -> IntArray:
    """:func:`lerp_int` element-wise on ``int64`` arrays (identical results).

    Written as ``a + (((b - a) * f + 2**(s-1)) >> s)`` with numpy's arithmetic (flooring)
    shift, which equals the biased unsigned form exactly (the bias cancels: ``(a + B) * 2**s``
    is a multiple of ``2**s``); fewer operations for the hot path. ``bias`` is accepted for
    symmetry and not needed.
    """
    return a + np.right_shift((b - a) * f + ((1 << s) >> 1), s)


def choose_scale(values: npt.ArrayLike, dtype: str, offset: float = 0.0) -> float:
    """Smallest power-of-two scale at which ``values - offset`` fit the integer type."""
    lo, hi = DTYPE_RANGE[dtype]
    v = np.asarray(values, dtype=np.float64) - offset
    if not np.all(np.isfinite(v)):
        raise TableError("cannot scale non-finite values")
    if dtype == "uint16" and v.min() < 0:
        raise TableError(f"uint16 table cannot hold negative values (min {v.min():g} after offset)")
    need = max(float(v.max()) / hi if v.max() > 0 else 0.0,
               float(v.min()) / lo if v.min() < 0 else 0.0)
    if need <= 0.0:
        return 1.0
    return float(2.0 ** math.ceil(math.log2(need)))


@dataclass(frozen=True)
class Axis:
    """Evenly spaced breakpoints ``x0 + i * 2**shift`` counts, ``i = 0 .. n-1``.

    ``quantity`` says what the axis is (``"engine speed"``), ``unit`` the physical unit and
    ``scale`` the physical value of one count.
    """

    quantity: str
    unit: str
    scale: float
    x0: int
    shift: int
    n: int

    def __post_init__(self) -> None:
        if not (isinstance(self.n, int) and not isinstance(self.n, bool) and self.n >= 2):
            raise TableError(f"axis {self.quantity!r}: n must be an int >= 2, got {self.n!r}")
        if not (isinstance(self.shift, int) and 0 <= self.shift <= MAX_SHIFT):
            raise TableError(f"axis {self.quantity!r}: shift must be 0..{MAX_SHIFT}, "
                             f"got {self.shift!r}")
        if not isinstance(self.x0, int):
            raise TableError(f"axis {self.quantity!r}: x0 must be an int (counts), got {self.x0!r}")
        if not (_is_number(self.scale) and math.isfinite(self.scale) and self.scale > 0):
            raise TableError(f"axis {self.quantity!r}: scale must be > 0, got {self.scale!r}")
        object.__setattr__(self, "scale", float(self.scale))
        if self.x0 < _I32_MIN or self.x_last_raw > _I32_MAX:
            raise TableError(f"axis {self.quantity!r}: breakpoints leave the int32 range")

    @property
    def spacing_raw(self) -> int:
        return 1 << self.shift

    @property
    def x_last_raw(self) -> int:
        return self.x0 + (self.n - 1) * (1 << self.shift)

    @property
    def x_min(self) -> float:
        return self.x0 * self.scale

    @property
    def x_max(self) -> float:
        return self.x_last_raw * self.scale

    def breakpoints_raw(self) -> IntArray:
        return self.x0 + np.arange(self.n, dtype=np.int64) * (1 << self.shift)

    def breakpoints(self) -> FloatArray:
        return self.breakpoints_raw().astype(np.float64) * self.scale

    def to_raw(self, x: float) -> int:
        """Physical value -> counts, rounded to nearest (ties up), saturated to int32."""
        if not math.isfinite(x):
            raise TableError(f"axis {self.quantity!r}: non-finite input {x!r}")
        r = x / self.scale + 0.5
        if r <= _I32_MIN:
            return _I32_MIN
        if r >= _I32_MAX:
            return _I32_MAX
        return math.floor(r)

    def to_raw_array(self, x: npt.ArrayLike) -> IntArray:
        """:meth:`to_raw` element-wise; NaN maps to 0 counts (callers screen their inputs)."""
        r = np.asarray(x, dtype=np.float64) / self.scale
        r += 0.5
        np.floor(r, out=r)
        np.maximum(r, float(_I32_MIN), out=r)
        np.minimum(r, float(_I32_MAX), out=r)
        r[np.isnan(r)] = 0.0
        return r.astype(np.int64)

    def locate(self, x_raw: int) -> tuple[int, int]:
        """Segment index ``i`` (0..n-2) and upper weight ``f`` (0..2**shift), clamped."""
        d = x_raw - self.x0
        top = (self.n - 1) << self.shift
        d = 0 if d < 0 else (top if d > top else d)
        i = d >> self.shift
        if i > self.n - 2:
            i = self.n - 2
        return i, d - (i << self.shift)

    def locate_array(self, x_raw: IntArray) -> tuple[IntArray, IntArray]:
        d = np.asarray(x_raw, dtype=np.int64) - self.x0
        np.maximum(d, 0, out=d)
        np.minimum(d, (self.n - 1) << self.shift, out=d)
        i = np.right_shift(d, self.shift)
        np.minimum(i, self.n - 2, out=i)
        d -= np.left_shift(i, self.shift)
        return i, d

    def locate_values(self, x: FloatArray) -> tuple[IntArray, IntArray]:
        """``locate_array(to_raw_array(x))`` for *finite* ``x`` in fewer steps (hot path).

        Rounding is the same division and floor; the clamp to the axis is done before the
        integer conversion, which gives the same segment and weight as saturating to int32
        first (both land beyond the axis end). NaN is not screened here.
        """
        top = (self.n - 1) << self.shift
        d = np.floor(x / self.scale + 0.5)
        d -= self.x0
        np.maximum(d, 0.0, out=d)  # np.clip's value, without its wrapper layers
        np.minimum(d, float(top), out=d)
        di = d.astype(np.int64)
        i = np.minimum(np.right_shift(di, self.shift), self.n - 2)
        di -= np.left_shift(i, self.shift)
        return i, di

    def to_dict(self) -> dict[str, Any]:
        return {"quantity": self.quantity, "unit": self.unit, "scale": self.scale,
                "x0": self.x0, "shift": self.shift, "n": self.n}


class AxisBatch:
    """:meth:`Axis.locate_values` of several axes' values in one pass of numpy operations.

    Every operation is element-wise, so running it on the concatenated values with each
    element's own axis constants (scale, x0, top, shift, last segment) gives each element
    the numbers its own axis gives it; a step of the ECMS locates three axes, and each
    numpy call costs far more than its few hundred elements.
    """

    def __init__(self, axes: tuple[Axis, ...]) -> None:
        self.axes = axes
        self._consts: dict[tuple[int, ...], tuple[Any, ...]] = {}

    def _constants(self, sizes: tuple[int, ...]) -> tuple[Any, ...]:
        hit = self._consts.get(sizes)
        if hit is None:
            def per_element(values: list[Any], dtype: type) -> Any:
                return np.repeat(np.array(values, dtype=dtype), sizes)
            ax = self.axes
            hit = (per_element([a.scale for a in ax], np.float64),
                   per_element([float(a.x0) for a in ax], np.float64),
                   per_element([float((a.n - 1) << a.shift) for a in ax], np.float64),
                   per_element([a.shift for a in ax], np.int64),
                   per_element([a.n - 2 for a in ax], np.int64),
                   tuple(zip([0, *np.cumsum(sizes)[:-1].tolist()], np.cumsum(sizes).tolist(),
                             strict=True)))
            if len(self._consts) >= 64:
                self._consts.clear()
            self._consts[sizes] = hit
        return hit

    def locate(self, *values: FloatArray) -> list[tuple[IntArray, IntArray]]:
        """``[axes[k].locate_values(values[k]) for k]`` (finite values, any shapes)."""
        scale, x0, top, shift, last, cuts = self._constants(tuple(v.size for v in values))
        d = np.concatenate([v.ravel() for v in values])
        d /= scale
        d += 0.5
        np.floor(d, out=d)
        d -= x0
        np.maximum(d, 0.0, out=d)
        np.minimum(d, top, out=d)
        di = d.astype(np.int64)
        i = np.right_shift(di, shift)
        np.minimum(i, last, out=i)
        di -= np.left_shift(i, shift)
        return [(i[a:b].reshape(v.shape), di[a:b].reshape(v.shape))
                for (a, b), v in zip(cuts, values, strict=True)]


def _cell_quads(arr: IntArray) -> IntArray:
    """Column ``i * ny + j``: ``(z[i,j], z[i,j+1], z[i+1,j] - z[i,j], z[i+1,j+1] - z[i,j+1])``,
    zero where the cell would leave the grid (no located point reads those); shape
    ``(4, nx * ny)``, so a gather along axis 1 gives four contiguous planes."""
    nx, ny = arr.shape
    a = np.zeros((nx + 1, ny + 1), dtype=np.int64)
    a[:nx, :ny] = arr
    lo, hi = a[:-1], a[1:]
    q = np.stack([lo[:, :-1], lo[:, 1:], hi[:, :-1] - lo[:, :-1], hi[:, 1:] - lo[:, 1:]])
    q[:, nx - 1] = 0
    q[:, :, ny - 1] = 0
    q = np.ascontiguousarray(q.reshape(4, nx * ny))
    q.setflags(write=False)
    return q


_floor = math.floor
_isfinite = math.isfinite


def _axis_constants(ax: Axis) -> tuple[float, int, int, int, int, int, int]:
    """What a scalar lookup needs of an axis: scale, x0, shift, clamp top, last segment,
    ``2**shift`` and the rounding half."""
    one = 1 << ax.shift
    return ax.scale, ax.x0, ax.shift, (ax.n - 1) << ax.shift, ax.n - 2, one, one >> 1


def _check_dtype(name: str, dtype: str) -> None:
    if dtype not in DTYPE_RANGE:
        raise TableError(f"table {name!r}: dtype must be int16 or uint16, got {dtype!r}")


def _check_scale(name: str, scale: float, offset: float) -> None:
    if not (_is_number(scale) and math.isfinite(scale) and scale > 0):
        raise TableError(f"table {name!r}: scale must be a number > 0, got {scale!r}")
    if not (_is_number(offset) and math.isfinite(offset)):
        raise TableError(f"table {name!r}: offset must be a finite number, got {offset!r}")


def _check_range(name: str, dtype: str, values: IntArray) -> None:
    lo, hi = DTYPE_RANGE[dtype]
    if values.size and (values.min() < lo or values.max() > hi):
        raise TableError(f"table {name!r}: raw values {values.min()}..{values.max()} "
                         f"outside {dtype} range {lo}..{hi}")


def quantize(name: str, values: npt.ArrayLike, dtype: str, scale: float, offset: float) -> IntArray:
    """``round((v - offset) / scale)`` checked against the integer type's range."""
    v = np.asarray(values, dtype=np.float64)
    if not np.all(np.isfinite(v)):
        raise TableError(f"table {name!r}: non-finite source values")
    raw = np.floor((v - offset) / scale + 0.5).astype(np.int64)
    _check_range(name, dtype, raw)
    return raw


@dataclass(frozen=True)
class Table1D:
    """``y = f(x)`` on one evenly spaced axis; see the module docstring for the arithmetic."""

    name: str
    unit: str
    dtype: str
    scale: float
    offset: float
    x: Axis
    raw: tuple[int, ...]
    _arr: IntArray = field(init=False, repr=False, compare=False)
    _k: tuple[Any, ...] = field(init=False, repr=False, compare=False)
    _pair: IntArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _check_dtype(self.name, self.dtype)
        _check_scale(self.name, self.scale, self.offset)
        object.__setattr__(self, "scale", float(self.scale))
        object.__setattr__(self, "offset", float(self.offset))
        arr = np.asarray(self.raw, dtype=np.int64)
        if arr.shape != (self.x.n,):
            raise TableError(f"table {self.name!r}: {arr.size} values for an axis of "
                             f"{self.x.n} breakpoints")
        _check_range(self.name, self.dtype, arr)
        arr.setflags(write=False)
        object.__setattr__(self, "raw", tuple(int(v) for v in arr))
        object.__setattr__(self, "_arr", arr)
        object.__setattr__(self, "_k", _axis_constants(self.x) + (
            self.raw, DTYPE_BIAS[self.dtype], self.scale, self.offset))
        # segment i: (z[i], z[i+1] - z[i]), one gather for both (the last column unused)
        pair = np.stack([arr, np.append(np.diff(arr), 0)])
        pair.setflags(write=False)
        object.__setattr__(self, "_pair", pair)

    @classmethod
    def from_float(cls, name: str, unit: str, x: Axis, values: npt.ArrayLike, dtype: str,
                   scale: float | None = None, offset: float = 0.0) -> Table1D:
        """Quantize float values given at the axis' breakpoints."""
        _check_dtype(name, dtype)
        sc = choose_scale(values, dtype, offset) if scale is None else float(scale)
        raw = quantize(name, values, dtype, sc, float(offset))
        return cls(name, unit, dtype, sc, float(offset), x, tuple(int(v) for v in raw))

    @property
    def bias(self) -> int:
        return DTYPE_BIAS[self.dtype]

    @property
    def raw_array(self) -> IntArray:
        return self._arr

    def values(self) -> FloatArray:
        """Physical values at the breakpoints."""
        return self._arr.astype(np.float64) * self.scale + self.offset

    def lookup_int(self, x_raw: int) -> int:
        i, f = self.x.locate(int(x_raw))
        r = self.raw
        return lerp_int(r[i], r[i + 1], f, self.x.shift, self.bias)

    def lookup_int_array(self, x_raw: IntArray) -> IntArray:
        i, f = self.x.locate_array(x_raw)
        return lerp_int_array(self._arr[i], self._arr[i + 1], f, self.x.shift)

    def lookup(self, x: float) -> float:
        """``lookup_int(x.to_raw(x)) * scale + offset``, written out (see the module doc)."""
        ax_scale, x0, shift, top, i_max, one, half, raw, bias, scale, offset = self._k
        if not _isfinite(x):
            raise TableError(f"axis {self.x.quantity!r}: non-finite input {x!r}")
        # to_raw's int32 saturation is left out: the axis lies inside int32, so a
        # saturated count and the unsaturated one clamp to the same end of the axis
        d = _floor(x / ax_scale + 0.5) - x0
        d = 0 if d < 0 else (top if d > top else d)
        i = d >> shift
        if i > i_max:
            i = i_max
        f = d - (i << shift)
        w = (raw[i] + bias) * (one - f) + (raw[i + 1] + bias) * f + half
        return ((w >> shift) - bias) * scale + offset

    def lookup_array(self, x: npt.ArrayLike) -> FloatArray:
        raw = self.lookup_int_array(self.x.to_raw_array(x))
        return raw.astype(np.float64) * self.scale + self.offset

    def lookup_finite(self, x: FloatArray) -> FloatArray:
        """:meth:`lookup_array` for a finite float array (:meth:`Axis.locate_values`)."""
        return self.lookup_located(*self.x.locate_values(x))

    def lookup_located(self, i: IntArray, f: IntArray) -> FloatArray:
        """:meth:`lookup_finite` of values already located (:meth:`Axis.locate_values`):
        :func:`lerp_int_array`'s integers from one gather of the segment's pair."""
        s = self.x.shift
        q = self._pair.take(i, axis=1)
        raw = q[0] + np.right_shift(q[1] * f + ((1 << s) >> 1), s)
        return raw.astype(np.float64) * self.scale + self.offset

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "1d", "unit": self.unit, "dtype": self.dtype, "scale": self.scale,
                "offset": self.offset, "x": self.x.to_dict(), "raw": list(self.raw)}


@dataclass(frozen=True)
class Table2D:
    """``z = f(x, y)``; ``raw[i][j]`` is the value at ``(x[i], y[j])``."""

    name: str
    unit: str
    dtype: str
    scale: float
    offset: float
    x: Axis
    y: Axis
    raw: tuple[tuple[int, ...], ...]
    _arr: IntArray = field(init=False, repr=False, compare=False)
    _flat: IntArray = field(init=False, repr=False, compare=False)
    _k: tuple[Any, ...] = field(init=False, repr=False, compare=False)
    _quad: IntArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _check_dtype(self.name, self.dtype)
        _check_scale(self.name, self.scale, self.offset)
        object.__setattr__(self, "scale", float(self.scale))
        object.__setattr__(self, "offset", float(self.offset))
        try:
            arr = np.asarray(self.raw, dtype=np.int64)
        except ValueError as exc:
            raise TableError(f"table {self.name!r}: ragged rows ({exc})") from None
        if arr.shape != (self.x.n, self.y.n):
            raise TableError(f"table {self.name!r}: raw shape {arr.shape} != axes "
                             f"({self.x.n}, {self.y.n})")
        _check_range(self.name, self.dtype, arr)
        arr.setflags(write=False)
        object.__setattr__(self, "raw", tuple(tuple(int(v) for v in row) for row in arr))
        object.__setattr__(self, "_arr", arr)
        object.__setattr__(self, "_flat", arr.ravel())
        object.__setattr__(self, "_quad", _cell_quads(arr))
        flat = tuple(int(v) for v in arr.ravel())
        object.__setattr__(self, "_k", _axis_constants(self.x) + _axis_constants(self.y) + (
            flat, self.y.n, DTYPE_BIAS[self.dtype], self.scale, self.offset))

    @classmethod
    def from_float(cls, name: str, unit: str, x: Axis, y: Axis, values: npt.ArrayLike, dtype: str,
                   scale: float | None = None, offset: float = 0.0) -> Table2D:
        """Quantize float values given at the breakpoint grid (shape ``(x.n, y.n)``)."""
        _check_dtype(name, dtype)
        sc = choose_scale(values, dtype, offset) if scale is None else float(scale)
        raw = quantize(name, values, dtype, sc, float(offset))
        return cls(name, unit, dtype, sc, float(offset), x, y,
                   tuple(tuple(int(v) for v in row) for row in raw))

    @property
    def bias(self) -> int:
        return DTYPE_BIAS[self.dtype]

    @property
    def raw_array(self) -> IntArray:
        return self._arr

    def values(self) -> FloatArray:
        return self._arr.astype(np.float64) * self.scale + self.offset

    def lookup_int(self, x_raw: int, y_raw: int) -> int:
        i, fx = self.x.locate(int(x_raw))
        j, fy = self.y.locate(int(y_raw))
        r, b, sx = self.raw, self.bias, self.x.shift
        z0 = lerp_int(r[i][j], r[i + 1][j], fx, sx, b)
        z1 = lerp_int(r[i][j + 1], r[i + 1][j + 1], fx, sx, b)
        return lerp_int(z0, z1, fy, self.y.shift, b)

    def lookup_int_array(self, x_raw: IntArray, y_raw: IntArray) -> IntArray:
        i, fx = self.x.locate_array(x_raw)
        j, fy = self.y.locate_array(y_raw)
        flat = self._flat
        ny = self.y.n
        k = i * ny + j
        sx = self.x.shift
        z00, z10 = flat[k], flat[k + ny]
        k += 1
        z01, z11 = flat[k], flat[k + ny]
        z0 = lerp_int_array(z00, z10, fx, sx)
        z1 = lerp_int_array(z01, z11, fx, sx)
        return lerp_int_array(z0, z1, fy, self.y.shift)

    def lookup(self, x: float, y: float) -> float:
        """``lookup_int(x.to_raw(x), y.to_raw(y)) * scale + offset``, written out as
        :meth:`Table1D.lookup`."""
        (sx_scale, x0, sx, xtop, i_max, xone, xhalf,
         sy_scale, y0, sy, ytop, j_max, yone, yhalf, flat, ny, bias, scale, offset) = self._k
        if not _isfinite(x):
            raise TableError(f"axis {self.x.quantity!r}: non-finite input {x!r}")
        if not _isfinite(y):
            raise TableError(f"axis {self.y.quantity!r}: non-finite input {y!r}")
        d = _floor(x / sx_scale + 0.5) - x0
        d = 0 if d < 0 else (xtop if d > xtop else d)
        i = d >> sx
        if i > i_max:
            i = i_max
        fx = d - (i << sx)
        d = _floor(y / sy_scale + 0.5) - y0
        d = 0 if d < 0 else (ytop if d > ytop else d)
        j = d >> sy
        if j > j_max:
            j = j_max
        fy = d - (j << sy)
        k = i * ny + j
        gx = xone - fx
        z0 = (((flat[k] + bias) * gx + (flat[k + ny] + bias) * fx + xhalf) >> sx) - bias
        k += 1
        z1 = (((flat[k] + bias) * gx + (flat[k + ny] + bias) * fx + xhalf) >> sx) - bias
        z = (((z0 + bias) * (yone - fy) + (z1 + bias) * fy + yhalf) >> sy) - bias
        return z * scale + offset

    def lookup_outer(self, x: npt.ArrayLike, y: npt.ArrayLike) -> FloatArray:
        """``lookup_array`` on every pair of 1-D ``x`` (rows) and ``y`` (columns), shape
        ``(len(x), len(y))``, bit for bit the same for finite inputs: rounding and locating
        run once per axis value instead of once per pair (the ECMS candidate set is such a
        product). Stacked: ``x`` of shape ``(B, S)`` and ``y`` of ``(B, T)`` give ``(B, S, T)``,
        block ``b`` the outer product of ``x[b]`` and ``y[b]``."""
        xa, ya = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        if xa.ndim != 2 or ya.ndim != 2:
            xa, ya = np.ravel(xa)[None, :], np.ravel(ya)[None, :]
            return self.lookup_located(*self.x.locate_values(xa), *self.y.locate_values(ya))[0]
        return self.lookup_located(*self.x.locate_values(xa), *self.y.locate_values(ya))

    def lookup_located(self, i: IntArray, fx: IntArray, j: IntArray, fy: IntArray) -> FloatArray:
        """:meth:`lookup_outer` of axis values already located (:meth:`Axis.locate_values`),
        ``(B, S)`` rows and ``(B, T)`` columns: a caller with a fixed axis locates it once."""
        sx, sy = self.x.shift, self.y.shift
        # one gather of the cell's (z00, z01, z10 - z00, z11 - z01), then lerp_int_array's
        # integer steps: along x at both y breakpoints in one operation, then along y
        q = self._quad.take((i * self.y.n)[:, :, None] + j[:, None, :], axis=1)
        z = q[:2] + np.right_shift(q[2:] * fx[:, :, None] + ((1 << sx) >> 1), sx)
        z0 = z[0]
        z = z0 + np.right_shift((z[1] - z0) * fy[:, None, :] + ((1 << sy) >> 1), sy)
        return z.astype(np.float64) * self.scale + self.offset

    def column_planes(self, y: FloatArray) -> tuple[IntArray, IntArray]:
        """The cell planes of every x segment at fixed (finite) ``y`` values, ``(4, n-1, T)``,
        and their y weights ``(T,)``: for :meth:`lookup_rows`, when a caller's y axis never
        changes (the ECMS torque grid)."""
        j, fy = self.y.locate_values(np.ravel(y))
        k = (np.arange(self.x.n - 1) * self.y.n)[:, None] + j[None, :]
        planes = np.ascontiguousarray(self._quad.take(k, axis=1))
        planes.setflags(write=False)
        return planes, fy

    def lookup_rows(self, planes: tuple[IntArray, IntArray], i: IntArray,
                    fx: IntArray) -> FloatArray:
        """:meth:`lookup_located` of ``S`` located x values against :meth:`column_planes`,
        shape ``(S, T)``: the same integer steps."""
        q_all, fy = planes
        sx, sy = self.x.shift, self.y.shift
        q = q_all.take(i, axis=1)
        z = q[:2] + np.right_shift(q[2:] * fx[:, None] + ((1 << sx) >> 1), sx)
        z0 = z[0]
        z = z0 + np.right_shift((z[1] - z0) * fy + ((1 << sy) >> 1), sy)
        return z.astype(np.float64) * self.scale + self.offset

    def lookup_array(self, x: npt.ArrayLike, y: npt.ArrayLike) -> FloatArray:
        xr = self.x.to_raw_array(x)
        yr = self.y.to_raw_array(y)
        xr, yr = np.broadcast_arrays(xr, yr)
        return self.lookup_int_array(xr, yr).astype(np.float64) * self.scale + self.offset

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "2d", "unit": self.unit, "dtype": self.dtype, "scale": self.scale,
                "offset": self.offset, "x": self.x.to_dict(), "y": self.y.to_dict(),
                "raw": [list(row) for row in self.raw]}
