"""Traversal-cost grid predicted from terrain features with the learned SOM, and its scaling.

Every cell with a descriptor d_sa gets the SOM's k-nearest-prototype prediction of
(c1 [W], c2 [m/s], c3 [rad^2]) (M_SOM_k of Faigl and Prágr); the planning cost is the
weighted sum w . c; novel cells (far from every prototype) follow ``novelty_policy``.
:class:`PredictionSettings` holds the settings, :class:`CostScale` maps costs to
nav_msgs/OccupancyGrid values (walkable 0..occupancy_max, 100 impassable, -1 unknown).
Grids are (row, col) = (y, x), map frame.  Specification: docs/design/costmap.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

from terrain_som.core.descriptor import DIM, N_COSTS, as_feature_image

#: Allowed values of ``novelty_policy``.
NOVELTY_POLICIES: tuple[str, ...] = ('unknown', 'max', 'lethal')
#: OccupancyGrid value of an impassable cell (Nav2: LETHAL_OBSTACLE 254) and of an unknown one.
OCCUPANCY_LETHAL, OCCUPANCY_UNKNOWN = 100, -1
#: Default top of the walkable OccupancyGrid values: Nav2's StaticLayer (trinary_costmap
#: false, lethal_cost_threshold 100) reads 99 as floor(254 * 99 / 100) = 251 and its
#: KeepoutFilter as round(2.54 * 99) = 251, both below INSCRIBED_INFLATED_OBSTACLE 253.
#: On Nav2 1.5.x (Rolling), whose ``inscribed_obstacle_cost_value`` defaults to 99, use 98.
OCCUPANCY_MAX = 99


@dataclass(frozen=True)
class CostScale:
    """Linear map between a walkable cost [W by default] and OccupancyGrid values.

    Walkable costs cost_min .. cost_max map to 0 .. ``occupancy_max`` (1..99, default 99);
    +inf (impassable) maps to 100, NaN (unknown) to -1.  Defaults 9 W .. 15 W bracket
    the c1 column of Table 1 (10.6 W .. 13.3 W).
    """

    cost_min: float = 9.0
    cost_max: float = 15.0
    occupancy_max: int = OCCUPANCY_MAX

    def __post_init__(self) -> None:
        """Validate that the range is finite and non-empty and the scale top is 1..99."""
        lo, hi = float(self.cost_min), float(self.cost_max)
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f'cost_min and cost_max must be finite, got {lo}, {hi}')
        if not lo < hi:
            raise ValueError(f'cost_min must be < cost_max, got {lo} >= {hi}')
        top = self.occupancy_max
        if isinstance(top, bool) or int(top) != top or not 1 <= int(top) < OCCUPANCY_LETHAL:
            raise ValueError(
                f'occupancy_max must be an integer in 1..{OCCUPANCY_LETHAL - 1} '
                f'({OCCUPANCY_LETHAL} is reserved for impassable cells), got {top!r}'
            )
        object.__setattr__(self, 'occupancy_max', int(top))

    def to_occupancy(self, cost: np.ndarray) -> np.ndarray:
        """OccupancyGrid values (int8, same shape) of planning costs ``cost``.

        Finite costs give 0..occupancy_max (clipped: a cost above cost_max is still
        walkable and gets occupancy_max, never 100); +inf (impassable) gives 100; NaN
        gives -1; -inf gives 0 (clipped like any cost below cost_min).
        """
        c = np.asarray(cost, dtype=np.float64)
        top = float(self.occupancy_max)
        scaled = (c - self.cost_min) * (top / (self.cost_max - self.cost_min))
        with np.errstate(invalid='ignore'):
            values = np.clip(np.rint(scaled), 0.0, top)
        values[np.isposinf(c)] = OCCUPANCY_LETHAL
        values[np.isnan(c)] = OCCUPANCY_UNKNOWN
        return values.astype(np.int8)

    def from_occupancy(self, values: np.ndarray, unknown: float = np.nan) -> np.ndarray:
        """Cost (float64) of OccupancyGrid ``values``, the reading of :meth:`to_occupancy`.

        0..99: cost_min + v / occupancy_max * (cost_max - cost_min) (values above
        occupancy_max, from another publisher, extrapolate); 100: +inf (impassable);
        -1: ``unknown``.  Any value outside -1..100 raises ValueError.
        """
        v = np.asarray(values)
        if v.dtype.kind not in 'iu':
            if not np.all(np.isfinite(v)) or not np.all(np.equal(np.mod(v, 1), 0)):
                raise ValueError('occupancy values must be integers in -1..100')
        v = v.astype(np.int64)
        bad = (v < OCCUPANCY_UNKNOWN) | (v > OCCUPANCY_LETHAL)
        if np.any(bad):
            raise ValueError(f'occupancy values must be in -1..100, got {v[bad].flat[0]}')
        cost = self.cost_min + v * ((self.cost_max - self.cost_min) / self.occupancy_max)
        cost = np.where(v == OCCUPANCY_LETHAL, np.inf, cost)
        return np.where(v == OCCUPANCY_UNKNOWN, float(unknown), cost)


@dataclass(frozen=True)
class CostGrid:
    """Prediction for a (ny, nx) grid.

    ``costs`` (ny, nx, 3): predicted (c1 [W], c2 [m/s], c3 [rad^2]), NaN without features;
    ``cost`` (ny, nx): planning cost (weighted sum, NaN unknown, cost_max for novel cells
    under policy 'max', +inf impassable: novel cells under 'lethal' and costs at or above
    ``lethal_cost``); ``novelty`` (ny, nx): d_sa distance to the nearest prototype (NaN
    without features); ``novel`` (ny, nx) bool: novelty > threshold; ``scale``: the scale
    used for 'max' and by :meth:`occupancy`.
    """

    costs: np.ndarray
    cost: np.ndarray
    novelty: np.ndarray
    novel: np.ndarray
    scale: CostScale

    def occupancy(self, scale: CostScale | None = None) -> np.ndarray:
        """(ny, nx) int8 OccupancyGrid values of the planning cost (default: own scale)."""
        return (scale or self.scale).to_occupancy(self.cost)


Predictor = Callable[..., tuple[np.ndarray, np.ndarray]]


def _default_predictor() -> Predictor:
    from terrain_som.core.som import knn_predict  # imported late: som is a sibling core module

    return knn_predict


@dataclass(frozen=True)
class PredictionSettings:
    """The costmap's prediction settings, validated once (ValueError on a bad value).

    ``k`` nearest prototypes (inverse-distance weighted); ``weights`` (w1, w2, w3) of the
    planning cost; ``novelty_threshold`` (None = off, else finite >= 0, d_sa units) and
    ``novelty_policy`` ('unknown' | 'max' | 'lethal') for never-experienced terrain;
    ``scale`` the OccupancyGrid scale; ``lethal_cost`` (None = off) makes planning costs at
    or above it impassable; ``smoothing_radius`` [cells] of :func:`smooth_cost_grid`.
    """

    k: int = 3
    weights: tuple[float, float, float] = (1.0, 0.0, 0.0)
    novelty_threshold: float | None = None
    novelty_policy: str = 'unknown'
    scale: CostScale = CostScale()
    lethal_cost: float | None = None
    smoothing_radius: int = 0

    def __post_init__(self) -> None:
        """Check every setting and store it in its canonical type."""
        k, r = self.k, self.smoothing_radius
        if isinstance(k, bool) or int(k) != k or int(k) < 1:
            raise ValueError(f'k must be a positive integer, got {k!r}')
        w = np.asarray(self.weights, dtype=np.float64)
        if w.shape != (N_COSTS,) or not np.all(np.isfinite(w)):
            raise ValueError(
                f'weights must be three finite numbers (w1, w2, w3), got {self.weights!r}'
            )
        threshold = self.novelty_threshold
        if threshold is not None:
            threshold = float(threshold)
            if not (math.isfinite(threshold) and threshold >= 0.0):
                raise ValueError(
                    'novelty_threshold must be None or finite >= 0, '
                    f'got {self.novelty_threshold!r}'
                )
        if self.novelty_policy not in NOVELTY_POLICIES:
            raise ValueError(
                f'novelty_policy must be one of {NOVELTY_POLICIES}, got {self.novelty_policy!r}'
            )
        lethal = self.lethal_cost
        if lethal is not None:
            lethal = float(lethal)
            if not math.isfinite(lethal):
                raise ValueError(f'lethal_cost must be None or finite, got {self.lethal_cost!r}')
        if isinstance(r, bool) or int(r) != r:
            raise ValueError(f'smoothing_radius must be an integer, got {r!r}')
        if r < 0:
            raise ValueError(f'smoothing_radius must be >= 0, got {r!r}')
        if self.scale is None:
            object.__setattr__(self, 'scale', CostScale())
        for name, value in (
            ('k', int(k)),
            ('weights', tuple(float(v) for v in w)),
            ('novelty_threshold', threshold),
            ('lethal_cost', lethal),
            ('smoothing_radius', int(r)),
        ):
            object.__setattr__(self, name, value)

    def kernel_args(self) -> tuple[np.ndarray, float, float, float]:
        """(weights (3,), threshold (inf = off), cost of a novel cell, lethal (inf = off))."""
        novel_cost = {
            'unknown': math.nan,
            'max': float(self.scale.cost_max),
            'lethal': math.inf,
        }[self.novelty_policy]
        threshold = math.inf if self.novelty_threshold is None else self.novelty_threshold
        lethal = math.inf if self.lethal_cost is None else self.lethal_cost
        return np.asarray(self.weights, dtype=np.float64), threshold, novel_cost, lethal


def _settings_of(settings: PredictionSettings | None, fields: dict) -> PredictionSettings:
    """Return ``settings`` or, without it, PredictionSettings(**fields) (not both)."""
    if settings is None:
        return PredictionSettings(**fields)
    if fields:
        raise TypeError(f'give settings or its fields, not both ({", ".join(fields)})')
    return settings


def _check_inputs(
    feature_image: np.ndarray, prototypes: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    image = as_feature_image(feature_image)
    nf = image.shape[2]
    protos = np.asarray(prototypes, dtype=np.float64)
    if protos.ndim != 2 or protos.shape[1] != nf + N_COSTS or protos.shape[0] == 0:
        raise ValueError(
            f'prototypes must be (M, {nf + N_COSTS}) with M >= 1 for a feature_image of '
            f'{nf} features ({DIM} for d_sa), got {protos.shape}'
        )
    if not np.all(np.isfinite(protos)):
        raise ValueError('prototypes must be finite')
    if k > protos.shape[0]:
        raise ValueError(f'k must be an integer in 1..{protos.shape[0]} (M), got {k!r}')
    return image, protos


def _predict_rows(
    settings: PredictionSettings,
    knn: Predictor,
    protos: np.ndarray,
    flat: np.ndarray,
    idx: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """k-NN (predictions (n, 3), nearest distances (n,)) of rows ``idx`` of ``flat``."""
    if idx.size == 0:
        return np.empty((0, N_COSTS)), np.empty(0)
    rows = flat if idx.size == flat.shape[0] else _gather(flat, idx)
    inputs = slice(0, flat.shape[1])
    pred, dist = knn(protos, rows, k=settings.k, inputs=inputs, return_distance=True)
    return (
        np.asarray(pred, dtype=np.float64).reshape(idx.size, N_COSTS),
        np.asarray(dist, dtype=np.float64).reshape(idx.size),
    )


FlatGrid = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def _new_flat_grid(n: int) -> FlatGrid:
    return (
        np.full((n, N_COSTS), np.nan),
        np.full(n, np.nan),
        np.full(n, np.nan),
        np.zeros(n, dtype=np.bool_),
    )


def _cost_grid(flat_grid: FlatGrid, ny: int, nx: int, scale: CostScale) -> CostGrid:
    """Return the CostGrid of flat (costs, cost, novelty, novel) arrays of a (ny, nx) grid."""
    costs, cost, novelty, novel = flat_grid
    return CostGrid(
        costs.reshape(ny, nx, N_COSTS),
        cost.reshape(ny, nx),
        novelty.reshape(ny, nx),
        novel.reshape(ny, nx),
        scale,
    )


def predict_cost_grid(
    feature_image: np.ndarray,
    prototypes: np.ndarray,
    settings: PredictionSettings | None = None,
    predictor: Predictor | None = None,
    **fields,
) -> CostGrid:
    """Predict (c1, c2, c3) and the planning cost of every cell of a feature image.

    ``feature_image`` is (ny, nx, 5) d_sa per cell with NaN (in any feature) for cells
    without features; ``prototypes`` is (M, 8) SOM prototypes (d_sa, c1, c2, c3); any
    other profile's features work the same way (n features, prototypes (M, n + 3)); for a
    scaled profile pass the scaled image and the model's ``prediction_table``.
    ``settings`` (or its ``fields`` as keywords; no smoothing here) default to
    PredictionSettings().  ``predictor`` replaces :func:`terrain_som.core.som.knn_predict`
    (same signature) and is only given valid rows.
    """
    settings = _settings_of(settings, fields)
    image, protos = _check_inputs(feature_image, prototypes, settings.k)
    ny, nx, _ = image.shape
    flat = image.reshape(-1, image.shape[2])
    valid = _valid_rows(flat)
    knn = predictor or _default_predictor()
    pred, dist = _predict_rows(settings, knn, protos, flat, valid)
    grid = _new_flat_grid(ny * nx)
    _apply(pred, dist, valid, *grid, *settings.kernel_args())
    return _cost_grid(grid, ny, nx, settings.scale)


def model_inputs(feature_image: np.ndarray, model) -> tuple[np.ndarray, np.ndarray]:
    """(image, prototype table) for :func:`predict_cost_grid` of a fitted SOM ``model``.

    ``feature_image`` (ny, nx, n_features) holds the model's profile's features in their
    units.  A scaled model (:class:`terrain_som.core.som.scaled.ScaledSelfOrganizingMap`)
    gives the scaled image and its ``prediction_table`` (novelty distances are then in
    the scaled space); the paper's SOM gives the image and its prototypes unchanged.
    """
    return model.feature_space(feature_image), model.prediction_table


class CostGridPredictor:
    """Incremental :func:`predict_cost_grid`: re-predicts only cells whose features changed.

    Same arguments as :func:`predict_cost_grid`, fixed at construction (make a new
    predictor when a setting changes).  :meth:`predict` gives exactly the result of
    :func:`predict_cost_grid` on its arguments; when the prototypes and the grid shape are
    those of the previous call, only cells whose descriptor differs (bitwise, NaN equal
    to NaN) are sent to the k-NN, which makes re-publishing between SOM updates cheap.
    """

    def __init__(
        self,
        settings: PredictionSettings | None = None,
        predictor: Predictor | None = None,
        **fields,
    ) -> None:
        """Store the settings (see :func:`predict_cost_grid`)."""
        self.settings = _settings_of(settings, fields)
        self._knn = predictor or _default_predictor()
        self._image: np.ndarray | None = None
        self._protos: np.ndarray | None = None
        self._flat_grid: FlatGrid | None = None
        #: Number of cells sent to the k-NN by the last :meth:`predict` call.
        self.last_predicted = 0

    def predict(self, feature_image: np.ndarray, prototypes: np.ndarray) -> CostGrid:
        """Cost grid of ``feature_image`` (ny, nx, 5) under ``prototypes`` (M, 8)."""
        settings = self.settings
        image, protos = _check_inputs(feature_image, prototypes, settings.k)
        ny, nx, _ = image.shape
        flat = image.reshape(-1, image.shape[2])
        reuse = (
            self._image is not None
            and self._image.shape == image.shape
            and self._protos is not None
            and self._protos.shape == protos.shape
            and np.array_equal(self._protos, protos)
        )
        if reuse:
            grid = self._flat_grid
            changed = _changed_rows(flat, self._image.reshape(-1, image.shape[2]))
            _clear(changed, *grid)
            todo = changed[_valid_mask(flat, changed)]
        else:
            grid = _new_flat_grid(ny * nx)
            todo = _valid_rows(flat)
        pred, dist = _predict_rows(settings, self._knn, protos, flat, todo)
        _apply(pred, dist, todo, *grid, *settings.kernel_args())
        self._image = image.copy()
        self._protos = protos.copy()
        self._flat_grid = grid
        self.last_predicted = int(todo.size)
        return _cost_grid(tuple(a.copy() for a in grid), ny, nx, settings.scale)


@njit(cache=True)
def _valid_rows(flat: np.ndarray) -> np.ndarray:
    """Return the indices of rows of (n, 5) ``flat`` whose features are all finite."""
    out = np.empty(flat.shape[0], dtype=np.int64)
    m = 0
    for i in range(flat.shape[0]):
        ok = True
        for j in range(flat.shape[1]):
            if not np.isfinite(flat[i, j]):
                ok = False
                break
        if ok:
            out[m] = i
            m += 1
    return out[:m]


@njit(cache=True)
def _gather(flat: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Contiguous copy of rows ``idx`` of ``flat``."""
    out = np.empty((idx.size, flat.shape[1]))
    for r in range(idx.size):
        for j in range(flat.shape[1]):
            out[r, j] = flat[idx[r], j]
    return out


@njit(cache=True)
def _apply(pred, dist, idx, costs, cost, novelty, novel, w, threshold, novel_cost, lethal):
    """Write predictions of flat cells ``idx`` and their planning cost into the grid."""
    for r in range(idx.size):
        i = idx[r]
        c1, c2, c3 = pred[r, 0], pred[r, 1], pred[r, 2]
        costs[i, 0] = c1
        costs[i, 1] = c2
        costs[i, 2] = c3
        novelty[i] = dist[r]
        novel[i] = dist[r] > threshold
        cost[i] = novel_cost if novel[i] else w[0] * c1 + w[1] * c2 + w[2] * c3
        if cost[i] >= lethal:
            cost[i] = np.inf


@njit(cache=True)
def _clear(idx, costs, cost, novelty, novel):
    """Reset flat cells ``idx`` to 'no features'."""
    for r in range(idx.size):
        i = idx[r]
        costs[i, 0] = np.nan
        costs[i, 1] = np.nan
        costs[i, 2] = np.nan
        cost[i] = np.nan
        novelty[i] = np.nan
        novel[i] = False


@njit(cache=True)
def _changed_rows(flat, old):
    """Return the indices of rows that differ bitwise (NaN equals NaN) between two grids."""
    out = np.empty(flat.shape[0], dtype=np.int64)
    m = 0
    for i in range(flat.shape[0]):
        for j in range(flat.shape[1]):
            a = flat[i, j]
            b = old[i, j]
            if a != b and not (np.isnan(a) and np.isnan(b)):
                out[m] = i
                m += 1
                break
    return out[:m]


@njit(cache=True)
def _valid_mask(flat, idx):
    """Return, for each row in ``idx``, whether all its features are finite."""
    out = np.ones(idx.size, dtype=np.bool_)
    for r in range(idx.size):
        for j in range(flat.shape[1]):
            if not np.isfinite(flat[idx[r], j]):
                out[r] = False
                break
    return out


def smooth_cost_grid(grid: CostGrid, settings: PredictionSettings) -> CostGrid:
    """Median of each predicted cost over the known cells of a (2r+1)^2 window.

    Spatial consistency: with r = ``settings.smoothing_radius``, a cell's (c1, c2, c3)
    become the medians over the predicted, non-novel cells within r cells (itself
    included); unknown and novel cells are left as they are and do not vote.  The planning
    cost is recomputed with the settings' weights and lethal cost, as
    :func:`predict_cost_grid` does.  r = 0 returns ``grid`` itself.  A median keeps a
    patch's edge where a mean would blur it.
    """
    if settings.smoothing_radius == 0:
        return grid
    w, _, _, lethal = settings.kernel_args()
    voting = np.isfinite(grid.costs[..., 0]) & ~grid.novel
    costs, cost = _median_costs(
        grid.costs, grid.cost, voting, settings.smoothing_radius, w, lethal
    )
    return CostGrid(costs, cost, grid.novelty, grid.novel, grid.scale)


@njit(cache=True)
def _median_costs(costs, cost, voting, r, w, lethal):
    ny, nx, nc = costs.shape
    out_costs = costs.copy()
    out_cost = cost.copy()
    buf = np.empty((2 * r + 1) * (2 * r + 1))
    for y in range(ny):
        for x in range(nx):
            if not voting[y, x]:
                continue
            for c in range(nc):
                m = 0
                for yy in range(max(0, y - r), min(ny, y + r + 1)):
                    for xx in range(max(0, x - r), min(nx, x + r + 1)):
                        if voting[yy, xx]:
                            buf[m] = costs[yy, xx, c]
                            m += 1
                out_costs[y, x, c] = np.median(buf[:m])
            v = w[0] * out_costs[y, x, 0] + w[1] * out_costs[y, x, 1] + w[2] * out_costs[y, x, 2]
            out_cost[y, x] = np.inf if v >= lethal else v
    return out_costs, out_cost
