"""Piecewise-linear lookups with edge clamping: a scalar fast path and a numpy path.

Both classes clamp: a query below the first breakpoint returns the value at the
first breakpoint, one above the last returns the value at the last (no
extrapolation, ever). ``at()`` is the scalar path used by the plant's step loop
(pure Python, no array allocation); ``__call__`` accepts arrays of any shape (and
broadcasts the two arguments of a 2-D table) for vectorised users such as a
dynamic-programming sweep or the calibration build.
"""

from __future__ import annotations

from bisect import bisect_right

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def _axis(values: ArrayLike, name: str) -> FloatArray:
    arr = np.array(values, dtype=float)
    if arr.ndim != 1 or arr.size < 2:
        raise ValueError(f"{name}: needs at least 2 breakpoints, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(np.diff(arr) <= 0):
        raise ValueError(f"{name}: breakpoints must be finite and strictly increasing")
    arr.setflags(write=False)
    return arr


class Table1D:
    """y(x) by linear interpolation between breakpoints, clamped at both ends."""

    __slots__ = ("x", "y", "_x", "_y", "_n", "_x0", "_xn", "_y0", "_yn")

    def __init__(self, x: ArrayLike, y: ArrayLike, name: str = "table") -> None:
        self.x = _axis(x, f"{name} axis")
        yy = np.array(y, dtype=float)
        if yy.shape != self.x.shape or not np.all(np.isfinite(yy)):
            raise ValueError(f"{name}: values must be finite and match the axis length")
        yy.setflags(write=False)
        self.y = yy
        self._x = [float(v) for v in self.x]
        self._y = [float(v) for v in self.y]
        self._n = len(self._x)
        # the edges as plain attributes: the step loop calls at() ~6 times a step
        self._x0, self._xn = self._x[0], self._x[-1]
        self._y0, self._yn = self._y[0], self._y[-1]

    def at(self, x: float) -> float:
        """Scalar lookup (clamped)."""
        if x <= self._x0:
            return self._y0
        if x >= self._xn:
            return self._yn
        xs = self._x
        i = bisect_right(xs, x) - 1
        x0 = xs[i]
        t = (x - x0) / (xs[i + 1] - x0)
        ys = self._y
        y0 = ys[i]
        return y0 + (ys[i + 1] - y0) * t

    def __call__(self, x: ArrayLike) -> FloatArray:
        """Vectorised lookup (clamped); returns an array shaped like ``x``."""
        return np.asarray(np.interp(np.asarray(x, dtype=float), self.x, self.y), dtype=float)


class Grid2D:
    """z(x, y) by bilinear interpolation on a rectangular grid, clamped on every edge.

    ``z`` has shape ``(len(x), len(y))``: rows follow the first axis.
    """

    __slots__ = ("x", "y", "z", "_x", "_y", "_z", "_dx", "_dy", "_x0", "_xn", "_y0", "_yn",
                 "_ix", "_jy")

    def __init__(self, x: ArrayLike, y: ArrayLike, z: ArrayLike, name: str = "grid") -> None:
        self.x = _axis(x, f"{name} first axis")
        self.y = _axis(y, f"{name} second axis")
        zz = np.array(z, dtype=float)
        if zz.shape != (self.x.size, self.y.size) or not np.all(np.isfinite(zz)):
            raise ValueError(
                f"{name}: grid must be finite with shape {(self.x.size, self.y.size)}, "
                f"got {zz.shape}"
            )
        zz.setflags(write=False)
        self.z = zz
        self._x = xs = [float(v) for v in self.x]
        self._y = ys = [float(v) for v in self.y]
        self._z = [[float(v) for v in row] for row in self.z]
        # per-cell widths and the edges, precomputed for at(): each is the very float the
        # subtraction gives, so the result is the same to the bit
        self._dx = [xs[i + 1] - xs[i] for i in range(len(xs) - 1)]
        self._dy = [ys[j + 1] - ys[j] for j in range(len(ys) - 1)]
        self._x0, self._xn, self._ix = xs[0], xs[-1], len(xs) - 2
        self._y0, self._yn, self._jy = ys[0], ys[-1], len(ys) - 2

    def at(self, x: float, y: float) -> float:
        """Scalar bilinear lookup (clamped)."""
        if x <= self._x0:
            i, tx = 0, 0.0
        elif x >= self._xn:
            i, tx = self._ix, 1.0
        else:
            xs = self._x
            i = bisect_right(xs, x) - 1
            tx = (x - xs[i]) / self._dx[i]
        if y <= self._y0:
            j, ty = 0, 0.0
        elif y >= self._yn:
            j, ty = self._jy, 1.0
        else:
            ys = self._y
            j = bisect_right(ys, y) - 1
            ty = (y - ys[j]) / self._dy[j]
        z = self._z
        r0 = z[i]
        r1 = z[i + 1]
        a = r0[j] + (r1[j] - r0[j]) * tx
        b = r0[j + 1] + (r1[j + 1] - r0[j + 1]) * tx
        return a + (b - a) * ty

    def __call__(self, x: ArrayLike, y: ArrayLike) -> FloatArray:
        """Vectorised bilinear lookup (clamped); ``x`` and ``y`` broadcast together."""
        xa, ya = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        xs, ys, z = self.x, self.y, self.z
        xc = np.clip(xa, xs[0], xs[-1])
        yc = np.clip(ya, ys[0], ys[-1])
        i = np.clip(np.searchsorted(xs, xc, side="right") - 1, 0, xs.size - 2)
        j = np.clip(np.searchsorted(ys, yc, side="right") - 1, 0, ys.size - 2)
        tx = (xc - xs[i]) / (xs[i + 1] - xs[i])
        ty = (yc - ys[j]) / (ys[j + 1] - ys[j])
        a = z[i, j] + (z[i + 1, j] - z[i, j]) * tx
        b = z[i, j + 1] + (z[i + 1, j + 1] - z[i, j + 1]) * tx
        return np.asarray(a + (b - a) * ty, dtype=float)
