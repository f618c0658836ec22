"""Traversal-cost grid predicted from terrain features with the learned SOM, and its scaling.

Every grid cell that has an exteroceptive descriptor d_sa = (s1, s2, s3, a1, a2) gets the
SOM's k-nearest-prototype prediction of the costs (c1 [W], c2 [m/s], c3 [rad^2]), as
M_SOM_k of Faigl and Prágr (k = 3 is the paper's best).  The planning cost is c1 by
default or the weighted sum w1 * c1 + w2 * c2 + w3 * c3 (the paper suggests combining
costs; note that c2 is a velocity, so a cost that favours fast terrain needs w2 < 0).

Novelty: a cell whose descriptor is farther than ``novelty_threshold`` (Euclidean, in the
SOM's d_sa input space, same units as the features) from every prototype is terrain the
robot has never experienced; its prediction is an extrapolation.  With
``novelty_policy='unknown'`` such cells get an unknown planning cost (NaN, published -1),
with ``'max'`` they get ``cost_max`` (pessimistic: the planner avoids them where it can).
The predicted (c1, c2, c3) are kept in :attr:`CostGrid.costs` either way.

The planning cost is published as nav_msgs/OccupancyGrid values by :class:`CostScale`:
value = round(100 * (cost - cost_min) / (cost_max - cost_min)) clipped to 0..100, -1 for
unknown.  ``cost_min`` / ``cost_max`` are shared with the planner, which de-scales with
:meth:`CostScale.from_occupancy`.  Grids are (row, col) = (y index, x index), the
row-major order of OccupancyGrid.data (``values.ravel()``).

ROS-free (numpy only); the k-NN engine is :func:`terrain_som.som.knn_predict`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

#: Number of d_sa features per cell (s1, s2, s3, a1, a2).
N_FEATURES = 5
#: Descriptor length of a SOM prototype (d_sa followed by c1, c2, c3).
N_DESCRIPTOR = 8
#: Allowed values of ``novelty_policy``.
NOVELTY_POLICIES: tuple[str, ...] = ("unknown", "max")


@dataclass(frozen=True)
class CostScale:
    """Linear map between a cost [W by default] and OccupancyGrid values 0..100.

    Defaults 9 W .. 15 W bracket the c1 column of Table 1 (10.6 W .. 13.3 W).
    """

    cost_min: float = 9.0
    cost_max: float = 15.0

    def __post_init__(self) -> None:
        """Validate that the range is finite and non-empty."""
        lo, hi = float(self.cost_min), float(self.cost_max)
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f"cost_min and cost_max must be finite, got {lo}, {hi}")
        if not lo < hi:
            raise ValueError(f"cost_min must be < cost_max, got {lo} >= {hi}")

    def to_occupancy(self, cost: np.ndarray) -> np.ndarray:
        """OccupancyGrid values (int8, same shape) of ``cost``: 0..100, -1 where NaN.

        +inf maps to 100, -inf to 0 (clipped like any out-of-range cost).
        """
        c = np.asarray(cost, dtype=np.float64)
        scaled = (c - self.cost_min) * (100.0 / (self.cost_max - self.cost_min))
        with np.errstate(invalid="ignore"):
            values = np.clip(np.rint(scaled), 0.0, 100.0)
        values[np.isnan(c)] = -1.0
        return values.astype(np.int8)

    def from_occupancy(self, values: np.ndarray, unknown: float = np.nan) -> np.ndarray:
        """Cost (float64) of OccupancyGrid ``values``: cost_min + v/100 (cost_max - cost_min).

        -1 gives ``unknown``; any value outside -1..100 raises ValueError.
        """
        v = np.asarray(values)
        if v.dtype.kind not in "iu":
            if not np.all(np.isfinite(v)) or not np.all(np.equal(np.mod(v, 1), 0)):
                raise ValueError("occupancy values must be integers in -1..100")
        v = v.astype(np.int64)
        bad = (v < -1) | (v > 100)
        if np.any(bad):
            raise ValueError(f"occupancy values must be in -1..100, got {v[bad].flat[0]}")
        cost = self.cost_min + v * ((self.cost_max - self.cost_min) / 100.0)
        return np.where(v == -1, float(unknown), cost)


@dataclass(frozen=True)
class CostGrid:
    """Prediction for a (ny, nx) grid.

    ``costs`` (ny, nx, 3): predicted (c1 [W], c2 [m/s], c3 [rad^2]), NaN without features;
    ``cost`` (ny, nx): planning cost (weighted sum, NaN unknown, cost_max for novel cells
    under policy 'max'); ``novelty`` (ny, nx): d_sa distance to the nearest prototype (NaN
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
    from terrain_som.som import knn_predict  # imported late: som is a sibling core module

    return knn_predict


def predict_cost_grid(feature_image: np.ndarray, prototypes: np.ndarray, k: int = 3,
                      weights: tuple[float, float, float] = (1.0, 0.0, 0.0),
                      novelty_threshold: float | None = None,
                      novelty_policy: str = "unknown", scale: CostScale | None = None,
                      predictor: Predictor | None = None) -> CostGrid:
    """Predict (c1, c2, c3) and the planning cost of every cell of a feature image.

    ``feature_image`` is (ny, nx, 5) d_sa per cell with NaN (in any feature) for cells
    without features; ``prototypes`` is (M, 8) SOM prototypes (d_sa, c1, c2, c3); ``k``
    nearest prototypes are averaged with inverse-distance weights; ``weights`` are
    (w1, w2, w3) of the planning cost; ``novelty_threshold`` (None = off, else >= 0, d_sa
    units) and ``novelty_policy`` ('unknown' | 'max') handle never-experienced terrain;
    ``scale`` defaults to CostScale().  ``predictor`` replaces
    :func:`terrain_som.som.knn_predict` (same signature) and is only given valid rows.
    """
    image = np.asarray(feature_image, dtype=np.float64)
    if image.ndim != 3 or image.shape[2] != N_FEATURES:
        raise ValueError(f"feature_image must be (ny, nx, {N_FEATURES}), got {image.shape}")
    protos = np.asarray(prototypes, dtype=np.float64)
    if protos.ndim != 2 or protos.shape[1] != N_DESCRIPTOR or protos.shape[0] == 0:
        raise ValueError(f"prototypes must be (M, {N_DESCRIPTOR}) with M >= 1, "
                         f"got {protos.shape}")
    if not np.all(np.isfinite(protos)):
        raise ValueError("prototypes must be finite")
    if isinstance(k, bool) or int(k) != k or not 1 <= int(k) <= protos.shape[0]:
        raise ValueError(f"k must be an integer in 1..{protos.shape[0]} (M), got {k!r}")
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (3,) or not np.all(np.isfinite(w)):
        raise ValueError(f"weights must be three finite numbers (w1, w2, w3), got {weights!r}")
    if novelty_threshold is not None:
        threshold = float(novelty_threshold)
        if not (math.isfinite(threshold) and threshold >= 0.0):
            raise ValueError(f"novelty_threshold must be None or finite >= 0, "
                             f"got {novelty_threshold!r}")
    if novelty_policy not in NOVELTY_POLICIES:
        raise ValueError(f"novelty_policy must be one of {NOVELTY_POLICIES}, "
                         f"got {novelty_policy!r}")
    scale = scale or CostScale()
    knn = predictor or _default_predictor()

    ny, nx, _ = image.shape
    flat = image.reshape(-1, N_FEATURES)
    valid = _valid_rows(flat)
    rows = flat if valid.size == flat.shape[0] else _gather(flat, valid)
    if valid.size:
        pred, dist = knn(protos, rows, k=int(k), inputs=slice(0, N_FEATURES),
                         return_distance=True)
        pred = np.asarray(pred, dtype=np.float64).reshape(valid.size, 3)
        dist = np.asarray(dist, dtype=np.float64).reshape(valid.size)
    else:
        pred, dist = np.empty((0, 3)), np.empty(0)
    threshold = np.inf if novelty_threshold is None else float(novelty_threshold)
    novel_cost = np.nan if novelty_policy == "unknown" else float(scale.cost_max)
    costs, cost, novelty, novel = _scatter(pred, dist, valid, ny * nx, w, threshold,
                                           novel_cost)
    return CostGrid(costs.reshape(ny, nx, 3), cost.reshape(ny, nx), novelty.reshape(ny, nx),
                    novel.reshape(ny, nx), scale)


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
def _scatter(pred: np.ndarray, dist: np.ndarray, idx: np.ndarray, n: int, w: np.ndarray,
             threshold: float, novel_cost: float):
    """Full-grid costs, planning cost, novelty and novel mask from predictions of rows idx."""
    costs = np.full((n, 3), np.nan)
    cost = np.full(n, np.nan)
    novelty = np.full(n, np.nan)
    novel = np.zeros(n, dtype=np.bool_)
    for r in range(idx.size):
        i = idx[r]
        c1, c2, c3 = pred[r, 0], pred[r, 1], pred[r, 2]
        costs[i, 0] = c1
        costs[i, 1] = c2
        costs[i, 2] = c3
        novelty[i] = dist[r]
        if dist[r] > threshold:
            novel[i] = True
            cost[i] = novel_cost
        else:
            cost[i] = w[0] * c1 + w[1] * c2 + w[2] * c3
    return costs, cost, novelty, novel
