"""Evaluation metrics of the paper: correctness ratio (eq. 2) and summary statistics.

R [%] counts predictions within two reference standard deviations of the reference mean;
it is invariant to scaling a cost.  See docs/design/evaluation.md.
"""

from __future__ import annotations

import math

import numpy as np


def correctness_ratio(
    pred: np.ndarray, mu: np.ndarray, sigma: np.ndarray, n_sigma: float = 2.0
) -> np.ndarray:
    """Equation (2) per column: 100 * share of rows with |pred - mu| <= n_sigma * sigma [%].

    ``pred``, ``mu`` and ``sigma`` broadcast to a common (m,) or (m, k) shape (any unit,
    the same for all three); the result is a float for 1-D input, else a (k,) array.
    Rows where any of the three is NaN count as incorrect (a model that cannot predict
    is not correct).  Raises ValueError for an empty set, a negative sigma or n_sigma <= 0.
    """
    p, m, s = np.broadcast_arrays(
        np.asarray(pred, dtype=np.float64),
        np.asarray(mu, dtype=np.float64),
        np.asarray(sigma, dtype=np.float64),
    )
    if p.ndim not in (1, 2) or p.shape[0] == 0:
        raise ValueError(f'correctness_ratio needs a non-empty (m,) or (m, k) set, got {p.shape}')
    if not (n_sigma > 0 and math.isfinite(n_sigma)):
        raise ValueError(f'n_sigma must be finite and > 0, got {n_sigma!r}')
    if np.any(s < 0):
        raise ValueError('sigma must be >= 0')
    with np.errstate(invalid='ignore'):
        ok = np.abs(p - m) <= n_sigma * s
    ratio = 100.0 * ok.sum(axis=0) / ok.shape[0]
    return float(ratio) if p.ndim == 1 else ratio


def mean_std(values: np.ndarray) -> tuple[float, float]:
    """(mean, population standard deviation) of a non-empty 1-D sample (NaNs kept)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        raise ValueError('mean_std needs at least one value')
    return float(v.mean()), float(v.std())


def reference_model(
    costs: np.ndarray, labels: np.ndarray, n_labels: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """M_ref: per-label mean and standard deviation of the costs of a labelled trail.

    ``costs`` (n, k) in SI units, ``labels`` (n,) ints in 0..n_labels-1 or -1 (ignored).
    Returns (means (n_labels, k), stds (n_labels, k), counts (n_labels,)); labels
    without descriptors get NaN rows.  The standard deviation is the population one
    (ddof = 0).
    """
    c = np.asarray(costs, dtype=np.float64)
    lab = np.asarray(labels)
    if c.ndim != 2 or lab.shape != (c.shape[0],):
        raise ValueError(f'costs {c.shape} must be (n, k) and labels {lab.shape} (n,)')
    if not np.issubdtype(lab.dtype, np.integer):
        raise ValueError('labels must be integers')
    if lab.size and lab.max() >= n_labels:
        raise ValueError(f'labels must be < n_labels = {n_labels}')
    means = np.full((n_labels, c.shape[1]), np.nan)
    stds = np.full((n_labels, c.shape[1]), np.nan)
    counts = np.zeros(n_labels, dtype=np.int64)
    for k in range(n_labels):
        sel = c[lab == k]
        counts[k] = sel.shape[0]
        if sel.shape[0]:
            means[k] = sel.mean(axis=0)
            stds[k] = sel.std(axis=0)
    return means, stds, counts


def table_is_consistent(table: np.ndarray, total: float = 100.0, tol: float = 1e-6) -> bool:
    """Check that a T_{i,l} table (eq. 3) is non-negative and sums to ``total`` [%]."""
    t = np.asarray(table, dtype=np.float64)
    return bool(t.size > 0 and np.all(t >= 0) and abs(float(t.sum()) - total) <= tol)
