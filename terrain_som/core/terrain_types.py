"""Unsupervised terrain-type identification (paper section 3).

Clusters SOM prototypes (or raw descriptors) with k-means (k-means++ initialisation,
at most 100 iterations) for every cluster count in 2..30 and keeps the count with the
smallest Davies-Bouldin index, as Faigl and Prágr do following Vesanto and Alhoniemi.
Prototypes are then annotated with the label of their closest descriptor of a
human-labelled trail, and equation (3) gives the percentage table ``T[i, l]`` of
prototypes of cluster ``i`` carrying label ``l`` (all entries sum to 100).

Distances are Euclidean over all given dimensions, without normalisation (as in the
paper).  The U-matrix lives in :meth:`terrain_som.core.som.SelfOrganizingMap.umatrix`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from sklearn.cluster import KMeans
from sklearn.metrics import davies_bouldin_score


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
    terrain label 0..n_labels-1 (e.g. indices into terrain_som.core.terrains.TERRAINS).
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
