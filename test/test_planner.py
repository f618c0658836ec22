"""Tests of terrain_som.core.planner: an independent pure-Python Dijkstra and hand cases."""

from __future__ import annotations

import heapq
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from terrain_som.core.planner import (
    PAPER_GOAL,
    PAPER_GRID_SHAPE,
    PAPER_START,
    evaluate_on_reference,
    path_cost,
    plan,
)

SQRT2 = math.sqrt(2.0)


# ---------------------------------------------------------------------------------------
# Independent oracle: textbook Dijkstra with heapq on the eq. (4) 8-connected graph.
# Written from the paper, not from the planner: passable = finite and >= 0 after NaN
# substitution; move cost (c(u) + c(v)) / 2 * (1 or sqrt 2) * resolution.
# ---------------------------------------------------------------------------------------
def oracle(cost, start, goal, resolution=1.0, unknown='impassable'):
    ny, nx = cost.shape

    def cell_cost(r, c):
        v = float(cost[r, c])
        if math.isnan(v):
            v = math.inf if unknown == 'impassable' else float(unknown)
        return v if (v >= 0 and v != math.inf) else None

    if cell_cost(*start) is None or cell_cost(*goal) is None:
        return None
    dist = {start: 0.0}
    done = set()
    heap = [(0.0, start)]
    while heap:
        d, u = heapq.heappop(heap)
        if u in done:
            continue
        done.add(u)
        if u == goal:
            return d
        cu = cell_cost(*u)
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                if dr == 0 and dc == 0:
                    continue
                v = (u[0] + dr, u[1] + dc)
                if not (0 <= v[0] < ny and 0 <= v[1] < nx) or v in done:
                    continue
                cv = cell_cost(*v)
                if cv is None:
                    continue
                step = SQRT2 if dr and dc else 1.0
                nd = d + (cu + cv) / 2.0 * step * resolution
                if nd < dist.get(v, math.inf):
                    dist[v] = nd
                    heapq.heappush(heap, (nd, v))
    return None


def assert_valid_path(result, start, goal):
    cells = result.cells
    assert cells.shape[1] == 2 and cells.dtype.kind == 'i'
    assert tuple(cells[0]) == tuple(start)
    assert tuple(cells[-1]) == tuple(goal)
    steps = np.abs(np.diff(cells, axis=0))
    assert np.all(steps.max(axis=1) == 1)


@st.composite
def grids(draw):
    ny = draw(st.integers(1, 9))
    nx = draw(st.integers(1, 9))
    seed = draw(st.integers(0, 2**32 - 1))
    p_block = draw(st.sampled_from([0.0, 0.15, 0.35]))
    rng = np.random.default_rng(seed)
    cost = rng.uniform(0.0, 20.0, (ny, nx))
    # Integer-valued costs create many ties; the optimum cost must still agree.
    if draw(st.booleans()):
        cost = np.round(cost / 5.0)
    kinds = rng.random((ny, nx))
    cost[kinds < p_block / 3] = np.nan
    cost[(kinds >= p_block / 3) & (kinds < 2 * p_block / 3)] = np.inf
    cost[(kinds >= 2 * p_block / 3) & (kinds < p_block)] = -1.0
    start = (int(rng.integers(ny)), int(rng.integers(nx)))
    goal = (int(rng.integers(ny)), int(rng.integers(nx)))
    return cost, start, goal


@settings(max_examples=100, deadline=None)
@given(grids(), st.sampled_from([1.0, 0.05, 2.5]), st.sampled_from(['impassable', 0.0, 3.0, 25.0]))
def test_plan_is_optimal_against_independent_dijkstra(case, resolution, unknown):
    cost, start, goal = case
    expected = oracle(cost, start, goal, resolution, unknown)
    result = plan(cost, start, goal, resolution=resolution, unknown=unknown)
    if expected is None:
        assert not result.ok
        assert result.status in ('start_blocked', 'goal_blocked', 'unreachable')
        assert result.cells.shape == (0, 2)
        assert result.cost == math.inf
        return
    assert result.ok, result.message
    assert result.cost == pytest.approx(expected, rel=1e-9, abs=1e-12)
    assert_valid_path(result, start, goal)
    # The reported cost is the eq. (4) cost of the returned path.
    assert path_cost(cost, result.cells, resolution, unknown) == pytest.approx(
        result.cost, rel=1e-12, abs=1e-12
    )


def test_hand_solved_detour_around_expensive_centre():
    # 1 1 1      start (0, 0), goal (2, 2).  Through the centre: two diagonals,
    # 2 9 1      2 * (1 + 9) / 2 * sqrt2 = 14.14.  Any other path has at least 3 moves
    # 1 1 1      and geometric length >= 2 + sqrt2, and every cost is >= 1, so its cost is
    #            >= 2 + sqrt2.  Length 2 + sqrt2 with all-1 cells is reached only by
    # (0,0) -> (0,1) -> (1,2) -> (2,2) (side, diagonal, side); the mirror route passes the
    # cost-2 cell (1,0): 1.5 + 1.5 sqrt2 + 1 = 4.62.  Optimum: 2 + sqrt2 = 3.4142.
    cost = np.array([[1.0, 1.0, 1.0], [2.0, 9.0, 1.0], [1.0, 1.0, 1.0]])
    result = plan(cost, (0, 0), (2, 2))
    assert result.ok
    assert result.cells.tolist() == [[0, 0], [0, 1], [1, 2], [2, 2]]
    assert result.cost == pytest.approx(2.0 + SQRT2, rel=1e-12)
    # Resolution scales the cost (W * m) and not the path.
    scaled = plan(cost, (0, 0), (2, 2), resolution=0.25)
    assert scaled.cells.tolist() == result.cells.tolist()
    assert scaled.cost == pytest.approx(0.25 * (2.0 + SQRT2), rel=1e-12)


@pytest.mark.parametrize(
    ('unknown', 'expected_cells', 'expected_cost'),
    [
        # NaN impassable: the only way across column 1 is (2, 1):
        # (0,0)-(1,0) 1, (1,0)-(2,1) sqrt2, (2,1)-(1,2) sqrt2, (1,2)-(0,2) 1 -> 2 + 2 sqrt2.
        ('impassable', [[0, 0], [1, 0], [2, 1], [1, 2], [0, 2]], 2.0 + 2.0 * SQRT2),
        # NaN = 2: straight across (1+2)/2 + (2+1)/2 = 3 < 4.83.
        (2.0, [[0, 0], [0, 1], [0, 2]], 3.0),
        # NaN = 5: straight costs 6, through (1, 1) 2 * 3 sqrt2 = 8.49: detour 4.83 wins.
        (5.0, [[0, 0], [1, 0], [2, 1], [1, 2], [0, 2]], 2.0 + 2.0 * SQRT2),
    ],
)
def test_hand_solved_unknown_policy(unknown, expected_cells, expected_cost):
    cost = np.array([[1.0, np.nan, 1.0], [1.0, np.nan, 1.0], [1.0, 1.0, 1.0]])
    result = plan(cost, (0, 0), (0, 2), unknown=unknown)
    assert result.ok
    assert result.cells.tolist() == expected_cells
    assert result.cost == pytest.approx(expected_cost, rel=1e-12)


def test_inf_and_negative_cells_are_impassable():
    cost = np.ones((3, 3))
    cost[:, 1] = [np.inf, -2.0, 1.0]
    result = plan(cost, (0, 0), (0, 2))
    assert result.ok
    assert result.cells.tolist() == [[0, 0], [1, 0], [2, 1], [1, 2], [0, 2]]
    assert not any(tuple(c) in ((0, 1), (1, 1)) for c in result.cells.tolist())


@pytest.mark.parametrize(
    ('start', 'goal', 'status'),
    [
        ((-1, 0), (0, 0), 'start_outside'),
        ((0, 4), (0, 0), 'start_outside'),
        ((0, 0), (3, 0), 'goal_outside'),
        ((0, 0), (0, -1), 'goal_outside'),
        ((0, 1), (0, 0), 'start_blocked'),
        ((0, 0), (1, 1), 'goal_blocked'),
        ((0, 0), (2, 3), 'goal_blocked'),
        ((0, 0), (2, 2), 'unreachable'),
    ],
)
def test_failures_give_empty_path_and_status(start, goal, status):
    #  0   nan  0   0
    #  0   inf  inf inf
    #  inf inf  0  -1      (2, 2) is walled off by impassable cells.
    cost = np.array(
        [[0.0, np.nan, 0.0, 0.0], [0.0, np.inf, np.inf, np.inf], [np.inf, np.inf, 0.0, -1.0]]
    )
    result = plan(cost, start, goal)
    assert result.status == status
    assert not result.ok
    assert result.cells.shape == (0, 2)
    assert result.cost == math.inf
    assert str(start if 'start' in status else goal) in result.message


def test_start_equals_goal():
    result = plan(np.full((2, 2), 4.0), (1, 1), (1, 1))
    assert result.ok and result.cost == 0.0
    assert result.cells.tolist() == [[1, 1]]


@pytest.mark.parametrize(
    'kwargs',
    [
        dict(resolution=0.0),
        dict(resolution=-1.0),
        dict(resolution=np.nan),
        dict(unknown='free'),
        dict(unknown=-1.0),
        dict(unknown=np.inf),
    ],
)
def test_bad_arguments_raise(kwargs):
    with pytest.raises(ValueError):
        plan(np.ones((2, 2)), (0, 0), (1, 1), **kwargs)


def test_bad_grid_and_cells_raise():
    with pytest.raises(ValueError, match='2-D'):
        plan(np.ones(4), (0, 0), (1, 1))
    with pytest.raises(ValueError, match='integer'):
        plan(np.ones((2, 2)), (0.5, 0), (1, 1))
    with pytest.raises(ValueError, match='pair'):
        plan(np.ones((2, 2)), (0, 0, 0), (1, 1))


def test_path_cost_hand_values():
    cost = np.array([[2.0, 4.0], [6.0, 8.0]])
    # (0,0)->(0,1): (2+4)/2 = 3; (0,1)->(1,0) diagonal: (4+6)/2 sqrt2 = 5 sqrt2.
    assert path_cost(cost, [[0, 0], [0, 1], [1, 0]]) == pytest.approx(3 + 5 * SQRT2)
    assert path_cost(cost, [[0, 0], [0, 1], [1, 0]], resolution=0.1) == pytest.approx(
        0.1 * (3 + 5 * SQRT2)
    )
    assert path_cost(cost, [[1, 1]]) == 0.0
    # Impassable and unknown cells along a given path.
    assert path_cost(np.array([[1.0, np.inf]]), [[0, 0], [0, 1]]) == math.inf
    assert path_cost(np.array([[1.0, np.nan]]), [[0, 0], [0, 1]]) == math.inf
    assert path_cost(np.array([[1.0, np.nan]]), [[0, 0], [0, 1]], unknown=3.0) == 2.0


@pytest.mark.parametrize(
    ('cells', 'match'),
    [
        ([[0, 0], [2, 0]], '8-neighbours'),
        ([[0, 0], [0, 0]], '8-neighbours'),
        ([[0, 0], [1, 1], [3, 3]], '8-neighbours'),
        ([[0, 0], [0, -1]], 'outside'),
        (np.empty((0, 2)), 'non-empty'),
        ([0, 1], 'non-empty'),
    ],
)
def test_path_cost_rejects_bad_paths(cells, match):
    with pytest.raises(ValueError, match=match):
        path_cost(np.ones((4, 4)), cells)


def zigzag_reference(rng):
    """Paper-like 380 x 30 c1 grid [W]: flat floor 10.6 with 200 x 20 hard blocks 13.3."""
    ny, nx = PAPER_GRID_SHAPE
    ref = np.full((ny, nx), 10.6)
    ref[0:20, 40:240] = 13.3
    ref[10:30, 160:360] = 13.2
    return ref + rng.uniform(-0.05, 0.05, ref.shape)


def test_evaluate_on_reference_paper_scenario():
    rng = np.random.default_rng(3)
    ref = zigzag_reference(rng)
    exact = evaluate_on_reference(ref, ref)
    assert exact.delta_percent == pytest.approx(0.0, abs=1e-9)
    assert exact.cost == pytest.approx(exact.reference_cost, rel=1e-12)
    assert exact.reference_cost == pytest.approx(oracle(ref, PAPER_START, PAPER_GOAL))
    assert tuple(exact.path.cells[0]) == PAPER_START
    assert tuple(exact.path.cells[-1]) == PAPER_GOAL
    # A prediction that misses the hard block makes the path cross it: the path found on
    # predicted costs is priced with the reference costs and is worse than the optimum.
    pred = ref.copy()
    pred[10:30, 160:360] = 10.0
    worse = evaluate_on_reference(pred, ref)
    assert worse.predicted_cost == pytest.approx(path_cost(pred, worse.path.cells))
    assert worse.cost == pytest.approx(path_cost(ref, worse.path.cells))
    assert worse.cost > worse.reference_cost
    assert worse.delta_percent == pytest.approx(
        100 * (worse.cost - worse.reference_cost) / worse.reference_cost
    )
    assert worse.delta_percent > 0.1


def test_evaluate_on_reference_rejects_mismatch():
    with pytest.raises(ValueError, match='differ'):
        evaluate_on_reference(np.ones((3, 3)), np.ones((3, 4)), (0, 0), (2, 2))
    with pytest.raises(ValueError, match='failed'):
        evaluate_on_reference(np.ones((3, 3)), np.full((3, 3), np.inf), (0, 0), (2, 2))


def test_replan_policy_replans_a_moving_robot_at_most_once_a_period():
    from terrain_som.core.planner import ReplanPolicy

    policy = ReplanPolicy(period=1.0)
    assert policy.due((1, 1), 0.0)  # never planned
    policy.planned((1, 1), 0.0, ok=True)
    assert not policy.due((1, 1), 5.0)  # same cell: nothing new to plan from
    assert not policy.due((1, 2), 0.5)  # a path exists: at most once a second
    assert policy.due((1, 2), 1.0)
    policy.planned((1, 2), 2.0, ok=False)
    assert policy.due((1, 3), 2.1)  # after a failure, at once (it may be passable now)
    assert not policy.due((1, 2), 2.1)
    policy.planned(None, 3.0, ok=False)  # the robot left the map
    assert policy.due((1, 2), 3.0)
    with pytest.raises(ValueError):
        ReplanPolicy(period=-1.0)
