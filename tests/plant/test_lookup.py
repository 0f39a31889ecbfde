"""Lookups clamp at and beyond their edges; the scalar and vectorised paths agree."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plant.lookup import Grid2D, Table1D

X = [0.0, 1.0, 3.0]
Y = [10.0, 20.0]
Z = [[1.0, 2.0], [3.0, 5.0], [7.0, 11.0]]


def test_table_clamps_at_and_beyond_edges() -> None:
    t = Table1D(X, [5.0, 6.0, 9.0])
    assert t.at(-1e9) == 5.0 and t.at(0.0) == 5.0
    assert t.at(3.0) == 9.0 and t.at(1e9) == 9.0
    assert t.at(2.0) == pytest.approx(7.5)
    np.testing.assert_allclose(t(np.array([-5.0, 0.0, 2.0, 3.0, 50.0])), [5, 5, 7.5, 9, 9])


def test_grid_clamps_on_every_edge_and_corner() -> None:
    g = Grid2D(X, Y, Z)
    assert g.at(-1.0, 0.0) == 1.0  # below both axes: corner value
    assert g.at(99.0, 99.0) == 11.0
    assert g.at(3.0, 15.0) == pytest.approx(9.0)  # on the last x edge
    assert g.at(5.0, 15.0) == pytest.approx(9.0)  # beyond it: same as on it
    assert g.at(0.5, 25.0) == pytest.approx(3.5)  # beyond the y edge: clamped to y = 20
    assert g.at(1.0, 10.0) == 3.0  # at a node: the node value


@settings(max_examples=200, deadline=None)
@given(st.floats(-2, 5), st.floats(0, 30))
def test_grid_scalar_and_vector_paths_agree(x: float, y: float) -> None:
    g = Grid2D(X, Y, Z)
    assert g.at(x, y) == pytest.approx(float(g(np.array([x]), np.array([y]))[0]), abs=1e-12)


def test_grid_vector_broadcasts() -> None:
    g = Grid2D(X, Y, Z)
    out = g(np.array([[0.0], [3.0]]), np.array([10.0, 20.0]))
    np.testing.assert_allclose(out, [[1.0, 2.0], [7.0, 11.0]])


def test_bad_axes_rejected() -> None:
    with pytest.raises(ValueError, match="strictly increasing"):
        Table1D([0.0, 0.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="shape"):
        Grid2D(X, Y, [[1.0]])
