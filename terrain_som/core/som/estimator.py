"""Online Kohonen Self-Organizing Map for traversal-cost learning (paper section 4).

The map holds ``rows * cols`` prototypes of the full 8-D descriptor
``d = (s1, s2, s3, a1, a2, c1 [W], c2 [m/s], c3 [rad^2])`` on a rectangular lattice.
Training is the standard online Kohonen rule exactly as Faigl and Prágr run it:

* one epoch is one pass over all descriptors in a fresh random order;
* the winner ``s`` is the prototype nearest to the sample in all ``dim`` dimensions
  (squared Euclidean distance; ties go to the lowest prototype index);
* every prototype moves by ``w_i += mu * f(G, l_i) * (x - w_i)`` with
  ``f(G, l) = exp(-l^2 / G^2)``, ``l`` the Euclidean distance between the lattice
  positions (row, col) of ``i`` and ``s`` (so the 4 direct neighbours have ``l = 1``,
  the diagonal ones ``l = sqrt(2)``), ``mu = learning_rate``;
* factors ``f < 1e-5`` (:data:`SKIP_FACTOR`) are skipped, so only the lattice window of
  radius ``floor(G * sqrt(ln 1e5))`` around the winner is touched;
* after each epoch ``G <- (1 - gain_decay) * G``; the descriptors are not normalised.

Initialisation (:meth:`SelfOrganizingMap.fit`): the prototypes start as ``rows * cols``
descriptors drawn at random from ``X`` without replacement (with replacement when
``len(X) < rows * cols``).  All randomness comes from ``numpy.random.default_rng(seed)``;
``fit`` draws, in this order, the initial indices (``rng.choice``) and then one
``rng.permutation(len(X))`` per epoch, so a run is reproducible from ``seed``.

Incremental schedule (:meth:`SelfOrganizingMap.partial_fit`) - the paper leaves on-line
learning as future work, so this is our documented choice:

* samples are used in the order given (no shuffling) with the current ``G`` and ``mu``;
* ``G`` keeps decaying by ``(1 - gain_decay)`` every ``epoch_size_`` samples (the size of
  the data set of the last ``fit``; ``rows * cols`` for a map that was never fitted), so
  ``partial_fit`` continues the schedule and never restarts it; feeding the same sample
  sequence therefore reproduces ``fit`` exactly while ``G > gain_floor``;
* once the schedule has decayed to ``G <= gain_floor`` (the *converged* regime, e.g.
  after the paper's 300 epochs, where ``G ~ 2e-6``), updates use ``G = gain_floor`` and
  ``mu = converged_learning_rate`` instead: new experience still pulls the winner
  (by 10 % with the default) and, weakly, its lattice neighbours, instead of
  overwriting the winner with 99 % of each new sample.  ``gain_floor = 0`` disables
  the converged regime (pure paper rule forever).
* an unfitted model initialises every prototype to the first sample plus seeded
  Gaussian jitter of standard deviation ``1e-3 * |x_d| + 1e-6`` per dimension, then
  trains on that sample and the rest; it is fitted (can predict) after one sample.

Prediction (:func:`knn_predict`): the ``k`` prototypes nearest in the input dimensions
only, inverse-distance weighted with ``w_j = 1 / (d_j + eps)``, ``eps = 1e-12``; when
the nearest distance ``d_0 <= eps`` the nearest prototype is returned exactly.

NaN/inf rows passed to ``fit``/``partial_fit`` raise ``ValueError`` (nothing is
learned from that call); NaN/inf rows passed to ``predict`` give NaN outputs.
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np
from numba import njit, prange

#: Neighbourhood factors below this value are skipped (the issue allows 1e-5).
SKIP_FACTOR = 1e-5
#: Lattice radius per unit gain beyond which ``exp(-l^2/G^2) < SKIP_FACTOR``.
_RADIUS_PER_GAIN = math.sqrt(math.log(1.0 / SKIP_FACTOR))
#: Distance below which a prediction is an exact match (input units).
IDW_EPS = 1e-12
#: Version of the .npz model format written by :meth:`SelfOrganizingMap.save`.
FORMAT_VERSION = 1
#: Number of strided lanes used by the blocked nearest-neighbour search.
_LANES = 8
#: Lanes of the k-NN search (fewer, longer blocks than training: its per-block loops
#: run three times per query).
_KNN_LANES = 16
_CHUNK = 2048
#: Padded map sizes up to which the dim-8 training search scans float64 directly
#: (measured faster than the float32 candidate search below about 14 x 14 nodes).
_F64_SCAN_MAX = 192
#: Unit roundoff of float32 (the candidate search).
_U32 = 2.0 ** -24
#: Largest squared norm for which the float32 candidate search is used (no overflow).
_F32_SAFE = 1e30


# ----------------------------------------------------------------------------- kernels
#
# Exactness: every winner / nearest-neighbour decision is taken on the float64 squared
# distance computed in one fixed order (_exact_sq), so results are bit-identical to a
# plain float64 scan.  For speed, a float32 copy of the prototypes is scanned first
# (half the memory traffic, twice the SIMD width); that only selects *candidates*:
# with B >= |x|^2, |w_j|^2 (float64 values), the float32 value d~_j satisfies
#   sqrt(d_j) >= sqrt(d~_j / (1 + g)) - E,   E = 8 u sqrt(B),  g = (2 dim + 2) u,
# u = 2^-24 (rounding of x, w and x - w to float32, then dim squares and sums), so every
# prototype whose float64 distance can be <= a known float64 distance D has
# d~_j <= _candidate_bound(D).  When B is too large for float32 (> 1e30) the kernels
# fall back to the plain float64 scan.

@njit(cache=True, nogil=True, inline="always")
def _exact_sq(wt, j, x):
    """Squared float64 distance between column j of wt (dim, padded M) and x, fixed order.

    dim == 8 sums the two halves separately, every other dim sums left to right (the
    order of the original kernels, kept for bit-identical results).
    """
    dim = wt.shape[0]
    if dim == 8:
        u0 = wt[0, j] - x[0]
        u1 = wt[1, j] - x[1]
        u2 = wt[2, j] - x[2]
        u3 = wt[3, j] - x[3]
        u4 = wt[4, j] - x[4]
        u5 = wt[5, j] - x[5]
        u6 = wt[6, j] - x[6]
        u7 = wt[7, j] - x[7]
        return (u0 * u0 + u1 * u1 + u2 * u2 + u3 * u3) + (u4 * u4 + u5 * u5 + u6 * u6 + u7 * u7)
    u = wt[0, j] - x[0]
    acc = u * u
    for i in range(1, dim):
        u = wt[i, j] - x[i]
        acc += u * u
    return acc


@njit(cache=True, nogil=True)
def _exact_all(wt, x, dist):
    """dist[j] = _exact_sq(wt, j, x) for every column j (same order, vectorised over j)."""
    dim, mp = wt.shape
    if dim == 8:
        w0, w1, w2, w3 = wt[0], wt[1], wt[2], wt[3]
        w4, w5, w6, w7 = wt[4], wt[5], wt[6], wt[7]
        x0, x1, x2, x3, x4, x5, x6, x7 = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7]
        for j in range(mp):
            u0 = w0[j] - x0
            u1 = w1[j] - x1
            u2 = w2[j] - x2
            u3 = w3[j] - x3
            u4 = w4[j] - x4
            u5 = w5[j] - x5
            u6 = w6[j] - x6
            u7 = w7[j] - x7
            dist[j] = ((u0 * u0 + u1 * u1 + u2 * u2 + u3 * u3)
                       + (u4 * u4 + u5 * u5 + u6 * u6 + u7 * u7))
    else:
        xi = x[0]
        for j in range(mp):
            u = wt[0, j] - xi
            dist[j] = u * u
        for i in range(1, dim):
            xi = x[i]
            for j in range(mp):
                u = wt[i, j] - xi
                dist[j] += u * u


@njit(cache=True, nogil=True, inline="always")
def _candidate_bound(d_exact, sqrt_b, dim):
    """Largest float32 distance a prototype with float64 distance <= d_exact can have."""
    err = 8.0 * _U32 * sqrt_b + 1e-38
    r = math.sqrt(d_exact * (1.0 + 1e-14)) + err
    return (1.0 + (2.0 * dim + 2.0) * _U32) * (r * r) * (1.0 + 1e-14) + 1e-37


@njit(cache=True, nogil=True, inline="always")
def _block_minima(ddi, bmi, lanes):
    """bmi[blk] = min over the lanes of ddi[lane * nb + blk] (int32 views of float32 values).

    The values are non-negative floats, whose bit patterns order like the floats, and the
    integer minimum vectorises (the float one does not without fastmath).
    """
    nb = bmi.shape[0]
    for blk in range(nb):
        bmi[blk] = ddi[blk]
    for lane in range(1, lanes):
        off = lane * nb
        for blk in range(nb):
            iv = ddi[off + blk]
            cur = bmi[blk]
            bmi[blk] = iv if iv < cur else cur


@njit(cache=True, nogil=True)
def _approx_and_blockmin(w32, x32, dd, ddi, bmi):
    """float32 squared distances dd of x32 to all columns of w32 (dim, padded M), block minima.

    Column ``j = lane * nb + blk`` belongs to block ``blk``; padding columns hold +inf.
    ``ddi`` and ``bmi`` are int32 views of dd and of the block minima: the values are
    non-negative floats, whose bit patterns order like the floats, and the integer
    minimum vectorises (the float one does not without fastmath).  Variable names are
    not reused with other types (numba would unify them to float64).
    """
    dim, mp = w32.shape
    if dim == 8:
        w0, w1, w2, w3 = w32[0], w32[1], w32[2], w32[3]
        w4, w5, w6, w7 = w32[4], w32[5], w32[6], w32[7]
        x0, x1, x2, x3 = x32[0], x32[1], x32[2], x32[3]
        x4, x5, x6, x7 = x32[4], x32[5], x32[6], x32[7]
        for j in range(mp):
            u0 = w0[j] - x0
            u1 = w1[j] - x1
            u2 = w2[j] - x2
            u3 = w3[j] - x3
            u4 = w4[j] - x4
            u5 = w5[j] - x5
            u6 = w6[j] - x6
            u7 = w7[j] - x7
            dd[j] = ((u0 * u0 + u1 * u1) + (u2 * u2 + u3 * u3)
                     + ((u4 * u4 + u5 * u5) + (u6 * u6 + u7 * u7)))
    elif dim == 5:
        w0, w1, w2, w3, w4 = w32[0], w32[1], w32[2], w32[3], w32[4]
        x0, x1, x2, x3, x4 = x32[0], x32[1], x32[2], x32[3], x32[4]
        for j in range(mp):
            u0 = w0[j] - x0
            u1 = w1[j] - x1
            u2 = w2[j] - x2
            u3 = w3[j] - x3
            u4 = w4[j] - x4
            dd[j] = (u0 * u0 + u1 * u1) + (u2 * u2 + u3 * u3) + u4 * u4
    else:
        xi = x32[0]
        for j in range(mp):
            u = w32[0, j] - xi
            dd[j] = u * u
        for i in range(1, dim):
            xi = x32[i]
            for j in range(mp):
                u = w32[i, j] - xi
                dd[j] += u * u
    _block_minima(ddi, bmi, _LANES)


@njit(cache=True, nogil=True)
def _winner(wt, w32, m, x, x32, dd, ddi, bmin, bmi, sqrt_b, dist):
    """Index of the prototype nearest to x in float64 (lowest index on ties).

    ``sqrt_b`` bounds |x| and every |w_j|; a negative value selects the plain float64
    scan (faster for small maps, needed when float32 would overflow).
    """
    dim = wt.shape[0]
    if sqrt_b < 0.0:
        _exact_all(wt, x, dist)
        best = dist[0]
        win = 0
        for j in range(1, m):
            v = dist[j]
            if v < best:
                best = v
                win = j
        return win
    for d in range(dim):
        x32[d] = x[d]
    _approx_and_blockmin(w32, x32, dd, ddi, bmi)
    nb = bmi.shape[0]
    # Integer min / select reductions over the block minima vectorise.
    lo = bmi[0]
    for blk in range(1, nb):
        iv = bmi[blk]
        lo = iv if iv < lo else lo
    blo = 0
    while bmi[blo] != lo:  # a block holding the minimum (early exit: see _argmin_nonneg)
        blo += 1
    win = m
    for lane in range(_LANES):
        j = lane * nb + blo
        if j < m and ddi[j] == lo:
            win = j
            break
    best = _exact_sq(wt, win, x)
    # float32 threshold rounded up (relative float32 rounding <= 2^-24; bound >= 1e-37).
    t32 = np.float32(_candidate_bound(best, sqrt_b, dim) * (1.0 + 4.0 * _U32))
    hits = 0
    for blk in range(nb):
        hits += 1 if bmin[blk] <= t32 else 0
    if hits == 1:
        b0, b1 = blo, blo + 1  # only the block of the float32 minimum
    else:
        b0, b1 = 0, nb
    for blk in range(b0, b1):
        if bmin[blk] <= t32:
            for lane in range(_LANES):
                j = lane * nb + blk
                if j < m and dd[j] <= t32 and j != win:
                    v = _exact_sq(wt, j, x)
                    if v < best or (v == best and j < win):
                        best = v
                        win = j
    return win


@njit(cache=True, nogil=True, inline="always")
def _approx8(w32, x, dd, j0, j1):
    """float32 squared distances dd[j] of x to the columns j0 <= j < j1 of w32 (dim 8)."""
    w0, w1, w2, w3 = w32[0], w32[1], w32[2], w32[3]
    w4, w5, w6, w7 = w32[4], w32[5], w32[6], w32[7]
    x0, x1, x2, x3 = np.float32(x[0]), np.float32(x[1]), np.float32(x[2]), np.float32(x[3])
    x4, x5, x6, x7 = np.float32(x[4]), np.float32(x[5]), np.float32(x[6]), np.float32(x[7])
    for j in range(j0, j1):
        u0 = w0[j] - x0
        u1 = w1[j] - x1
        u2 = w2[j] - x2
        u3 = w3[j] - x3
        u4 = w4[j] - x4
        u5 = w5[j] - x5
        u6 = w6[j] - x6
        u7 = w7[j] - x7
        dd[j] = ((u0 * u0 + u1 * u1) + (u2 * u2 + u3 * u3)
                 + ((u4 * u4 + u5 * u5) + (u6 * u6 + u7 * u7)))


@njit(cache=True, nogil=True, inline="always")
def _approx8x2(w32, x, xb, dd, ddb):
    """_approx8 of all columns for two samples in one pass (each column loaded once)."""
    w0, w1, w2, w3 = w32[0], w32[1], w32[2], w32[3]
    w4, w5, w6, w7 = w32[4], w32[5], w32[6], w32[7]
    x0, x1, x2, x3 = np.float32(x[0]), np.float32(x[1]), np.float32(x[2]), np.float32(x[3])
    x4, x5, x6, x7 = np.float32(x[4]), np.float32(x[5]), np.float32(x[6]), np.float32(x[7])
    y0, y1, y2, y3 = np.float32(xb[0]), np.float32(xb[1]), np.float32(xb[2]), np.float32(xb[3])
    y4, y5, y6, y7 = np.float32(xb[4]), np.float32(xb[5]), np.float32(xb[6]), np.float32(xb[7])
    for j in range(w32.shape[1]):
        a0, a1, a2, a3 = w0[j], w1[j], w2[j], w3[j]
        a4, a5, a6, a7 = w4[j], w5[j], w6[j], w7[j]
        u0 = a0 - x0
        u1 = a1 - x1
        u2 = a2 - x2
        u3 = a3 - x3
        u4 = a4 - x4
        u5 = a5 - x5
        u6 = a6 - x6
        u7 = a7 - x7
        dd[j] = ((u0 * u0 + u1 * u1) + (u2 * u2 + u3 * u3)
                 + ((u4 * u4 + u5 * u5) + (u6 * u6 + u7 * u7)))
        v0 = a0 - y0
        v1 = a1 - y1
        v2 = a2 - y2
        v3 = a3 - y3
        v4 = a4 - y4
        v5 = a5 - y5
        v6 = a6 - y6
        v7 = a7 - y7
        ddb[j] = ((v0 * v0 + v1 * v1) + (v2 * v2 + v3 * v3)
                  + ((v4 * v4 + v5 * v5) + (v6 * v6 + v7 * v7)))


@njit(cache=True, nogil=True, inline="always")
def _select8(wt, m, x, dd, ddi, bmin, bmi, sqrt_b):
    """Exact float64 winner from the float32 distances dd of x (candidate logic of _winner)."""
    _block_minima(ddi, bmi, _LANES)
    nb = bmi.shape[0]
    # From here on as in _winner: integer min / select reductions over the nb block
    # minima vectorise, the exact re-check visits only blocks that can hold a candidate.
    lo = bmi[0]
    for blk in range(1, nb):
        iv = bmi[blk]
        lo = iv if iv < lo else lo
    blo = 0
    while bmi[blo] != lo:  # a block holding the minimum (early exit: see _argmin_nonneg)
        blo += 1
    win = m
    for lane in range(_LANES):
        j = lane * nb + blo
        if j < m and ddi[j] == lo:
            win = j
            break
    best = _exact_sq(wt, win, x)
    t32 = np.float32(_candidate_bound(best, sqrt_b, 8) * (1.0 + 4.0 * _U32))
    hits = 0
    for blk in range(nb):
        hits += 1 if bmin[blk] <= t32 else 0
    if hits == 1:
        b0, b1 = blo, blo + 1  # only the block of the float32 minimum
    else:
        b0, b1 = 0, nb
    for blk in range(b0, b1):
        if bmin[blk] <= t32:
            for lane in range(_LANES):
                j = lane * nb + blk
                if j < m and dd[j] <= t32 and j != win:
                    v = _exact_sq(wt, j, x)
                    if v < best or (v == best and j < win):
                        best = v
                        win = j
    return win


@njit(cache=True, nogil=True, inline="always")
def _winner8(wt, w32, m, x, dd, ddi, bmin, bmi, sqrt_b):
    """_winner for dim == 8 and ``sqrt_b >= 0``: flat float32 scan, same exact result.

    The float32 distances dd are computed inline (about twice as fast as the generic
    :func:`_approx_and_blockmin` loop), then the block minima and the candidate logic
    of :func:`_winner` follow unchanged, so the result is the same float64 argmin with
    ties to the lowest index.
    """
    _approx8(w32, x, dd, 0, wt.shape[1])
    return _select8(wt, m, x, dd, ddi, bmin, bmi, sqrt_b)


@njit(cache=True, nogil=True, inline="always")
def _distances8(wt, x, dist, j0, j1):
    """dist[j] = _exact_sq(wt, j, x) for j0 <= j < j1, dim == 8 (same order, same values)."""
    w0, w1, w2, w3 = wt[0], wt[1], wt[2], wt[3]
    w4, w5, w6, w7 = wt[4], wt[5], wt[6], wt[7]
    x0, x1, x2, x3, x4, x5, x6, x7 = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7]
    for j in range(j0, j1):
        u0 = w0[j] - x0
        u1 = w1[j] - x1
        u2 = w2[j] - x2
        u3 = w3[j] - x3
        u4 = w4[j] - x4
        u5 = w5[j] - x5
        u6 = w6[j] - x6
        u7 = w7[j] - x7
        dist[j] = ((u0 * u0 + u1 * u1 + u2 * u2 + u3 * u3)
                   + (u4 * u4 + u5 * u5 + u6 * u6 + u7 * u7))


@njit(cache=True, nogil=True, inline="always")
def _distances8x2(wt, x, xb, dist, distb):
    """_distances8 of all columns for two samples in one pass (each column loaded once)."""
    w0, w1, w2, w3 = wt[0], wt[1], wt[2], wt[3]
    w4, w5, w6, w7 = wt[4], wt[5], wt[6], wt[7]
    x0, x1, x2, x3, x4, x5, x6, x7 = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7]
    y0, y1, y2, y3, y4, y5, y6, y7 = xb[0], xb[1], xb[2], xb[3], xb[4], xb[5], xb[6], xb[7]
    for j in range(wt.shape[1]):
        a0, a1, a2, a3 = w0[j], w1[j], w2[j], w3[j]
        a4, a5, a6, a7 = w4[j], w5[j], w6[j], w7[j]
        u0 = a0 - x0
        u1 = a1 - x1
        u2 = a2 - x2
        u3 = a3 - x3
        u4 = a4 - x4
        u5 = a5 - x5
        u6 = a6 - x6
        u7 = a7 - x7
        dist[j] = ((u0 * u0 + u1 * u1 + u2 * u2 + u3 * u3)
                   + (u4 * u4 + u5 * u5 + u6 * u6 + u7 * u7))
        v0 = a0 - y0
        v1 = a1 - y1
        v2 = a2 - y2
        v3 = a3 - y3
        v4 = a4 - y4
        v5 = a5 - y5
        v6 = a6 - y6
        v7 = a7 - y7
        distb[j] = ((v0 * v0 + v1 * v1 + v2 * v2 + v3 * v3)
                    + (v4 * v4 + v5 * v5 + v6 * v6 + v7 * v7))


@njit(cache=True, nogil=True, inline="always")
def _argmin_nonneg(dist):
    """First index of the smallest value of dist (non-negative, never -0.0, no NaN).

    Such floats' int64 bit patterns order like the values, and the integer minimum
    vectorises (the float one does not without fastmath); the first index holding it is
    then found by an early-exit loop (measured twice as fast as a vectorised select).
    """
    mp = dist.shape[0]
    di = dist.view(np.int64)
    lo = di[0]
    for j in range(1, mp):
        iv = di[j]
        lo = iv if iv < lo else lo
    for j in range(mp):
        if di[j] == lo:
            return j
    return mp


@njit(cache=True, nogil=True, inline="always")
def _winner8_f64(wt, x, dist):
    """_winner for dim == 8 by a plain float64 scan (faster on small maps), same argmin."""
    _distances8(wt, x, dist, 0, wt.shape[1])
    return _argmin_nonneg(dist)


@njit(cache=True, nogil=True)
def _row_spans(table, span):
    """span[dr] = largest dc with table[dr, dc] != 0, or -1 when the whole row is skipped."""
    n = table.shape[0]
    for dr in range(n):
        span[dr] = -1
        for dc in range(table.shape[1]):
            if table[dr, dc] != 0.0:
                span[dr] = dc
    return n


@njit(cache=True, nogil=True)
def _row_factors(table, cols, rf):
    """rf[dr, cols - 1 + dc] = table[|dr|, |dc|] (0 beyond the table), dc in -cols+1..cols-1.

    The factors of lattice row ``wr + dr`` around a winner in column ``wc`` are then the
    contiguous slice ``rf[|dr|, cols - 1 - wc : 2 cols - 1 - wc]``.
    """
    nt, tw = table.shape
    for dr in range(nt):
        for k in range(2 * cols - 1):
            dc = abs(k - (cols - 1))
            rf[dr, k] = table[dr, dc] if dc < tw else 0.0


@njit(cache=True, nogil=True, inline="always")
def _band_factors(rf, win, radius, rows, cols, ff):
    """ff[k] = factor of node j0 + k of the band around ``win``; returns (j0, band length)."""
    wr = win // cols
    off = cols - 1 - (win - wr * cols)
    r0 = max(0, wr - radius)
    r1 = min(rows - 1, wr + radius)
    n = 0
    for r in range(r0, r1 + 1):
        frow = rf[abs(r - wr)]
        for c in range(cols):
            ff[n + c] = frow[off + c]
        n += cols
    return r0 * cols, n


@njit(cache=True, nogil=True, inline="always")
def _update_run(wt, w32, keep32, x, j0, f):
    """Kohonen update w += f[k] * (x - w) of the columns j0 + k (``keep32``: w32 follows)."""
    n = f.shape[0]
    for d in range(wt.shape[0]):
        xd = x[d]
        wrow = wt[d, j0:j0 + n]
        if keep32:
            crow = w32[d, j0:j0 + n]
            for k in range(n):
                v = wrow[k] + f[k] * (xd - wrow[k])
                wrow[k] = v
                crow[k] = v
        else:
            for k in range(n):
                wrow[k] = wrow[k] + f[k] * (xd - wrow[k])


@njit(cache=True, nogil=True, inline="always")
def _move_winner(wt, w32, keep32, x, win, mu):
    """Move the winner: w_win += mu * (x - w_win), a window update with one non-zero factor."""
    for d in range(wt.shape[0]):
        v = wt[d, win] + mu * (x[d] - wt[d, win])
        wt[d, win] = v
        if keep32:
            w32[d, win] = v


@njit(cache=True, nogil=True, inline="always")
def _update_band(wt, w32, keep32, x, win, rf, radius, rows, cols, ff):
    """Kohonen update of the rows ``wr - radius .. wr + radius`` as one flat run of columns.

    ``w += f * (x - w)`` for every node of the band, with ``f = 0`` outside the
    neighbourhood: that leaves ``w`` as the reference (which updates every node) leaves
    it, and the long contiguous loops vectorise.  ``keep32``: the float32 copy follows.
    """
    j0, n = _band_factors(rf, win, radius, rows, cols, ff)
    _update_run(wt, w32, keep32, x, j0, ff[:n])


@njit(cache=True, nogil=True, inline="always")
def _update_band_next(wt, x, xn, win, rf, radius, rows, cols, ff, dist, half):
    """_update_band for dim == 8 without the float32 copy, fused with the next scan.

    While the band's prototypes are in registers, their squared distances to the next
    sample ``xn`` are accumulated dimension by dimension in _exact_sq's order (halves
    of four summed left to right, then added), so ``dist`` ends up exactly as
    _distances8(wt, xn) would leave it, for one pass over the band instead of two.
    """
    j0, n = _band_factors(rf, win, radius, rows, cols, ff)
    _distances8(wt, xn, dist, 0, j0)
    _distances8(wt, xn, dist, j0 + n, wt.shape[1])
    band = dist[j0:j0 + n]
    hb = half[:n]
    for d in range(8):
        xd = x[d]
        xnd = xn[d]
        wrow = wt[d, j0:j0 + n]
        acc = band if d < 4 else hb
        if d == 0 or d == 4:
            for k in range(n):
                v = wrow[k] + ff[k] * (xd - wrow[k])
                wrow[k] = v
                u = v - xnd
                acc[k] = u * u
        else:
            for k in range(n):
                v = wrow[k] + ff[k] * (xd - wrow[k])
                wrow[k] = v
                u = v - xnd
                acc[k] = acc[k] + u * u
    for k in range(n):
        band[k] = band[k] + hb[k]


@njit(cache=True, nogil=True, inline="always")
def _update_window(wt, w32, keep32, x, win, rf, span, radius, rows, cols):
    """Kohonen update of the non-zero factors around ``win`` only, row by row.

    Same nodes' results as :func:`_update_band` (skipped factors are exact zeros), for
    windows much narrower than the lattice.
    """
    wr = win // cols
    wc = win - wr * cols
    r0 = max(0, wr - radius)
    r1 = min(rows - 1, wr + radius)
    off = cols - 1 - wc
    for r in range(r0, r1 + 1):
        dr = abs(r - wr)
        sp = span[dr]
        if sp < 0:
            continue
        c0 = max(0, wc - sp)
        c1 = min(cols - 1, wc + sp)
        _update_run(wt, w32, keep32, x, r * cols + c0, rf[dr, off + c0:off + c1 + 1])


# Training loop structure (each choice measured A/B on the paper's workload, same bits):
# * neighbourhood epochs update whole lattice rows (the band) with a contiguous factor
#   row per row offset, f = 0 outside the neighbourhood, so the inner loops are long and
#   vectorise; narrow windows on large maps update only their non-zero factors;
# * on small maps (and wide bands of large ones) the band update also accumulates the
#   next sample's float64 distances, so one pass over the band serves both;
# * winner-only epochs move one column per sample, so two samples share one scan.
# Tried and dropped (slower on a 2-core Zen 2 VM): pruning winner-only epochs by sorted
# principal-axis projections (2x), a centred float64 dot-product scan for small maps
# (+10 %), partial-distance lower bounds seeded by each sample's last winner (+33 %),
# four samples per scan (register spills), non-inlined epoch functions (+12-20 %:
# arguments may alias, so the loops lose their vectorisation; inlining costs compile
# time instead: about 30 s on first use, then cached).

#: Fraction of the lattice rows from which a band update on a large map is fused with a
#: float64 scan (as on small maps) instead of keeping the float32 copy for its search.
_FUSED_ROWS = 0.6

#: The band update is used while its flat length (2 radius + 1) * cols is at most this
#: many times the window's node count (measured: short row loops cost more per node).
_BAND_RATIO = 1.5


@njit(cache=True, nogil=True, inline="always")
def _epoch_winner_only(wt, w32, m, X, order, mu, dd, ddi, ddb, ddbi, bmin, bmi, sqrt_b):
    """Winner-only epoch of a dim-8 map (the late ~230 of the paper's 300).

    The update is w_win += mu * (x - w_win), the window update's expression for its only
    non-zero factor.  Two samples share one scan: only the first sample's winner moves
    before the second's search, so the second sample's distances stay valid except in
    that one column, which is recomputed (same expression, same value).
    """
    n = order.shape[0]
    for s in range(0, n - 1, 2):
        x = X[order[s]]
        xb = X[order[s + 1]]
        _approx8x2(w32, x, xb, dd, ddb)
        win = _select8(wt, m, x, dd, ddi, bmin, bmi, sqrt_b)
        _move_winner(wt, w32, True, x, win, mu)
        _approx8(w32, xb, ddb, win, win + 1)
        win = _select8(wt, m, xb, ddb, ddbi, bmin, bmi, sqrt_b)
        _move_winner(wt, w32, True, xb, win, mu)
    if n % 2:
        x = X[order[n - 1]]
        win = _winner8(wt, w32, m, x, dd, ddi, bmin, bmi, sqrt_b)
        _move_winner(wt, w32, True, x, win, mu)


@njit(cache=True, nogil=True, inline="always")
def _epoch_winner_only_small(wt, w32, X, order, mu, dist, distb):
    """_epoch_winner_only for small maps: float64 scans, no float32 copy."""
    n = order.shape[0]
    s = 0
    while s + 1 < n:
        x = X[order[s]]
        xb = X[order[s + 1]]
        _distances8x2(wt, x, xb, dist, distb)
        win = _argmin_nonneg(dist)
        _move_winner(wt, w32, False, x, win, mu)
        distb[win] = _exact_sq(wt, win, xb)
        win = _argmin_nonneg(distb)
        _move_winner(wt, w32, False, xb, win, mu)
        s += 2
    if s < n:
        x = X[order[s]]
        win = _winner8_f64(wt, x, dist)
        _move_winner(wt, w32, False, x, win, mu)


@njit(cache=True, nogil=True, inline="always")
def _epoch_small8(wt, w32, X, order, rf, radius, rows, cols, ff, dist, half):
    """Neighbourhood epoch of a small dim-8 map: band updates fused with the next scan."""
    n = order.shape[0]
    x = X[order[0]]
    _distances8(wt, x, dist, 0, wt.shape[1])
    for s in range(n):
        win = _argmin_nonneg(dist)
        if s + 1 < n:
            xn = X[order[s + 1]]
            _update_band_next(wt, x, xn, win, rf, radius, rows, cols, ff, dist, half)
            x = xn
        else:
            _update_band(wt, w32, False, x, win, rf, radius, rows, cols, ff)


@njit(cache=True, nogil=True, inline="always")
def _epoch_neighbourhood(wt, w32, m, X, order, rf, span, radius, rows, cols, band,
                         keep32, sqrt_b, dd, ddi, bmin, bmi, x32, dist, ff):
    """Epoch with a neighbourhood: winner search, then the band or window update."""
    dim = wt.shape[0]
    fast8 = dim == 8 and sqrt_b >= 0.0
    small = wt.shape[1] <= _F64_SCAN_MAX
    for s in range(order.shape[0]):
        x = X[order[s]]
        if fast8 and small:
            win = _winner8_f64(wt, x, dist)
        elif fast8:
            win = _winner8(wt, w32, m, x, dd, ddi, bmin, bmi, sqrt_b)
        else:
            win = _winner(wt, w32, m, x, x32, dd, ddi, bmin, bmi, sqrt_b, dist)
        if band:
            _update_band(wt, w32, keep32, x, win, rf, radius, rows, cols, ff)
        else:
            _update_window(wt, w32, keep32, x, win, rf, span, radius, rows, cols)


@njit(cache=True, nogil=True)
def _train_epochs(wt, w32, m, X, orders, tables, tidx, rows, cols, sqrt_b):
    """Whole online training in one call: epoch e visits X[orders[e]] with tables[tidx[e]].

    wt (dim, padded M) float64 and its float32 copy w32 are updated in place (w32 only
    while a search reads it).  ``tables[t, dr, dc]`` holds ``mu * f(G, sqrt(dr^2 +
    dc^2))`` (0 where skipped).  ``sqrt_b`` bounds |x| and |w_j| (-1: beyond float32).
    """
    dim = wt.shape[0]
    mp = wt.shape[1]
    nb = mp // _LANES
    dd = np.empty(mp, np.float32)
    ddb = np.empty(mp, np.float32)
    bmin = np.empty(nb, np.float32)
    ddi = dd.view(np.int32)
    ddbi = ddb.view(np.int32)
    bmi = bmin.view(np.int32)
    dist = np.empty(mp)
    x32 = np.empty(dim, np.float32)
    small = mp <= _F64_SCAN_MAX
    fast8 = dim == 8 and sqrt_b >= 0.0
    nt = tables.shape[1]
    span = np.empty(nt, np.int64)
    rf = np.zeros((nt, 2 * cols - 1))
    ff = np.empty(rows * cols)
    half = np.empty(mp)
    # the float32 copy is read by the candidate searches only
    keep32 = sqrt_b >= 0.0 and not (dim == 8 and small)
    cur = -1
    radius = 0
    band = False
    stale32 = False
    for e in range(orders.shape[0]):
        t = tidx[e]
        table = tables[t]
        if t != cur:
            cur = t
            _row_spans(table, span)
            _row_factors(table, cols, rf)
            radius = -1
            area = 0
            for dr in range(nt):
                if span[dr] >= 0:
                    radius = dr
                    area += (1 if dr == 0 else 2) * (2 * min(span[dr], cols - 1) + 1)
            if radius >= 0:
                band = min(rows, 2 * radius + 1) * cols <= _BAND_RATIO * area
        if radius < 0:
            continue
        order = orders[e]
        if stale32:
            for d in range(dim):
                for j in range(mp):
                    w32[d, j] = wt[d, j]
            stale32 = False
        if radius == 0 and fast8 and small:
            _epoch_winner_only_small(wt, w32, X, order, table[0, 0], dist, half)
        elif radius == 0 and fast8:
            _epoch_winner_only(wt, w32, m, X, order, table[0, 0], dd, ddi, ddb, ddbi, bmin,
                               bmi, sqrt_b)
        elif fast8 and band and (small or min(rows, 2 * radius + 1) >= _FUSED_ROWS * rows):
            _epoch_small8(wt, w32, X, order, rf, radius, rows, cols, ff, dist, half)
            stale32 = not small
        else:
            _epoch_neighbourhood(wt, w32, m, X, order, rf, span, radius, rows, cols, band,
                                 keep32, sqrt_b, dd, ddi, bmin, bmi, x32, dist, ff)


# k-NN prediction uses a second float32 candidate search with fewer operations per
# prototype: dd~_j = |w_j - c|^2 + |x - c|^2 - 2 (x - c).(w_j - c), one fused multiply-add
# per dimension, in coordinates centred at a fixed point c (the middle of the prototypes'
# bounding box) so that the rounding error stays small.  With B >= |x - c|^2, |w_j - c|^2
# each of the dim + 2 terms is bounded by 4 B in magnitude and every input is rounded to
# float32 once, so |dd~_j - d_j| <= (4 (dim + 3) + 6) u B whether or not the compiler
# fuses the multiply-adds; _slack doubles that constant.  Every prototype whose float64
# distance can be <= a known float64 distance D then has dd~_j <= _threshold32(D).  (For
# training this form was measured slower than the subtract-and-square search above: the
# scan is limited by loading the prototypes, not by arithmetic, and keeping the centred
# copy and norms up to date during the neighbourhood updates costs more than it saves.)

@njit(cache=True, nogil=True, inline="always")
def _slack(dim, b):
    """Bound on |dd~_j - d_j| of the float32 search for centred squared norms <= b."""
    return (8.0 * (dim + 3.0) + 16.0) * _U32 * b * (1.0 + 1e-6) + 1e-37


@njit(cache=True, nogil=True, inline="always")
def _threshold32(d_exact, slack):
    """float32 value >= every dd~_j of a prototype with float64 distance <= d_exact."""
    return np.float32((d_exact + slack) * (1.0 + 4.0 * _U32))


# The approximate distances dd[j] = max(0, q32[j] + xx - 2 x32 . w32[:, j]) in float32:
# w32 (dim, padded M) and x32 hold centred coordinates, q32 the squared norms of the
# columns (+inf for padding columns, whose w32 are 0), xx that of x.  These are the only
# kernels compiled with contraction into fused multiply-adds; their result feeds candidate
# selection only (see the error bound above).  One function per case: a single function
# holding both loops was measured 2-5x slower (the unrolled loop lost its vectorisation).

@njit(cache=True, nogil=True, fastmath={"contract"})
def _approx_sq5(w32, q32, x32, xx, dd):
    """Approximate squared distances for dim == 5 (the d_sa inputs of prediction)."""
    a0, a1 = np.float32(-2.0) * x32[0], np.float32(-2.0) * x32[1]
    a2, a3 = np.float32(-2.0) * x32[2], np.float32(-2.0) * x32[3]
    a4 = np.float32(-2.0) * x32[4]
    for j in range(w32.shape[1]):
        v = (q32[j] + xx + a0 * w32[0, j] + a1 * w32[1, j] + a2 * w32[2, j]
             + a3 * w32[3, j] + a4 * w32[4, j])
        dd[j] = max(v, np.float32(0.0))


@njit(cache=True, nogil=True, fastmath={"contract"})
def _approx_sqn(w32, q32, x32, xx, dd):
    """Approximate squared distances for any dim, one pass per dimension."""
    dim, mp = w32.shape
    for j in range(mp):
        dd[j] = q32[j] + xx
    for i in range(dim):
        a = np.float32(-2.0) * x32[i]
        for j in range(mp):
            dd[j] = dd[j] + a * w32[i, j]
    for j in range(mp):
        dd[j] = max(dd[j], np.float32(0.0))


@njit(cache=True, nogil=True, inline="always")
def _approx_sq(w32, q32, x32, xx, dd):
    """Approximate squared distances (see above), by the specialised kernel of the dim."""
    if w32.shape[0] == 5:
        _approx_sq5(w32, q32, x32, xx, dd)
    else:
        _approx_sqn(w32, q32, x32, xx, dd)


@njit(cache=True, nogil=True, parallel=True)
def _knn_kernel(wt_in, w32, q32, centre, b_protos, m, out_t, feats, k, eps):
    """Find the k nearest columns of wt_in (n_in, padded M) for each row of feats, IDW of out_t.

    w32 / q32 are the centred float32 copy of wt_in and its squared norms (candidate
    search), ``b_protos`` the largest centred squared norm of a prototype.  Returns
    (predictions (m_f, n_out), nearest distance (m_f,)).  Rows with a non-finite feature
    give NaN.  Ties go to the lowest prototype index.
    """
    n_in, mp = wt_in.shape
    n_out = out_t.shape[0]
    nb = mp // _KNN_LANES
    nf = feats.shape[0]
    pred = np.empty((nf, n_out))
    near = np.empty(nf)
    n_chunks = (nf + _CHUNK - 1) // _CHUNK
    for ch in prange(n_chunks):
        dd = np.empty(mp, np.float32)
        bmin = np.empty(nb, np.float32)
        ddi = dd.view(np.int32)
        bmi = bmin.view(np.int32)
        x32 = np.empty(n_in, np.float32)
        ad = np.empty(k, np.float32)
        ai = np.empty(k, np.int64)
        bd = np.empty(k)
        bi = np.empty(k, np.int64)
        for q in range(ch * _CHUNK, min(nf, (ch + 1) * _CHUNK)):
            f = feats[q]
            ok = True
            ff = 0.0
            for d in range(n_in):      # validity, centred float32 copy and its norm
                if not np.isfinite(f[d]):
                    ok = False
                u = f[d] - centre[d]
                x32[d] = u
                ff += u * u
            if not ok:
                near[q] = np.nan
                for o in range(n_out):
                    pred[q, o] = np.nan
                continue
            for t in range(k):
                bd[t] = np.inf
                bi[t] = mp
            bb = max(ff, b_protos)
            if not bb <= _F32_SAFE:
                thr = np.inf  # float32 would overflow: plain float64 scan of all columns
            else:
                slack = _slack(n_in, bb)
                _approx_sq(w32, q32, x32, np.float32(ff), dd)
                _block_minima(ddi, bmi, _KNN_LANES)
                # k provisional neighbours from the float32 values (the k-th smallest
                # block minimum >= the k-th smallest value), then their exact distances
                # bound the search.
                tau = np.float32(np.inf)
                if nb >= k:
                    for t in range(k):
                        ad[t] = np.inf
                    for b in range(nb):
                        v = bmin[b]
                        if v < ad[k - 1]:
                            t = k - 1
                            while t > 0 and ad[t - 1] > v:
                                ad[t] = ad[t - 1]
                                t -= 1
                            ad[t] = v
                    tau = ad[k - 1]
                for t in range(k):
                    ad[t] = np.inf
                    ai[t] = mp
                for b in range(nb):
                    if bmin[b] <= tau:
                        for lane in range(_KNN_LANES):
                            j = lane * nb + b
                            v = dd[j]
                            if j < m and v < ad[k - 1]:
                                t = k - 1
                                while t > 0 and ad[t - 1] > v:
                                    ad[t] = ad[t - 1]
                                    ai[t] = ai[t - 1]
                                    t -= 1
                                ad[t] = v
                                ai[t] = j
                dk = 0.0
                for t in range(k):
                    if ai[t] < m:
                        v = _exact_sq(wt_in, ai[t], f)
                        dk = v if v > dk else dk
                    else:
                        dk = np.inf
                thr = np.inf if dk == np.inf else _threshold32(dk, slack)
            for b in range(nb):
                if thr == np.inf or bmin[b] <= thr:
                    for lane in range(_KNN_LANES):
                        j = lane * nb + b
                        if j >= m or (thr != np.inf and dd[j] > thr):
                            continue
                        v = _exact_sq(wt_in, j, f)
                        if v < bd[k - 1] or (v == bd[k - 1] and j < bi[k - 1]):
                            t = k - 1
                            while t > 0 and (bd[t - 1] > v or (bd[t - 1] == v and bi[t - 1] > j)):
                                bd[t] = bd[t - 1]
                                bi[t] = bi[t - 1]
                                t -= 1
                            bd[t] = v
                            bi[t] = j
            d0 = math.sqrt(bd[0])
            near[q] = d0
            if d0 <= eps:
                for o in range(n_out):
                    pred[q, o] = out_t[o, bi[0]]
                continue
            wsum = 0.0
            for o in range(n_out):
                pred[q, o] = 0.0
            for t in range(k):
                w = 1.0 / (math.sqrt(bd[t]) + eps)
                wsum += w
                j = bi[t]
                for o in range(n_out):
                    pred[q, o] += w * out_t[o, j]
            for o in range(n_out):
                pred[q, o] /= wsum
    return pred, near

# ----------------------------------------------------------------------------- helpers


def _padded_columns(values: np.ndarray, fill: float, lanes: int = _LANES) -> np.ndarray:
    """(M, n) -> (n, lanes * ceil(M / lanes)) C-contiguous float64, padding columns = fill."""
    m, n = values.shape
    mp = lanes * max(1, -(-m // lanes))
    out = np.full((n, mp), fill, dtype=np.float64)
    out[:, :m] = values.T
    return out


def _norm_bound(*arrays: np.ndarray) -> float:
    """Square root of the largest squared row norm of the (n, d) arrays (-1: float32 overflow).

    -1 makes the kernels skip the float32 candidate search (plain float64 scan).
    """
    b = max(float(np.max(np.einsum("ij,ij->i", a, a))) for a in arrays)
    return math.sqrt(b) if b <= _F32_SAFE else -1.0


def _search_frame(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre c of the float32 search and bound B >= |p - c|^2 over the rows of points.

    c is the middle of the rows' bounding box; B is inf when float32 would overflow (the
    kernel then scans in float64 only).
    """
    centre = np.ascontiguousarray(0.5 * points.min(axis=0) + 0.5 * points.max(axis=0))
    u = points - centre
    b = float(np.max(np.einsum("ij,ij->i", u, u)))
    return centre, b if b <= _F32_SAFE else math.inf


def _float32_copy(wt: np.ndarray, m: int, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centred float32 copy of the first m columns of wt (padding 0) and squared norms (+inf)."""
    dim, mp = wt.shape
    u = wt[:, :m] - centre[:, None]
    w32 = np.zeros((dim, mp), dtype=np.float32)
    w32[:, :m] = u
    q32 = np.full(mp, np.inf, dtype=np.float32)
    q32[:m] = np.einsum("ij,ij->j", u, u)
    return w32, q32


def _resolve_inputs(dim: int, inputs: slice) -> tuple[np.ndarray, np.ndarray]:
    """Return the input and output dimension indices selected by the slice ``inputs``."""
    if not isinstance(inputs, slice):
        raise ValueError(f"inputs must be a slice, got {type(inputs).__name__}")
    idx_in = np.arange(dim)[inputs]
    if idx_in.size == 0 or idx_in.size >= dim:
        raise ValueError(
            f"inputs={inputs} selects {idx_in.size} of {dim} dimensions; "
            "it must leave at least one input and one output dimension")
    idx_out = np.setdiff1d(np.arange(dim), idx_in)
    return idx_in, idx_out


def knn_predict(prototypes: np.ndarray, F: np.ndarray, k: int = 3,
                inputs: slice = slice(0, 5),
                return_distance: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Predict the non-input dimensions of F from the k nearest prototypes.

    prototypes: (M, dim) array; F: (m, n_in) features in the ``inputs`` dimensions of the
    prototypes (for descriptors, d_sa = s1 s2 s3 a1 a2).  The k prototypes nearest in
    input space (Euclidean, ties to the lowest index; k is capped at M) are averaged with
    weights ``1 / (d + IDW_EPS)``; when the nearest distance is ``<= IDW_EPS`` that
    prototype's outputs are returned exactly.  Returns (m, dim - n_in) predictions (for
    descriptors: c1 [W], c2 [m/s], c3 [rad^2]) and, with ``return_distance``, the (m,)
    distance to the nearest prototype in input space (a novelty measure).  Rows of F with
    NaN/inf give NaN predictions and NaN distance.
    """
    protos = np.asarray(prototypes, dtype=np.float64)
    if protos.ndim != 2 or protos.shape[0] < 1:
        raise ValueError(f"prototypes must be a non-empty (M, dim) array, got {protos.shape}")
    if not np.all(np.isfinite(protos)):
        raise ValueError("prototypes contain NaN or inf")
    dim = protos.shape[1]
    idx_in, idx_out = _resolve_inputs(dim, inputs)
    feats = np.asarray(F, dtype=np.float64)
    if feats.ndim == 1:
        feats = feats[None, :]
    if feats.ndim != 2 or feats.shape[1] != idx_in.size:
        raise ValueError(
            f"F must have shape (m, {idx_in.size}) for inputs={inputs}, got {feats.shape}")
    if isinstance(k, bool) or int(k) != k or k < 1:
        raise ValueError(f"k must be a positive integer, got {k!r}")
    m_protos = protos.shape[0]
    k = min(int(k), m_protos)
    p_in = protos[:, idx_in]
    wt_in = _padded_columns(p_in, np.inf, _KNN_LANES)
    out_t = _padded_columns(protos[:, idx_out], 0.0, _KNN_LANES)
    centre, b_protos = _search_frame(p_in)
    if b_protos == math.inf:  # beyond float32: the kernel scans in float64 only
        w32 = np.zeros(wt_in.shape, dtype=np.float32)
        q32 = np.full(wt_in.shape[1], np.inf, dtype=np.float32)
    else:
        w32, q32 = _float32_copy(wt_in, m_protos, centre)
    pred, near = _knn_kernel(wt_in, w32, q32, centre, b_protos, m_protos, out_t,
                             np.ascontiguousarray(feats), k, IDW_EPS)
    if return_distance:
        return pred, near
    return pred


def neighbourhood_table(gain: float, learning_rate: float, rows: int, cols: int) -> np.ndarray:
    """``mu * exp(-(dr^2 + dc^2) / G^2)`` for lattice offsets within the update window.

    The window radius is ``min(max(rows, cols) - 1, floor(G * sqrt(ln 1e5)))``; factors
    below :data:`SKIP_FACTOR` are set to 0 (skipped).  ``G = 0`` updates the winner only.
    """
    if gain <= 0.0:
        return np.array([[learning_rate]], dtype=np.float64)
    radius = int(min(max(rows, cols) - 1, math.floor(gain * _RADIUS_PER_GAIN)))
    off = np.arange(radius + 1, dtype=np.float64)
    l2 = off[:, None] ** 2 + off[None, :] ** 2
    f = np.exp(-l2 / (gain * gain))
    f[f < SKIP_FACTOR] = 0.0
    return np.ascontiguousarray(learning_rate * f)


def _check_samples(X: np.ndarray, dim: int, what: str) -> np.ndarray:
    arr = np.asarray(X, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise ValueError(f"{what}: expected samples of shape (n, {dim}) or ({dim},), "
                         f"got {np.shape(X)}")
    if arr.shape[0] == 0:
        raise ValueError(f"{what}: no samples given")
    bad = ~np.all(np.isfinite(arr), axis=1)
    if bad.any():
        rows = np.flatnonzero(bad)
        raise ValueError(f"{what}: {rows.size} sample row(s) contain NaN or inf "
                         f"(first at row {rows[0]}); remove them before training")
    return np.ascontiguousarray(arr)


class ModelFileError(ValueError):
    """A saved SOM file is missing, truncated, corrupted, of another version or shape."""


_HYPER_FLOAT = ("gain", "learning_rate", "gain_decay", "gain_floor", "converged_learning_rate")


class SelfOrganizingMap:
    """Online Kohonen SOM on a rows x cols lattice of dim-D prototypes (see module doc)."""

    def __init__(self, rows: int = 10, cols: int = 10, dim: int = 8, gain: float = 10.0,
                 learning_rate: float = 0.99, gain_decay: float = 0.05,
                 seed: int | None = 0, gain_floor: float = 0.5,
                 converged_learning_rate: float = 0.1) -> None:
        for name, val in (("rows", rows), ("cols", cols), ("dim", dim)):
            if isinstance(val, bool) or int(val) != val or val < 1:
                raise ValueError(f"{name} must be a positive integer, got {val!r}")
        if not (gain > 0.0 and math.isfinite(gain)):
            raise ValueError(f"gain must be > 0, got {gain!r}")
        if not 0.0 < learning_rate <= 1.0:
            raise ValueError(f"learning_rate must be in (0, 1], got {learning_rate!r}")
        if not 0.0 <= gain_decay < 1.0:
            raise ValueError(f"gain_decay must be in [0, 1), got {gain_decay!r}")
        if not (gain_floor >= 0.0 and math.isfinite(gain_floor)):
            raise ValueError(f"gain_floor must be >= 0, got {gain_floor!r}")
        if not 0.0 < converged_learning_rate <= 1.0:
            raise ValueError("converged_learning_rate must be in (0, 1], "
                             f"got {converged_learning_rate!r}")
        if seed is not None and (isinstance(seed, bool) or int(seed) != seed or seed < 0):
            raise ValueError(f"seed must be a non-negative integer or None, got {seed!r}")
        self.rows = int(rows)
        self.cols = int(cols)
        self.dim = int(dim)
        self.gain = float(gain)
        self.learning_rate = float(learning_rate)
        self.gain_decay = float(gain_decay)
        self.seed = None if seed is None else int(seed)
        self.gain_floor = float(gain_floor)
        self.converged_learning_rate = float(converged_learning_rate)
        self._wt: np.ndarray | None = None
        self._rng = np.random.default_rng(self.seed)
        self.gain_ = self.gain
        self.n_epochs_ = 0
        self.n_samples_seen_ = 0
        self.epoch_size_ = self.rows * self.cols
        self.epoch_pos_ = 0

    # ------------------------------------------------------------------ properties
    @property
    def n_prototypes(self) -> int:
        """Number of lattice nodes, rows * cols."""
        return self.rows * self.cols

    @property
    def is_fitted(self) -> bool:
        """True once the prototypes exist (after fit, partial_fit, from_prototypes, load)."""
        return self._wt is not None

    @property
    def prototypes(self) -> np.ndarray:
        """(rows*cols, dim) copy of the prototypes, row-major lattice order."""
        self._require_fitted("prototypes")
        return self._wt[:, :self.n_prototypes].T.copy()

    @property
    def prototype_grid(self) -> np.ndarray:
        """(rows, cols, dim) copy of the prototypes (the shape sent over ROS)."""
        return self.prototypes.reshape(self.rows, self.cols, self.dim)

    def _require_fitted(self, what: str) -> None:
        if self._wt is None:
            raise ValueError(f"{what}: the SOM is not fitted yet; call fit or partial_fit")

    def _set_prototypes(self, protos: np.ndarray) -> None:
        self._wt = _padded_columns(np.asarray(protos, dtype=np.float64), np.inf)

    # ------------------------------------------------------------------ training
    def fit(self, X: np.ndarray, epochs: int = 300) -> SelfOrganizingMap:
        """Train from scratch on X (n, dim) for ``epochs`` epochs of the paper schedule.

        Re-seeds the generator from ``seed``, initialises the prototypes from random
        samples, and leaves ``gain_ = gain * (1 - gain_decay)**epochs``.
        """
        if isinstance(epochs, bool) or int(epochs) != epochs or epochs < 0:
            raise ValueError(f"epochs must be a non-negative integer, got {epochs!r}")
        X = _check_samples(X, self.dim, "fit")
        n = X.shape[0]
        self._rng = np.random.default_rng(self.seed)
        init = self._rng.choice(n, size=self.n_prototypes, replace=n < self.n_prototypes)
        self._set_prototypes(X[init])
        epochs = int(epochs)
        orders = np.empty((epochs, n), dtype=np.int64)
        for e in range(epochs):
            orders[e] = self._rng.permutation(n)
        gain = self.gain
        tables = [np.array([[self.learning_rate]])]  # winner-only (radius 0) epochs
        tidx = np.zeros(epochs, dtype=np.int64)
        for e in range(epochs):
            if min(max(self.rows, self.cols) - 1, math.floor(gain * _RADIUS_PER_GAIN)) > 0:
                tidx[e] = len(tables)
                tables.append(neighbourhood_table(gain, self.learning_rate, self.rows,
                                                  self.cols))
            gain *= 1.0 - self.gain_decay
        if epochs:
            self._train(X, orders, tables, tidx, _norm_bound(X, X[init]))
        self.gain_ = gain
        self.n_epochs_ = int(epochs)
        self.n_samples_seen_ = n * int(epochs)
        self.epoch_size_ = n
        self.epoch_pos_ = 0
        return self

    def _train(self, X: np.ndarray, orders: np.ndarray, tables: list[np.ndarray],
               tidx: np.ndarray, sqrt_b: float) -> None:
        """Run the training kernel: epoch e visits X[orders[e]] with tables[tidx[e]]."""
        size = max(t.shape[0] for t in tables)
        packed = np.zeros((len(tables), size, size))
        for i, t in enumerate(tables):
            packed[i, :t.shape[0], :t.shape[1]] = t
        w32 = self._wt.astype(np.float32)
        _train_epochs(self._wt, w32, self.n_prototypes, X, orders, packed, tidx,
                      self.rows, self.cols, sqrt_b)

    def partial_fit(self, X: np.ndarray) -> SelfOrganizingMap:
        """Continue training with one (dim,) sample or an (n, dim) sequence, in order.

        See the module docstring for the incremental schedule and the initialisation of
        an unfitted model.
        """
        X = _check_samples(X, self.dim, "partial_fit")
        if self._wt is None:
            x0 = X[0]
            jitter = self._rng.normal(size=(self.n_prototypes, self.dim))
            self._set_prototypes(x0 + jitter * (1e-3 * np.abs(x0) + 1e-6))
        pos = 0
        n = X.shape[0]
        sqrt_b = _norm_bound(X, self.prototypes)
        while pos < n:
            take = min(n - pos, self.epoch_size_ - self.epoch_pos_)
            converged = self.gain_ <= self.gain_floor
            if converged:
                table = neighbourhood_table(self.gain_floor, self.converged_learning_rate,
                                            self.rows, self.cols)
            else:
                table = neighbourhood_table(self.gain_, self.learning_rate,
                                            self.rows, self.cols)
            self._train(X[pos:pos + take], np.arange(take, dtype=np.int64)[None, :],
                        [table], np.zeros(1, dtype=np.int64), sqrt_b)
            pos += take
            self.epoch_pos_ += take
            self.n_samples_seen_ += take
            if self.epoch_pos_ >= self.epoch_size_:
                self.epoch_pos_ = 0
                self.n_epochs_ += 1
                self.gain_ *= 1.0 - self.gain_decay
        return self

    # ------------------------------------------------------------------ prediction
    def predict(self, F: np.ndarray, k: int = 3, inputs: slice = slice(0, 5),
                return_distance: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Predict the non-input dimensions (costs) for features F (m, n_in); see knn_predict."""
        self._require_fitted("predict")
        return knn_predict(self.prototypes, F, k=k, inputs=inputs,
                           return_distance=return_distance)

    def winners(self, X: np.ndarray) -> np.ndarray:
        """(n,) index of the best matching prototype of each sample (all dimensions)."""
        self._require_fitted("winners")
        return self._two_nearest(X, "winners")[0]

    def _two_nearest(self, X: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray,
                                                                np.ndarray]:
        X = _check_samples(X, self.dim, what)
        P = self.prototypes
        out = np.empty((X.shape[0], 2), dtype=np.int64)
        dmin = np.empty(X.shape[0])
        for start in range(0, X.shape[0], 4096):
            xs = X[start:start + 4096]
            d2 = (np.sum(xs * xs, axis=1)[:, None] - 2.0 * xs @ P.T
                  + np.sum(P * P, axis=1)[None, :])
            d2 = np.maximum(d2, 0.0)
            if P.shape[0] > 1:
                part = np.argsort(d2, axis=1, kind="stable")[:, :2]
            else:
                part = np.zeros((xs.shape[0], 2), dtype=np.int64)
            out[start:start + xs.shape[0]] = part
            dmin[start:start + xs.shape[0]] = np.sqrt(
                np.sum((xs - P[part[:, 0]]) ** 2, axis=1))
        return out[:, 0], out[:, 1], dmin

    def quantization_error(self, X: np.ndarray) -> float:
        """Mean Euclidean distance from each sample to its best matching prototype."""
        self._require_fitted("quantization_error")
        return float(np.mean(self._two_nearest(X, "quantization_error")[2]))

    def topographic_error(self, X: np.ndarray) -> float:
        """Fraction of samples whose two nearest prototypes are not 8-neighbours on the lattice."""
        self._require_fitted("topographic_error")
        if self.n_prototypes < 2:
            return 0.0
        first, second, _ = self._two_nearest(X, "topographic_error")
        dr = np.abs(first // self.cols - second // self.cols)
        dc = np.abs(first % self.cols - second % self.cols)
        return float(np.mean(np.maximum(dr, dc) > 1))

    def umatrix(self) -> np.ndarray:
        """(rows, cols) U-matrix: mean distance of each prototype to its 4-neighbours.

        Ultsch's U-matrix, compact variant: the height of node (r, c) is the mean
        Euclidean distance (all dim dimensions) between its prototype and those of its
        up/down/left/right lattice neighbours (2 or 3 at the border and corners).
        """
        self._require_fitted("umatrix")
        g = self.prototype_grid
        total = np.zeros((self.rows, self.cols))
        count = np.zeros((self.rows, self.cols))
        dv = np.linalg.norm(g[1:] - g[:-1], axis=2)
        dh = np.linalg.norm(g[:, 1:] - g[:, :-1], axis=2)
        total[1:] += dv
        total[:-1] += dv
        count[1:] += 1
        count[:-1] += 1
        total[:, 1:] += dh
        total[:, :-1] += dh
        count[:, 1:] += 1
        count[:, :-1] += 1
        return np.divide(total, count, out=np.zeros_like(total), where=count > 0)

    # ------------------------------------------------------------------ construction
    def _hyper(self) -> dict:
        return {"rows": self.rows, "cols": self.cols, "dim": self.dim, "gain": self.gain,
                "learning_rate": self.learning_rate, "gain_decay": self.gain_decay,
                "seed": self.seed, "gain_floor": self.gain_floor,
                "converged_learning_rate": self.converged_learning_rate}

    @classmethod
    def from_prototypes(cls, prototypes: np.ndarray, current_gain: float | None = None,
                        **hyper) -> SelfOrganizingMap:
        """Build a fitted model from (rows, cols, dim) prototypes (e.g. received over ROS).

        ``hyper`` are constructor arguments (rows/cols/dim come from the shape).  The
        schedule is taken as converged (``gain_ = 0``) unless ``current_gain`` is given,
        so a later partial_fit uses the converged regime instead of restarting at G0.
        """
        protos = np.asarray(prototypes, dtype=np.float64)
        if protos.ndim != 3 or min(protos.shape) < 1:
            raise ValueError(f"prototypes must be a (rows, cols, dim) array, got {protos.shape}")
        if not np.all(np.isfinite(protos)):
            raise ValueError("prototypes contain NaN or inf")
        rows, cols, dim = protos.shape
        for key, val in (("rows", rows), ("cols", cols), ("dim", dim)):
            if key in hyper and hyper.pop(key) != val:
                raise ValueError(f"{key} argument disagrees with prototypes shape {protos.shape}")
        som = cls(rows=rows, cols=cols, dim=dim, **hyper)
        som._set_prototypes(protos.reshape(rows * cols, dim))
        som.gain_ = 0.0 if current_gain is None else float(current_gain)
        return som

    # ------------------------------------------------------------------ persistence
    def _state_arrays(self) -> dict[str, np.ndarray]:
        self._require_fitted("save")
        st = self._rng.bit_generator.state
        if st["bit_generator"] != "PCG64":
            raise ValueError("only the default PCG64 generator can be saved")
        mask = (1 << 64) - 1
        s, inc = st["state"]["state"], st["state"]["inc"]
        rng_words = np.array([s >> 64, s & mask, inc >> 64, inc & mask,
                              st["has_uint32"], st["uinteger"]], dtype=np.uint64)
        arrays = {
            "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
            "prototypes": self.prototype_grid,
            "lattice": np.array([self.rows, self.cols, self.dim], dtype=np.int64),
            "seed": np.array(-1 if self.seed is None else self.seed, dtype=np.int64),
            "gain_state": np.array(self.gain_, dtype=np.float64),
            "counters": np.array([self.n_epochs_, self.n_samples_seen_, self.epoch_size_,
                                  self.epoch_pos_], dtype=np.int64),
            "rng_state": rng_words,
        }
        for name in _HYPER_FLOAT:
            arrays[name] = np.array(getattr(self, name), dtype=np.float64)
        return arrays

    @staticmethod
    def _checksum(arrays: dict[str, np.ndarray]) -> np.ndarray:
        h = hashlib.sha256()
        for key in sorted(arrays):
            if key == "checksum":
                continue
            a = np.ascontiguousarray(arrays[key])
            h.update(key.encode())
            h.update(str(a.dtype.str).encode())
            h.update(str(a.shape).encode())
            h.update(a.tobytes())
        return np.frombuffer(h.digest(), dtype=np.uint8).copy()

    def save(self, path: str | os.PathLike) -> Path:
        """Write the model to one .npz atomically (temp file + fsync + rename); return path."""
        path = Path(path)
        arrays = self._state_arrays()
        arrays["checksum"] = self._checksum(arrays)
        directory = path.parent if str(path.parent) else Path(".")
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez(fh, **arrays)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
        try:
            dfd = os.open(directory, os.O_RDONLY)
        except OSError:
            return path
        try:
            os.fsync(dfd)
        except OSError:
            pass
        finally:
            os.close(dfd)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> SelfOrganizingMap:
        """Read a model written by save; raise ModelFileError naming the file on any defect."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {key: data[key] for key in data.files}
        except FileNotFoundError:
            raise ModelFileError(f"{path}: SOM model file not found") from None
        except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
            raise ModelFileError(f"{path}: not a readable SOM model file "
                                 f"(truncated or corrupted?): {exc}") from exc
        required = ("format_version", "prototypes", "lattice", "seed", "gain_state",
                    "counters", "rng_state", "checksum") + _HYPER_FLOAT
        missing = [key for key in required if key not in arrays]
        if missing:
            raise ModelFileError(f"{path}: not a SOM model file (missing {', '.join(missing)})")
        version = int(arrays["format_version"])
        if version != FORMAT_VERSION:
            raise ModelFileError(f"{path}: model format version {version}, this code reads "
                                 f"version {FORMAT_VERSION}")
        if not np.array_equal(arrays["checksum"], cls._checksum(arrays)):
            raise ModelFileError(f"{path}: checksum mismatch, the file is corrupted")
        lattice = arrays["lattice"]
        protos = arrays["prototypes"]
        if lattice.shape != (3,) or protos.ndim != 3 or tuple(protos.shape) != tuple(lattice):
            raise ModelFileError(f"{path}: prototypes shape {protos.shape} does not match "
                                 f"lattice {tuple(lattice)}")
        if arrays["counters"].shape != (4,) or arrays["rng_state"].shape != (6,):
            raise ModelFileError(f"{path}: schedule state has the wrong shape")
        seed = int(arrays["seed"])
        hyper = {name: float(arrays[name]) for name in _HYPER_FLOAT}
        try:
            som = cls.from_prototypes(protos, current_gain=float(arrays["gain_state"]),
                                      seed=None if seed < 0 else seed, **hyper)
        except ValueError as exc:
            raise ModelFileError(f"{path}: invalid model contents: {exc}") from exc
        som.n_epochs_, som.n_samples_seen_, som.epoch_size_, som.epoch_pos_ = (
            int(v) for v in arrays["counters"])
        w = [int(v) for v in arrays["rng_state"]]
        som._rng.bit_generator.state = {
            "bit_generator": "PCG64",
            "state": {"state": (w[0] << 64) | w[1], "inc": (w[2] << 64) | w[3]},
            "has_uint32": w[4], "uinteger": w[5]}
        return som
