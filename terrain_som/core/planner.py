"""Optimal 8-connected grid path planning with the move cost of eq. (4) of the paper.

Moving between neighbour cells v1, v2 costs (c(v1) + c(v2)) / 2 * ||v1 - v2|| times the
cell ``resolution`` [m]; Dijkstra via scikit-image's ``graph.MCP_Geometric``.  Cells:
finite >= 0 a cost, NaN unknown (the ``unknown`` parameter), +-inf or negative
impassable.  Grids are (row, col) = (y, x), map frame (the cells of
:class:`~terrain_som.core.grid.GridGeometry`).  :class:`ReplanPolicy` is the node's
replanning rule.  Specification: docs/design/planner.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Shape (rows, cols) = (ny, nx) of the evaluation grid of section 4.1 (380 x 30 cells).
PAPER_GRID_SHAPE: tuple[int, int] = (30, 380)
#: Start cell of section 4.1, (row, col); the paper writes it (x, y) = (0, 10).
PAPER_START: tuple[int, int] = (10, 0)
#: Goal cell of section 4.1, (row, col); the paper writes it (x, y) = (379, 15).
PAPER_GOAL: tuple[int, int] = (15, 379)

#: Status values of :class:`PlanResult`.
STATUSES: tuple[str, ...] = (
    'ok',
    'start_outside',
    'goal_outside',
    'start_blocked',
    'goal_blocked',
    'unreachable',
)

_SQRT2 = math.sqrt(2.0)


@dataclass(frozen=True)
class PlanResult:
    """Outcome of :func:`plan`.

    ``cells`` is a (P, 2) int array of (row, col) from start to goal (empty (0, 2) unless
    ``status == 'ok'``); ``cost`` is the eq. (4) path cost [cost unit * resolution unit]
    (inf unless 'ok'); ``message`` is a human-readable explanation for a warning.
    """

    cells: np.ndarray
    cost: float
    status: str
    message: str

    @property
    def ok(self) -> bool:
        """True when a path was found."""
        return self.status == 'ok'


def _check_unknown(unknown: str | float) -> float:
    """Return the cost substituted for NaN cells (inf for 'impassable')."""
    if isinstance(unknown, str):
        if unknown != 'impassable':
            raise ValueError(f"unknown must be 'impassable' or a cost >= 0, got {unknown!r}")
        return math.inf
    value = float(unknown)
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f'unknown cost must be finite and >= 0, got {unknown!r}')
    return value


def _check_resolution(resolution: float) -> float:
    res = float(resolution)
    if not (math.isfinite(res) and res > 0.0):
        raise ValueError(f'resolution must be finite and > 0, got {resolution!r}')
    return res


def _check_grid(cost: np.ndarray) -> np.ndarray:
    grid = np.asarray(cost, dtype=np.float64)
    if grid.ndim != 2 or grid.shape[0] == 0 or grid.shape[1] == 0:
        raise ValueError(f'cost must be a non-empty 2-D (ny, nx) array, got shape {grid.shape}')
    return grid


def effective_cost(cost: np.ndarray, unknown: str | float = 'impassable') -> np.ndarray:
    """Per-cell cost the planner uses: NaN -> ``unknown``, impassable cells -> inf.

    Returns a new float64 (ny, nx) array whose entries are finite >= 0 or +inf.
    """
    grid = _check_grid(cost)
    fill = _check_unknown(unknown)
    out = np.where(np.isnan(grid), fill, grid)
    out[~(out >= 0.0)] = math.inf  # negative (including -inf) -> impassable
    return out


def _cell(point: tuple[int, int], name: str) -> tuple[int, int]:
    try:
        r, c = point
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be a (row, col) pair, got {point!r}') from None
    out = []
    for v in (r, c):
        if isinstance(v, (bool, np.bool_)) or not float(v).is_integer():
            raise ValueError(f'{name} must hold integer cell indices, got {point!r}')
        out.append(int(v))
    return out[0], out[1]


def _failure(status: str, message: str) -> PlanResult:
    return PlanResult(np.empty((0, 2), dtype=np.int64), math.inf, status, message)


def plan(
    cost: np.ndarray,
    start: tuple[int, int],
    goal: tuple[int, int],
    resolution: float = 1.0,
    unknown: str | float = 'impassable',
) -> PlanResult:
    """Find the minimum eq. (4) cost 8-connected path from ``start`` to ``goal``.

    ``cost`` is (ny, nx) per-cell cost (see the module docstring for NaN / inf / negative
    values), ``start`` and ``goal`` are (row, col) cells, ``resolution`` is the cell size
    (m, or 1 for costs in W * cells), ``unknown`` is 'impassable' or the cost assumed for
    NaN cells.  Failures (start/goal outside the grid or impassable, goal unreachable)
    are reported through ``PlanResult.status``; only malformed arguments raise ValueError.
    """
    res = _check_resolution(resolution)
    grid = effective_cost(cost, unknown)
    s = _cell(start, 'start')
    g = _cell(goal, 'goal')
    ny, nx = grid.shape
    for point, name in ((s, 'start'), (g, 'goal')):
        if not (0 <= point[0] < ny and 0 <= point[1] < nx):
            return _failure(
                f'{name}_outside', f'{name} cell {point} is outside the {ny} x {nx} grid'
            )
    for point, name in ((s, 'start'), (g, 'goal')):
        if not math.isfinite(grid[point]):
            raw = float(np.asarray(cost, dtype=np.float64)[point])
            why = 'unknown' if math.isnan(raw) else f'impassable (cost {raw})'
            return _failure(f'{name}_blocked', f'{name} cell {point} is {why}')
    if s == g:
        return PlanResult(np.array([s], dtype=np.int64), 0.0, 'ok', 'start equals goal')

    from skimage.graph import MCP_Geometric  # heavy import, only when planning

    mcp = MCP_Geometric(grid, fully_connected=True)
    cumulative, _ = mcp.find_costs([s], [g])
    total = float(cumulative[g])
    if not math.isfinite(total):
        return _failure(
            'unreachable',
            f'goal cell {g} cannot be reached from start cell {s}: '
            'it is walled off by impassable cells',
        )
    cells = np.asarray(mcp.traceback(g), dtype=np.int64).reshape(-1, 2)
    return PlanResult(
        cells, total * res, 'ok', f'path of {len(cells)} cells, cost {total * res:.6g}'
    )


class ReplanPolicy:
    """When a robot that moved should be replanned for (the planner node's rule).

    A new costmap or goal always replans (the caller does); a move into another cell
    replans at once after a failed plan (the robot may have left an unknown cell), else
    at most once per ``period`` seconds [s] of the caller's clock, so that a robot
    crossing cells at 50 Hz odometry does not replan 50 times a second.
    """

    def __init__(self, period: float = 1.0) -> None:
        if not (math.isfinite(period) and period >= 0):
            raise ValueError(f'period must be a non-negative number of seconds, got {period}')
        self.period = float(period)
        self.cell: tuple[int, int] | None = None  # start cell of the last plan
        self.at = -math.inf  # time [s] of the last plan
        self.ok = False  # whether the last plan found a path

    def due(self, cell: tuple[int, int] | None, now: float) -> bool:
        """Whether the robot, now in ``cell`` at time ``now`` [s], should be replanned for."""
        if cell == self.cell:
            return False
        return not self.ok or now - self.at >= self.period

    def planned(self, cell: tuple[int, int] | None, now: float, ok: bool) -> None:
        """Note a plan from ``cell`` at ``now`` [s] and whether it found a path."""
        self.cell, self.at, self.ok = cell, float(now), bool(ok)


def path_cost(
    cost: np.ndarray,
    cells: np.ndarray,
    resolution: float = 1.0,
    unknown: str | float = 'impassable',
) -> float:
    """Sum of the eq. (4) move costs along ``cells`` ((P, 2) (row, col), P >= 1).

    Used to evaluate a path found on predicted costs with the reference costs.  Cells use
    the same conventions as :func:`plan` (impassable -> inf in the sum, NaN -> ``unknown``).
    Raises ValueError if a cell is outside the grid or two consecutive cells are not
    8-neighbours (a repeated cell is not a neighbour).
    """
    res = _check_resolution(resolution)
    grid = effective_cost(cost, unknown)
    path = np.asarray(cells)
    if path.ndim != 2 or path.shape[1] != 2 or path.shape[0] == 0:
        raise ValueError(f'cells must be a non-empty (P, 2) array, got shape {path.shape}')
    if not np.all(np.equal(np.mod(path, 1), 0)):
        raise ValueError('cells must hold integer (row, col) indices')
    path = path.astype(np.int64)
    ny, nx = grid.shape
    inside = (path[:, 0] >= 0) & (path[:, 0] < ny) & (path[:, 1] >= 0) & (path[:, 1] < nx)
    if not np.all(inside):
        bad = path[np.argmin(inside)]
        raise ValueError(f'cell {tuple(bad)} is outside the {ny} x {nx} grid')
    step = np.abs(np.diff(path, axis=0))
    neighbour = step.max(axis=1, initial=0) == 1
    if not np.all(neighbour):
        i = int(np.argmin(neighbour))
        raise ValueError(
            f'cells {tuple(path[i])} and {tuple(path[i + 1])} '
            f'(indices {i}, {i + 1}) are not 8-neighbours'
        )
    c = grid[path[:, 0], path[:, 1]]
    length = np.where(step.sum(axis=1) == 2, _SQRT2, 1.0)
    return float(np.sum((c[:-1] + c[1:]) * 0.5 * length) * res)


@dataclass(frozen=True)
class ReferenceEvaluation:
    """Section 4.1 / Table 4 evaluation of a path planned on predicted costs.

    ``predicted_cost`` is C_pred (the plan's cost on the predicted grid), ``cost`` is C
    (the same path priced with the reference costs), ``reference_cost`` the optimum on the
    reference grid, ``delta_percent`` = 100 * (C - reference_cost) / reference_cost.
    """

    path: PlanResult
    reference_path: PlanResult
    predicted_cost: float
    cost: float
    reference_cost: float
    delta_percent: float


def evaluate_on_reference(
    predicted: np.ndarray,
    reference: np.ndarray,
    start: tuple[int, int] = PAPER_START,
    goal: tuple[int, int] = PAPER_GOAL,
    resolution: float = 1.0,
    unknown: str | float = 'impassable',
) -> ReferenceEvaluation:
    """Plan on ``predicted`` costs and price the path with ``reference`` costs (Table 4).

    Defaults are the paper's 380 x 30 scenario: start (row, col) = (10, 0), goal
    (15, 379); with c1 grids [W] and resolution 1 the costs are in W * cells.  Raises
    ValueError if the grids differ in shape or either plan fails.
    """
    pred = _check_grid(predicted)
    ref = _check_grid(reference)
    if pred.shape != ref.shape:
        raise ValueError(f'predicted {pred.shape} and reference {ref.shape} grids differ')
    found = plan(pred, start, goal, resolution, unknown)
    best = plan(ref, start, goal, resolution, unknown)
    for result, name in ((found, 'predicted'), (best, 'reference')):
        if not result.ok:
            raise ValueError(f'planning on the {name} grid failed: {result.message}')
    c = path_cost(ref, found.cells, resolution, unknown)
    delta = 100.0 * (c - best.cost) / best.cost if best.cost > 0 else math.nan
    return ReferenceEvaluation(found, best, found.cost, c, best.cost, delta)
