"""Tests of terrain_som.core.grid: one rounding rule for every world -> cell question."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from terrain_som.core.features import FeatureGrid
from terrain_som.core.grid import FootprintSweep, GridGeometry, cells_for_extent

GEOM = GridGeometry(0.05, (-2.0, 1.0), (40, 60))


def test_world_cell_round_trip():
    g = GEOM
    assert g.cell(-2.0, 1.0) == (0, 0)
    assert g.cell(-2.0 + 0.051, 1.0 + 0.149) == (2, 1)
    assert g.cell(-2.001, 1.5) is None
    assert g.cell(-2.0 + 60 * 0.05, 1.5) is None  # the far edge belongs to no cell
    assert g.cell(-1.0, 1.0 + 40 * 0.05 + 1e-9) is None
    cells = np.array([[0, 0], [39, 59], [10, 3]])
    xy = g.centres(cells)
    np.testing.assert_allclose(xy[0], [-2.0 + 0.025, 1.0 + 0.025])
    np.testing.assert_allclose(xy[1], [-2.0 + 59.5 * 0.05, 1.0 + 39.5 * 0.05])
    assert [g.cell(x, y) for x, y in xy] == [tuple(c) for c in cells.tolist()]
    assert g.extent == pytest.approx((-2.0, 1.0, 1.0, 3.0))


@pytest.mark.parametrize(
    'x, y', [(math.nan, 0.0), (math.inf, 2.0), (-2.0, -math.inf), (1e300, 2.0), (-1e308, 2.0)]
)
def test_non_finite_and_absurd_points_are_outside(x, y):
    assert GEOM.cell(x, y) is None
    row, col, inside = GEOM.cell_of(np.array([x]), np.array([y]))
    assert not inside[0] and row[0] == -1 and col[0] == -1


def test_invalid_geometries_are_refused():
    for args in (
        (0.0, (0, 0), (1, 1)),
        (math.nan, (0, 0), (1, 1)),
        (0.1, (math.inf, 0), (1, 1)),
        (0.1, (0, 0), (0, 3)),
    ):
        with pytest.raises(ValueError):
            GridGeometry(*args)
    assert cells_for_extent(40.0, 0.1) == 400 and cells_for_extent(0.25, 0.1) == 3


@settings(max_examples=200, deadline=None)
@given(
    st.integers(-300, 300),
    st.integers(-300, 300),
    st.sampled_from([0.1, 0.05, 0.2, 0.3]),
    st.floats(-50, 50),
    st.floats(-50, 50),
)
def test_points_on_cell_boundaries_agree_everywhere(i, j, res, x0, y0):
    """A point exactly on a boundary lands in the same cell for the numpy and numba paths."""
    geom = GridGeometry(res, (x0, y0), (40, 40))
    x = x0 + i * res  # on a vertical cell boundary (up to the rounding of the product)
    y = y0 + j * res
    row, col, inside = geom.cell_of(np.array([x]), np.array([y]))
    grid = FeatureGrid.from_geometry(geom, min_points=1)
    accepted = grid.integrate(np.array([[x, y, 0.0]]))
    assert accepted == int(inside[0])
    if inside[0]:
        counts = grid.count_image()
        assert counts[row[0], col[0]] == 1
        assert geom.cell(x, y) == (row[0], col[0])
        assert row[0] == math.floor((y - y0) / res) and col[0] == math.floor((x - x0) / res)


def test_from_extent_centred_and_flat_indices():
    g = GridGeometry.from_extent(0.1, (40.0, 20.0))
    assert g.shape == (200, 400) and g.origin == pytest.approx((-20.0, -10.0))
    c = GridGeometry.centred_on(5.0, 3.0, 0.1, (40.0, 40.0))
    assert c.origin == pytest.approx((-15.0, -17.0))
    cells = np.array([[0, 0], [199, 399], [3, 7]])
    np.testing.assert_array_equal(g.unflat(g.flat(cells)), cells)
    with pytest.raises(ValueError, match='must lie in the grid'):
        g.flat([[200, 0]])


def test_cells_in_disc_and_rect():
    g = GridGeometry.from_extent(0.1, (4.0, 4.0))
    allc = g.cells_in_rect(-100, -100, 100, 100)
    assert len(allc) == 40 * 40
    xy = g.centres(allc)
    for x, y, r in [(0.0, 0.0, 0.25), (1.234, -0.77, 0.4), (1.98, 1.98, 0.3)]:
        got = {tuple(c) for c in g.cells_in_disc(x, y, r)}
        want = {tuple(c) for c, p in zip(allc, xy) if (p[0] - x) ** 2 + (p[1] - y) ** 2 <= r * r}
        assert got == want and len(got) > 0
    rect = g.cells_in_rect(0.0, 0.0, 0.3, 0.1)
    assert {tuple(c) for c in rect} == {(20, 20), (20, 21), (20, 22)}
    assert len(g.cells_in_disc(50.0, 0.0, 1.0)) == 0


def test_sweep_covers_the_discs_of_its_poses():
    g = GridGeometry.from_extent(0.1, (4.0, 4.0))
    sweep = FootprintSweep(0.1, g)
    xy = np.array([[0.0, 0.0], [0.05, 0.0], [0.1, 0.0], [0.4, 0.3]])
    cells, seg = sweep.path(xy)
    got = {tuple(c) for c in cells}
    assert len(got) == len(cells)  # each cell once
    for px, py in xy:
        assert {tuple(c) for c in g.cells_in_disc(px, py, 0.1)} <= got
    assert seg.min() == 0 and seg.max() == len(xy) - 2


@settings(max_examples=300, deadline=None)
@given(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.1, 0.05, 0.2, 0.3]),
    st.floats(-50, 50),
    st.floats(-50, 50),
)
def test_scalar_cell_equals_the_vectorised_one(x, y, res, x0, y0):
    """``cell`` (scalar, per odometry message) is ``cell_of`` on one point, NaN/inf/huge too."""
    geom = GridGeometry(res, (x0, y0), (40, 60))
    near = [(x0 + (x % 7.0 if math.isfinite(x) else x), y0 + (y % 5.0 if math.isfinite(y) else y))]
    for px, py in [(x, y), *near]:
        row, col, inside = geom.cell_of(np.array([px]), np.array([py]))
        want = (int(row[0]), int(col[0])) if inside[0] else None
        assert geom.cell(px, py) == want
        assert geom.cell(np.float64(px), np.float64(py)) == want
