"""Unsupervised terrain-type identification (paper section 3) and the robot's terrain types.

k-means over 2..30 clusters, the count of smallest Davies-Bouldin index; the ratio table
of eq. (3); on the robot, :func:`identify_types` numbers types consistently from one
model to the next.  Euclidean, in descriptor units.  docs/design/som.md (terrain types).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from sklearn.cluster import KMeans
from sklearn.metrics import davies_bouldin_score

from terrain_som.core.descriptor import N_COSTS, as_feature_image

#: Display colour (R, G, B in 0..1) of type number i: TYPE_COLOURS[i % 20] (matplotlib's
#: tab20 reordered so that the first ten are the most distinct); the demo's picture and
#: the RViz legend both use it, so a colour means the same type everywhere.
TYPE_COLOURS: tuple[tuple[float, float, float], ...] = tuple(
    (int(h[0:2], 16) / 255.0, int(h[2:4], 16) / 255.0, int(h[4:6], 16) / 255.0)
    for h in (
        '1f77b4 ff7f0e 2ca02c d62728 9467bd 8c564b e377c2 7f7f7f bcbd22 17becf '
        'aec7e8 ffbb78 98df8a ff9896 c5b0d5 c49c94 f7b6d2 c7c7c7 dbdb8d 9edae5'
    ).split()
)
#: k-means restarts per cluster count on the robot (the evaluation uses 10): 3 found the
#: same cluster count as 10 on the simulator's trails in less than half the time (1.2 s
#: vs 2.8 s for 100 prototypes, one thread, on this loaded 2-core machine).
ROBOT_N_INIT = 3


@dataclass
class ClusterResult:
    """Best k-means clustering by Davies-Bouldin index.

    n_clusters: chosen cluster count; labels: (n,) cluster index of each row;
    centers: (n_clusters, dim) cluster means; db_scores: cluster count -> DB index for
    every count that could be evaluated (lower is better).
    """

    n_clusters: int
    labels: np.ndarray
    centers: np.ndarray
    db_scores: dict[int, float] = field(default_factory=dict)


def select_clusters(
    X: np.ndarray,
    k_range: range = range(2, 31),
    n_init: int = 10,
    max_iter: int = 100,
    seed: int = 0,
) -> ClusterResult:
    """K-means (k-means++) for each count in k_range; keep the smallest Davies-Bouldin index.

    Counts that are not below the number of distinct rows of X are skipped (the DB index
    needs 2 <= k < n).  ``n_init`` restarts per count keep the best inertia; ties in the
    DB index go to the smaller count.  Deterministic for a given ``seed``.
    """
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or X.shape[0] < 3:
        raise ValueError(f'select_clusters needs an (n >= 3, dim) array, got {X.shape}')
    if not np.all(np.isfinite(X)):
        raise ValueError('select_clusters: X contains NaN or inf')
    n_distinct = np.unique(X, axis=0).shape[0]
    counts = [int(k) for k in k_range if 2 <= k < min(n_distinct, X.shape[0])]
    if not counts:
        raise ValueError(
            f'select_clusters: no cluster count in {k_range} is usable for '
            f'{n_distinct} distinct rows'
        )
    best: tuple[float, int, KMeans] | None = None
    scores: dict[int, float] = {}
    for k in counts:
        km = KMeans(
            n_clusters=k, init='k-means++', n_init=n_init, max_iter=max_iter, random_state=seed
        ).fit(X)
        if np.unique(km.labels_).size < 2:
            continue
        score = float(davies_bouldin_score(X, km.labels_))
        scores[k] = score
        if best is None or score < best[0]:
            best = (score, k, km)
    if best is None:
        raise ValueError('select_clusters: k-means never produced two clusters')
    _, k, km = best
    return ClusterResult(
        n_clusters=k,
        labels=km.labels_.astype(np.int64),
        centers=km.cluster_centers_.copy(),
        db_scores=scores,
    )


def label_prototypes(
    prototypes: np.ndarray, trail_X: np.ndarray, trail_labels: np.ndarray
) -> np.ndarray:
    """Label each prototype (M, dim) by the label of its closest trail descriptor (n, dim).

    Closest means smallest Euclidean distance over all dim dimensions; ties go to the
    first trail descriptor.  Returns (M,) int64 labels.
    """
    P = np.asarray(prototypes, dtype=np.float64)
    T = np.asarray(trail_X, dtype=np.float64)
    lab = np.asarray(trail_labels)
    if P.ndim != 2 or T.ndim != 2 or P.shape[1] != T.shape[1]:
        raise ValueError(
            f'prototypes {P.shape} and trail_X {T.shape} must be 2-D with the '
            'same number of columns'
        )
    if lab.shape != (T.shape[0],):
        raise ValueError(f'trail_labels must have shape ({T.shape[0]},), got {lab.shape}')
    if T.shape[0] == 0:
        raise ValueError('label_prototypes: the trail is empty')
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(T))):
        raise ValueError('label_prototypes: prototypes or trail contain NaN or inf')
    out = np.empty(P.shape[0], dtype=np.int64)
    for start in range(0, P.shape[0], 1024):
        p = P[start : start + 1024]
        d2 = ((p[:, None, :] - T[None, :, :]) ** 2).sum(axis=2)
        out[start : start + p.shape[0]] = lab[np.argmin(d2, axis=1)]
    return out


def terrain_ratio_table(
    cluster_labels: np.ndarray, proto_labels: np.ndarray, n_labels: int
) -> np.ndarray:
    """Equation (3): T[i, l] = 100 * |prototypes in cluster i with label l| / M.

    cluster_labels: (M,) cluster index 0..N-1 of each prototype; proto_labels: (M,)
    terrain label 0..n_labels-1 (e.g. indices into terrain_som.core.table1.TERRAINS).
    Returns an (N, n_labels) array [%] whose entries sum to 100; N = max cluster + 1.
    """
    c = np.asarray(cluster_labels)
    p = np.asarray(proto_labels)
    if c.ndim != 1 or c.shape != p.shape or c.size == 0:
        raise ValueError(
            f'cluster_labels {c.shape} and proto_labels {p.shape} must be '
            'equal-length non-empty 1-D arrays'
        )
    if not (np.issubdtype(c.dtype, np.integer) and np.issubdtype(p.dtype, np.integer)):
        raise ValueError('cluster_labels and proto_labels must be integer arrays')
    if n_labels < 1 or p.min() < 0 or p.max() >= n_labels:
        raise ValueError(f'proto_labels must lie in 0..{n_labels - 1}')
    if c.min() < 0:
        raise ValueError('cluster_labels must be >= 0')
    table = np.zeros((int(c.max()) + 1, int(n_labels)))
    np.add.at(table, (c, p), 1.0)
    return table * (100.0 / c.size)


# --------------------------------------------------------------------------------------
# Terrain types on the robot: numbered clusters of the current prototypes
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TerrainTypes:
    """Terrain type of every prototype of a model, with stable numbers (see module doc).

    labels: (M,) int64 type number of each prototype (lattice row-major order); mean_c1:
    type number -> mean c1 [W] of its prototypes; db_index: Davies-Bouldin index of the
    clustering; version: model version it was computed for (0 unknown).
    """

    labels: np.ndarray
    mean_c1: dict[int, float]
    db_index: float
    version: int = 0

    @property
    def numbers(self) -> list[int]:
        """Type numbers in use, increasing."""
        return sorted(self.mean_c1)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (the ``terrain_types`` entry of /terrain_som/model_info)."""
        return {
            'count': len(self.mean_c1),
            'numbers': self.numbers,
            'prototype_types': [int(v) for v in self.labels],
            'mean_c1_w': {str(k): round(float(v), 4) for k, v in sorted(self.mean_c1.items())},
            'db_index': round(float(self.db_index), 6),
            'version': int(self.version),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any], n_prototypes: int | None = None) -> TerrainTypes:
        """Inverse of :meth:`to_dict`; ValueError on a malformed entry."""
        labels = np.asarray(d['prototype_types'], dtype=np.int64).reshape(-1)
        if n_prototypes is not None and labels.size != n_prototypes:
            raise ValueError(f'{labels.size} prototype types for {n_prototypes} prototypes')
        mean_c1 = {int(k): float(v) for k, v in dict(d['mean_c1_w']).items()}
        if labels.size == 0 or labels.min() < 0 or not set(labels.tolist()) <= set(mean_c1):
            raise ValueError('prototype types must be >= 0 and listed in mean_c1_w')
        return cls(labels, mean_c1, float(d.get('db_index', np.nan)), int(d.get('version', 0)))


def _nearest(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a),) index of the nearest row of b (Euclidean) for each row of a."""
    d2 = ((a[:, None, :] - b[None, :, :]) ** 2).sum(axis=2)
    return np.argmin(d2, axis=1)


def match_type_numbers(
    clusters: np.ndarray,
    prototypes: np.ndarray,
    previous_labels: np.ndarray | None = None,
    previous_prototypes: np.ndarray | None = None,
) -> np.ndarray:
    """Type numbers (M,) of cluster labels (M,) 0..K-1, matched to the previous types.

    Without a previous model the clusters are numbered 0..K-1 by increasing mean c1 of
    their prototypes.  Otherwise see the module doc: overlap votes, Hungarian assignment,
    a pair kept with at least half of the new cluster or of the old type; unmatched
    clusters get the lowest free numbers (in order of mean c1).
    """
    from scipy.optimize import linear_sum_assignment

    P = np.asarray(prototypes, dtype=np.float64)
    lab = np.asarray(clusters, dtype=np.int64).reshape(-1)
    ks = np.unique(lab)
    j = P.shape[1] - N_COSTS  # c1 (a positive scaling keeps the order of a scaled c1)
    c1 = {int(k): float(P[lab == k, j].mean()) for k in ks}
    order = sorted(c1, key=lambda k: (c1[k], k))
    number: dict[int, int] = {}
    if previous_labels is not None and previous_prototypes is not None:
        Q = np.asarray(previous_prototypes, dtype=np.float64)
        old = np.asarray(previous_labels, dtype=np.int64).reshape(-1)
        if len(old) != len(Q):
            raise ValueError(f'{len(old)} previous labels for {len(Q)} previous prototypes')
        olds = np.unique(old)
        votes_new = np.zeros((len(ks), len(olds)))  # new prototype -> type of nearest old
        votes_old = np.zeros((len(ks), len(olds)))  # old prototype -> cluster of nearest new
        ki = {int(k): i for i, k in enumerate(ks)}
        oi = {int(o): i for i, o in enumerate(olds)}
        np.add.at(votes_new, ([ki[k] for k in lab], [oi[o] for o in old[_nearest(P, Q)]]), 1)
        np.add.at(votes_old, ([ki[k] for k in lab[_nearest(Q, P)]], [oi[o] for o in old]), 1)
        rows, cols = linear_sum_assignment(-(votes_new + votes_old))
        new_size = np.bincount([ki[k] for k in lab], minlength=len(ks))
        old_size = np.bincount([oi[o] for o in old], minlength=len(olds))
        for r, c in zip(rows, cols):
            if votes_new[r, c] >= 0.5 * new_size[r] or votes_old[r, c] >= 0.5 * old_size[c]:
                number[int(ks[r])] = int(olds[c])
    for k in order:
        if k not in number:
            used = set(number.values())
            number[k] = next(n for n in itertools.count() if n not in used)
    return np.array([number[int(k)] for k in lab], dtype=np.int64)


def clustering_space(som: Any) -> np.ndarray:
    """(M, dim) prototypes of a fitted SOM in descriptor units: what the types cluster.

    A scaled SOM's ``raw_prototypes`` (features and costs unscaled); the paper's SOM's
    ``prototypes`` as they are.  See the module docstring for why not the scaled space.
    """
    return np.asarray(som.raw_prototypes, dtype=np.float64)


def identify_types(
    prototypes: np.ndarray,
    previous: TerrainTypes | None = None,
    previous_prototypes: np.ndarray | None = None,
    seed: int = 0,
    version: int = 0,
    n_init: int = ROBOT_N_INIT,
    c1: np.ndarray | None = None,
) -> TerrainTypes:
    """Terrain types of prototypes (M, dim): DB-selected k-means, numbers matched to ``previous``.

    ``dim`` is a profile's (features then c1, c2, c3; 8 for the paper's).
    ``previous_prototypes`` (M', dim) are the prototypes ``previous`` was computed for
    (needed for the matching; both or neither).  ``n_init`` k-means restarts per cluster
    count.  ``c1`` (M,) [W]: the prototypes' c1 when they are scaled (default: their
    c1 column).  Deterministic for a given ``seed``.
    """
    from threadpoolctl import threadpool_limits

    P = np.asarray(prototypes, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] <= N_COSTS:
        raise ValueError(f'prototypes must be (M, dim > {N_COSTS}), got {P.shape}')
    c1v = P[:, P.shape[1] - N_COSTS] if c1 is None else np.asarray(c1, dtype=np.float64)
    if c1v.shape != (len(P),):
        raise ValueError(f'c1 must be ({len(P)},), got {c1v.shape}')
    # One thread: on the robot this runs beside the nodes, and for 100 prototypes OpenMP
    # threads only add overhead (measured here, n_init 3: 2.3 s with 2 threads, 1.2 s with 1).
    with threadpool_limits(1):
        res = select_clusters(P, n_init=n_init, seed=seed)
    prev_labels = None if previous is None else previous.labels
    numbers = match_type_numbers(res.labels, P, prev_labels, previous_prototypes)
    mean_c1 = {int(n): float(c1v[numbers == n].mean()) for n in np.unique(numbers)}
    return TerrainTypes(numbers, mean_c1, float(res.db_scores[res.n_clusters]), int(version))


def cell_types(
    feature_image: np.ndarray, prototypes: np.ndarray, labels: np.ndarray
) -> np.ndarray:
    """(ny, nx) int16 type of each cell of a (ny, nx, n) feature image; -1 without features.

    A cell's type is ``labels`` of its nearest prototype (M, n + 3) on the n features
    (Euclidean, ties to the lowest index): the k = 1 case of the costmap's k-NN engine.
    For the paper's profile n = 5 (d_sa); a scaled profile passes its scaled image and
    prediction table.
    """
    from terrain_som.core.som import knn_predict

    image = as_feature_image(feature_image)
    nf = image.shape[2]
    P = np.asarray(prototypes, dtype=np.float64)
    lab = np.asarray(labels, dtype=np.float64).reshape(-1)
    if P.ndim != 2 or P.shape[1] != nf + N_COSTS or len(lab) != len(P):
        raise ValueError(
            f'need (M, {nf + N_COSTS}) prototypes and M labels, got {P.shape}, {len(lab)}'
        )
    flat = image.reshape(-1, nf)
    out = np.full(flat.shape[0], -1, dtype=np.int16)
    valid = np.flatnonzero(np.all(np.isfinite(flat), axis=1))
    if valid.size:
        table = np.column_stack([P[:, :nf], lab])
        pred = knn_predict(table, flat[valid], k=1, inputs=slice(0, nf))
        out[valid] = np.rint(np.asarray(pred).reshape(-1)).astype(np.int16)
    return out.reshape(image.shape[:2])
