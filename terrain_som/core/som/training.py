"""The SOM training loop: epochs of winner search and Kohonen updates (numba).

:func:`train_epochs` runs a whole :meth:`SelfOrganizingMap.fit` (or one
:meth:`~SelfOrganizingMap.partial_fit` run) in one call; :func:`neighbourhood_table`
builds the factor tables it reads.  The plain reading of the same rule is
:mod:`terrain_som.core.som.reference`, the tests' oracle.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit

from terrain_som.core.som.search import (
    F32_SAFE,
    F64_SCAN_MAX,
    LANES,
    approx8,
    approx8x2,
    argmin_nonneg,
    distances8,
    distances8x2,
    exact_sq,
    select,
    winner,
    winner8,
    winner8_f64,
)
from terrain_som.core.som.update import (
    move_winner,
    row_factors,
    row_spans,
    update_band,
    update_band_next,
    update_window,
)

#: Neighbourhood factors below this value are skipped.
SKIP_FACTOR = 1e-5
#: Lattice radius per unit gain beyond which ``exp(-l^2/G^2) < SKIP_FACTOR``.
RADIUS_PER_GAIN = math.sqrt(math.log(1.0 / SKIP_FACTOR))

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

#: Scratch buffers of one training call, passed to the epoch functions as one value:
#: float32 distances of two samples (dd, ddb) and their int32 views (ddi, ddbi), float32
#: block minima (bmin) and their int32 view (bmi), float64 distances of two samples (dist,
#: half), the float32 sample (x32), the band's factors (ff), the factor rows (rf) and the
#: row spans (span) of the current neighbourhood table.
EpochScratch = namedtuple('EpochScratch', 'dd ddi ddb ddbi bmin bmi dist half x32 ff rf span')


@njit(cache=True, nogil=True, inline='always')
def _epoch_winner_only(wt, w32, m, X, order, mu, sc, sqrt_b):
    """Winner-only epoch of a dim-8 map (the late ~230 of the paper's 300).

    The update is w_win += mu * (x - w_win), the window update's expression for its only
    non-zero factor.  Two samples share one scan: only the first sample's winner moves
    before the second's search, so the second sample's distances stay valid except in
    that one column, which is recomputed (same expression, same value).
    """
    dd, ddi, ddb, ddbi, bmin, bmi = sc.dd, sc.ddi, sc.ddb, sc.ddbi, sc.bmin, sc.bmi
    n = order.shape[0]
    for s in range(0, n - 1, 2):
        x = X[order[s]]
        xb = X[order[s + 1]]
        approx8x2(w32, x, xb, dd, ddb)
        win = select(wt, m, x, dd, ddi, bmin, bmi, sqrt_b)
        move_winner(wt, w32, True, x, win, mu)
        approx8(w32, xb, ddb, win, win + 1)
        win = select(wt, m, xb, ddb, ddbi, bmin, bmi, sqrt_b)
        move_winner(wt, w32, True, xb, win, mu)
    if n % 2:
        x = X[order[n - 1]]
        win = winner8(wt, w32, m, x, dd, ddi, bmin, bmi, sqrt_b)
        move_winner(wt, w32, True, x, win, mu)


@njit(cache=True, nogil=True, inline='always')
def _epoch_winner_only_small(wt, w32, X, order, mu, sc):
    """_epoch_winner_only for small maps: float64 scans, no float32 copy."""
    dist, distb = sc.dist, sc.half
    n = order.shape[0]
    s = 0
    while s + 1 < n:
        x = X[order[s]]
        xb = X[order[s + 1]]
        distances8x2(wt, x, xb, dist, distb)
        win = argmin_nonneg(dist)
        move_winner(wt, w32, False, x, win, mu)
        distb[win] = exact_sq(wt, win, xb)
        win = argmin_nonneg(distb)
        move_winner(wt, w32, False, xb, win, mu)
        s += 2
    if s < n:
        x = X[order[s]]
        win = winner8_f64(wt, x, dist)
        move_winner(wt, w32, False, x, win, mu)


@njit(cache=True, nogil=True, inline='always')
def _epoch_small8(wt, w32, X, order, radius, rows, cols, sc):
    """Neighbourhood epoch of a small dim-8 map: band updates fused with the next scan."""
    rf, ff, dist, half = sc.rf, sc.ff, sc.dist, sc.half
    n = order.shape[0]
    x = X[order[0]]
    distances8(wt, x, dist, 0, wt.shape[1])
    for s in range(n):
        win = argmin_nonneg(dist)
        if s + 1 < n:
            xn = X[order[s + 1]]
            update_band_next(wt, x, xn, win, rf, radius, rows, cols, ff, dist, half)
            x = xn
        else:
            update_band(wt, w32, False, x, win, rf, radius, rows, cols, ff)


@njit(cache=True, nogil=True, inline='always')
def _epoch_neighbourhood(wt, w32, m, X, order, radius, rows, cols, band, keep32, sqrt_b, sc):
    """Epoch with a neighbourhood: winner search, then the band or window update."""
    dd, ddi, bmin, bmi, x32, dist = sc.dd, sc.ddi, sc.bmin, sc.bmi, sc.x32, sc.dist
    rf, span, ff = sc.rf, sc.span, sc.ff
    dim = wt.shape[0]
    fast8 = dim == 8 and sqrt_b >= 0.0
    small = wt.shape[1] <= F64_SCAN_MAX
    for s in range(order.shape[0]):
        x = X[order[s]]
        if fast8 and small:
            win = winner8_f64(wt, x, dist)
        elif fast8:
            win = winner8(wt, w32, m, x, dd, ddi, bmin, bmi, sqrt_b)
        else:
            win = winner(wt, w32, m, x, x32, dd, ddi, bmin, bmi, sqrt_b, dist)
        if band:
            update_band(wt, w32, keep32, x, win, rf, radius, rows, cols, ff)
        else:
            update_window(wt, w32, keep32, x, win, rf, span, radius, rows, cols)


@njit(cache=True, nogil=True)
def train_epochs(wt, w32, m, X, orders, tables, tidx, rows, cols, sqrt_b):
    """Whole online training in one call: epoch e visits X[orders[e]] with tables[tidx[e]].

    wt (dim, padded M) float64 and its float32 copy w32 are updated in place (w32 only
    while a search reads it).  ``tables[t, dr, dc]`` holds ``mu * f(G, sqrt(dr^2 +
    dc^2))`` (0 where skipped).  ``sqrt_b`` bounds |x| and |w_j| (-1: beyond float32).
    """
    dim = wt.shape[0]
    mp = wt.shape[1]
    nb = mp // LANES
    dd = np.empty(mp, np.float32)
    ddb = np.empty(mp, np.float32)
    bmin = np.empty(nb, np.float32)
    ddi = dd.view(np.int32)
    ddbi = ddb.view(np.int32)
    bmi = bmin.view(np.int32)
    dist = np.empty(mp)
    x32 = np.empty(dim, np.float32)
    small = mp <= F64_SCAN_MAX
    fast8 = dim == 8 and sqrt_b >= 0.0
    nt = tables.shape[1]
    span = np.empty(nt, np.int64)
    rf = np.zeros((nt, 2 * cols - 1))
    ff = np.empty(rows * cols)
    half = np.empty(mp)
    sc = EpochScratch(dd, ddi, ddb, ddbi, bmin, bmi, dist, half, x32, ff, rf, span)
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
            row_spans(table, span)
            row_factors(table, cols, rf)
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
            _epoch_winner_only_small(wt, w32, X, order, table[0, 0], sc)
        elif radius == 0 and fast8:
            _epoch_winner_only(wt, w32, m, X, order, table[0, 0], sc, sqrt_b)
        elif fast8 and band and (small or min(rows, 2 * radius + 1) >= _FUSED_ROWS * rows):
            _epoch_small8(wt, w32, X, order, radius, rows, cols, sc)
            stale32 = not small
        else:
            _epoch_neighbourhood(
                wt, w32, m, X, order, radius, rows, cols, band, keep32, sqrt_b, sc
            )


# ----------------------------------------------------------------------------- helpers


def padded_columns(values: np.ndarray, fill: float, lanes: int = LANES) -> np.ndarray:
    """(M, n) -> (n, lanes * ceil(M / lanes)) C-contiguous float64, padding columns = fill."""
    m, n = values.shape
    mp = lanes * max(1, -(-m // lanes))
    out = np.full((n, mp), fill, dtype=np.float64)
    out[:, :m] = values.T
    return out


def norm_bound(*arrays: np.ndarray) -> float:
    """Square root of the largest squared row norm of the (n, d) arrays (-1: float32 overflow).

    -1 makes the kernels skip the float32 candidate search (plain float64 scan).
    """
    b = max(float(np.max(np.einsum('ij,ij->i', a, a))) for a in arrays)
    return math.sqrt(b) if b <= F32_SAFE else -1.0


def neighbourhood_table(gain: float, learning_rate: float, rows: int, cols: int) -> np.ndarray:
    """``mu * exp(-(dr^2 + dc^2) / G^2)`` for lattice offsets within the update window.

    The window radius is ``min(max(rows, cols) - 1, floor(G * sqrt(ln 1e5)))``; factors
    below :data:`SKIP_FACTOR` are set to 0 (skipped).  ``G = 0`` updates the winner only.
    """
    if gain <= 0.0:
        return np.array([[learning_rate]], dtype=np.float64)
    radius = int(min(max(rows, cols) - 1, math.floor(gain * RADIUS_PER_GAIN)))
    off = np.arange(radius + 1, dtype=np.float64)
    l2 = off[:, None] ** 2 + off[None, :] ** 2
    f = np.exp(-l2 / (gain * gain))
    f[f < SKIP_FACTOR] = 0.0
    return np.ascontiguousarray(learning_rate * f)
