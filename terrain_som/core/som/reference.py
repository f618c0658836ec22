"""The paper's SOM in plain code: the readable statement of the rule, and the tests' oracle.

:func:`fit` is the rule in numpy, :func:`plain_fit` the same rule as loops in the
estimator's sum order (bit-identical to the fast kernels), :func:`knn_predict` the
brute-force IDW.  Slow on purpose: tests and benchmarks only.  docs/design/som.md.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from terrain_som.core.som.settings import SomSettings
from terrain_som.core.som.training import SKIP_FACTOR, neighbourhood_table


def _start(X: np.ndarray, s: SomSettings) -> tuple[np.random.Generator, np.ndarray]:
    """Return the seeded generator and the initial prototypes, drawn as fit draws them."""
    rng = np.random.default_rng(s.seed)
    n, m = X.shape[0], s.n_nodes
    return rng, X[rng.choice(n, size=m, replace=n < m)].copy()


def fit(X: np.ndarray, settings: SomSettings) -> np.ndarray:
    """(rows * cols, dim) prototypes of the paper's online rule, with fit's draw order."""
    rng, W = _start(X, settings)
    rows, cols, n = settings.rows, settings.cols, X.shape[0]
    learning_rate, G = settings.learning_rate, settings.gain
    r, c = np.divmod(np.arange(rows * cols), cols)
    for _ in range(settings.epochs):
        for i in rng.permutation(n):
            x = X[i]
            s = int(np.argmin(((W - x) ** 2).sum(axis=1)))
            f = np.exp(-((r - r[s]) ** 2 + (c - c[s]) ** 2) / G**2)
            f[f < SKIP_FACTOR] = 0.0
            W += learning_rate * f[:, None] * (x - W)
        G *= 1 - settings.gain_decay
    return W


@njit(cache=True)
def _plain_kohonen(W, X, orders, tables, cols):
    """Online Kohonen loops: full float64 argmin, every node updated, documented sum order.

    ``tables[e]`` holds epoch e's factors ``mu * f`` for lattice offsets (|dr|, |dc|)
    (:func:`neighbourhood_table`, zero-padded); distance sums follow the estimator's order
    (dim 8: two halves of four, otherwise left to right).
    """
    m, dim = W.shape
    nt = tables.shape[1]
    for e in range(orders.shape[0]):
        for i in orders[e]:
            x = X[i]
            best = np.inf
            win = 0
            for j in range(m):
                if dim == 8:
                    u = W[j] - x
                    d = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2] + u[3] * u[3]) + (
                        u[4] * u[4] + u[5] * u[5] + u[6] * u[6] + u[7] * u[7]
                    )
                else:
                    d = 0.0
                    for k in range(dim):
                        d += (W[j, k] - x[k]) ** 2
                if d < best:
                    best = d
                    win = j
            wr, wc = win // cols, win % cols
            for j in range(m):
                dr, dc = abs(j // cols - wr), abs(j % cols - wc)
                f = tables[e, dr, dc] if dr < nt and dc < nt else 0.0
                for k in range(dim):
                    W[j, k] = W[j, k] + f * (x[k] - W[j, k])
    return W


def plain_fit(X: np.ndarray, s: SomSettings) -> np.ndarray:
    """:func:`fit` with the estimator's factor tables and sum order: its exact bits."""
    rng, W = _start(X, s)
    rows, cols, n, epochs, gain = s.rows, s.cols, X.shape[0], s.epochs, s.gain
    orders = np.array([rng.permutation(n) for _ in range(epochs)], dtype=np.int64)
    size = max(rows, cols)
    tables = np.zeros((epochs, size, size))
    for e in range(epochs):  # G decays by repeated multiplication, as fit documents
        t = neighbourhood_table(gain, s.learning_rate, rows, cols)
        tables[e, : min(size, t.shape[0]), : min(size, t.shape[1])] = t[:size, :size]
        gain *= 1 - s.gain_decay
    return _plain_kohonen(
        W, np.ascontiguousarray(X, dtype=np.float64), orders.reshape(epochs, n), tables, cols
    )


def knn_predict(
    prototypes: np.ndarray,
    F: np.ndarray,
    k: int = 3,
    inputs: slice = slice(0, 5),
    eps: float = 1e-12,
) -> tuple[np.ndarray, np.ndarray]:
    """Brute-force IDW of the k nearest prototypes: (predictions (m, n_out), nearest (m,))."""
    P = np.asarray(prototypes, dtype=np.float64)
    dims = np.arange(P.shape[1])
    d_in, d_out = dims[inputs], np.setdiff1d(dims, dims[inputs])
    D = np.sqrt(((np.asarray(F)[:, None, :] - P[None, :, d_in]) ** 2).sum(axis=2))
    order = np.argsort(D, axis=1, kind='stable')[:, :k]
    d = np.take_along_axis(D, order, axis=1)
    w = 1.0 / (d + eps)
    pred = (w[:, :, None] * P[order][:, :, d_out]).sum(axis=1) / w.sum(axis=1)[:, None]
    exact = d[:, 0] <= eps
    pred[exact] = P[order[exact, 0]][:, d_out]
    return pred, d[:, 0]
