"""Winner search of SOM training: the exact float64 argmin, found fast (numba kernels).

A float32 scan selects candidates, the float64 squared distance in one fixed order
(:func:`exact_sq`) decides, so winners are bit-identical to a plain float64 scan.
Prototypes are stored transposed and padded (``wt`` (dim, padded M)).  docs/design/som.md.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Number of strided lanes used by the blocked nearest-neighbour search.
LANES = 8
#: Padded map sizes up to which the dim-8 training search scans float64 directly
#: (measured faster than the float32 candidate search below about 14 x 14 nodes).
F64_SCAN_MAX = 192
#: Unit roundoff of float32 (the candidate search).
U32 = 2.0**-24
#: Largest squared norm for which the float32 candidate search is used (no overflow).
F32_SAFE = 1e30


@njit(cache=True, nogil=True, inline='always')
def exact_sq(wt, j, x):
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
def exact_all(wt, x, dist):
    """dist[j] = exact_sq(wt, j, x) for every column j (same order, vectorised over j)."""
    dim, mp = wt.shape
    if dim == 8:
        distances8(wt, x, dist, 0, mp)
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


@njit(cache=True, nogil=True, inline='always')
def candidate_bound(d_exact, sqrt_b, dim):
    """Largest float32 distance a prototype with float64 distance <= d_exact can have."""
    err = 8.0 * U32 * sqrt_b + 1e-38
    r = math.sqrt(d_exact * (1.0 + 1e-14)) + err
    return (1.0 + (2.0 * dim + 2.0) * U32) * (r * r) * (1.0 + 1e-14) + 1e-37


@njit(cache=True, nogil=True, inline='always')
def block_minima(ddi, bmi, lanes):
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
def approx_all(w32, x32, dd):
    """float32 squared distances dd of x32 to all columns of w32 (dim, padded M).

    Padding columns hold +inf.  Variable names are not reused with other types (numba
    would unify them to float64).
    """
    dim, mp = w32.shape
    if dim == 8:
        approx8(w32, x32, dd, 0, mp)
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


@njit(cache=True, nogil=True)
def winner(wt, w32, m, x, x32, dd, ddi, bmin, bmi, sqrt_b, dist):
    """Index of the prototype nearest to x in float64 (lowest index on ties).

    ``sqrt_b`` bounds |x| and every |w_j|; a negative value selects the plain float64
    scan (faster for small maps, needed when float32 would overflow).
    """
    dim = wt.shape[0]
    if sqrt_b < 0.0:
        exact_all(wt, x, dist)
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
    approx_all(w32, x32, dd)
    return select(wt, m, x, dd, ddi, bmin, bmi, sqrt_b)


@njit(cache=True, nogil=True, inline='always')
def approx8(w32, x, dd, j0, j1):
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
        dd[j] = (
            (u0 * u0 + u1 * u1) + (u2 * u2 + u3 * u3) + ((u4 * u4 + u5 * u5) + (u6 * u6 + u7 * u7))
        )


@njit(cache=True, nogil=True, inline='always')
def approx8x2(w32, x, xb, dd, ddb):
    """approx8 of all columns for two samples in one pass (each column loaded once)."""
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
        dd[j] = (
            (u0 * u0 + u1 * u1) + (u2 * u2 + u3 * u3) + ((u4 * u4 + u5 * u5) + (u6 * u6 + u7 * u7))
        )
        v0 = a0 - y0
        v1 = a1 - y1
        v2 = a2 - y2
        v3 = a3 - y3
        v4 = a4 - y4
        v5 = a5 - y5
        v6 = a6 - y6
        v7 = a7 - y7
        ddb[j] = (
            (v0 * v0 + v1 * v1) + (v2 * v2 + v3 * v3) + ((v4 * v4 + v5 * v5) + (v6 * v6 + v7 * v7))
        )


@njit(cache=True, nogil=True, inline='always')
def select(wt, m, x, dd, ddi, bmin, bmi, sqrt_b):
    """Exact float64 winner (lowest index on ties) from the float32 distances dd of x.

    Column ``j = lane * nb + blk`` belongs to block ``blk``; ``ddi`` and ``bmi`` are int32
    views of dd and of the block minima ``bmin``.  Integer min / select reductions over
    the nb block minima vectorise; the exact float64 re-check visits only the blocks that
    can hold a candidate (``candidate_bound``).
    """
    block_minima(ddi, bmi, LANES)
    nb = bmi.shape[0]
    lo = bmi[0]
    for blk in range(1, nb):
        iv = bmi[blk]
        lo = iv if iv < lo else lo
    blo = 0
    while bmi[blo] != lo:  # a block holding the minimum (early exit: see argmin_nonneg)
        blo += 1
    win = m
    for lane in range(LANES):
        j = lane * nb + blo
        if j < m and ddi[j] == lo:
            win = j
            break
    best = exact_sq(wt, win, x)
    # float32 threshold rounded up (relative float32 rounding <= 2^-24; bound >= 1e-37).
    t32 = np.float32(candidate_bound(best, sqrt_b, wt.shape[0]) * (1.0 + 4.0 * U32))
    hits = 0
    for blk in range(nb):
        hits += 1 if bmin[blk] <= t32 else 0
    if hits == 1:
        b0, b1 = blo, blo + 1  # only the block of the float32 minimum
    else:
        b0, b1 = 0, nb
    for blk in range(b0, b1):
        if bmin[blk] <= t32:
            for lane in range(LANES):
                j = lane * nb + blk
                if j < m and dd[j] <= t32 and j != win:
                    v = exact_sq(wt, j, x)
                    if v < best or (v == best and j < win):
                        best = v
                        win = j
    return win


@njit(cache=True, nogil=True, inline='always')
def winner8(wt, w32, m, x, dd, ddi, bmin, bmi, sqrt_b):
    """Winner for dim == 8 and ``sqrt_b >= 0``: flat float32 scan, same exact result.

    The float32 distances dd are computed inline (about twice as fast as the generic
    :func:`approx_all` loop), then :func:`select` as in :func:`winner`, so the result is
    the same float64 argmin with ties to the lowest index.
    """
    approx8(w32, x, dd, 0, wt.shape[1])
    return select(wt, m, x, dd, ddi, bmin, bmi, sqrt_b)


@njit(cache=True, nogil=True, inline='always')
def distances8(wt, x, dist, j0, j1):
    """dist[j] = exact_sq(wt, j, x) for j0 <= j < j1, dim == 8 (same order, same values)."""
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
        dist[j] = (u0 * u0 + u1 * u1 + u2 * u2 + u3 * u3) + (u4 * u4 + u5 * u5 + u6 * u6 + u7 * u7)


@njit(cache=True, nogil=True, inline='always')
def distances8x2(wt, x, xb, dist, distb):
    """distances8 of all columns for two samples in one pass (each column loaded once)."""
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
        dist[j] = (u0 * u0 + u1 * u1 + u2 * u2 + u3 * u3) + (u4 * u4 + u5 * u5 + u6 * u6 + u7 * u7)
        v0 = a0 - y0
        v1 = a1 - y1
        v2 = a2 - y2
        v3 = a3 - y3
        v4 = a4 - y4
        v5 = a5 - y5
        v6 = a6 - y6
        v7 = a7 - y7
        distb[j] = (v0 * v0 + v1 * v1 + v2 * v2 + v3 * v3) + (
            v4 * v4 + v5 * v5 + v6 * v6 + v7 * v7
        )


@njit(cache=True, nogil=True, inline='always')
def argmin_nonneg(dist):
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


@njit(cache=True, nogil=True, inline='always')
def winner8_f64(wt, x, dist):
    """Winner for dim == 8 by a plain float64 scan (faster on small maps), same argmin."""
    distances8(wt, x, dist, 0, wt.shape[1])
    return argmin_nonneg(dist)
