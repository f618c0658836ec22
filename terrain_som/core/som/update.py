"""Kohonen updates of SOM training: w += mu f(G, l) (x - w) over the neighbourhood (numba).

``tables[dr, dc]`` holds ``mu * f(G, sqrt(dr^2 + dc^2))`` for the lattice offsets of the
update window (0 where the factor is skipped).  The updates visit the lattice rows around
the winner either as one contiguous run of columns (the *band*, factor 0 outside the
neighbourhood, so the loops are long and vectorise) or, for windows much narrower than
the lattice, the non-zero factors only (the *window*).  Both leave every prototype as the
plain rule does.
"""

from __future__ import annotations

from numba import njit

from terrain_som.core.som.search import distances8


@njit(cache=True, nogil=True)
def row_spans(table, span):
    """span[dr] = largest dc with table[dr, dc] != 0, or -1 when the whole row is skipped."""
    n = table.shape[0]
    for dr in range(n):
        span[dr] = -1
        for dc in range(table.shape[1]):
            if table[dr, dc] != 0.0:
                span[dr] = dc
    return n


@njit(cache=True, nogil=True)
def row_factors(table, cols, rf):
    """rf[dr, cols - 1 + dc] = table[|dr|, |dc|] (0 beyond the table), dc in -cols+1..cols-1.

    The factors of lattice row ``wr + dr`` around a winner in column ``wc`` are then the
    contiguous slice ``rf[|dr|, cols - 1 - wc : 2 cols - 1 - wc]``.
    """
    nt, tw = table.shape
    for dr in range(nt):
        for k in range(2 * cols - 1):
            dc = abs(k - (cols - 1))
            rf[dr, k] = table[dr, dc] if dc < tw else 0.0


@njit(cache=True, nogil=True, inline='always')
def band_factors(rf, win, radius, rows, cols, ff):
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


@njit(cache=True, nogil=True, inline='always')
def update_run(wt, w32, keep32, x, j0, f):
    """Kohonen update w += f[k] * (x - w) of the columns j0 + k (``keep32``: w32 follows)."""
    n = f.shape[0]
    for d in range(wt.shape[0]):
        xd = x[d]
        wrow = wt[d, j0 : j0 + n]
        if keep32:
            crow = w32[d, j0 : j0 + n]
            for k in range(n):
                v = wrow[k] + f[k] * (xd - wrow[k])
                wrow[k] = v
                crow[k] = v
        else:
            for k in range(n):
                wrow[k] = wrow[k] + f[k] * (xd - wrow[k])


@njit(cache=True, nogil=True, inline='always')
def move_winner(wt, w32, keep32, x, win, mu):
    """Move the winner: w_win += mu * (x - w_win), a window update with one non-zero factor."""
    for d in range(wt.shape[0]):
        v = wt[d, win] + mu * (x[d] - wt[d, win])
        wt[d, win] = v
        if keep32:
            w32[d, win] = v


@njit(cache=True, nogil=True, inline='always')
def update_band(wt, w32, keep32, x, win, rf, radius, rows, cols, ff):
    """Kohonen update of the rows ``wr - radius .. wr + radius`` as one flat run of columns.

    ``w += f * (x - w)`` for every node of the band, with ``f = 0`` outside the
    neighbourhood: that leaves ``w`` as the reference (which updates every node) leaves
    it, and the long contiguous loops vectorise.  ``keep32``: the float32 copy follows.
    """
    j0, n = band_factors(rf, win, radius, rows, cols, ff)
    update_run(wt, w32, keep32, x, j0, ff[:n])


@njit(cache=True, nogil=True, inline='always')
def update_band_next(wt, x, xn, win, rf, radius, rows, cols, ff, dist, half):
    """update_band for dim == 8 without the float32 copy, fused with the next scan.

    While the band's prototypes are in registers, their squared distances to the next
    sample ``xn`` are accumulated dimension by dimension in exact_sq's order (halves
    of four summed left to right, then added), so ``dist`` ends up exactly as
    distances8(wt, xn) would leave it, for one pass over the band instead of two.
    """
    j0, n = band_factors(rf, win, radius, rows, cols, ff)
    distances8(wt, xn, dist, 0, j0)
    distances8(wt, xn, dist, j0 + n, wt.shape[1])
    band = dist[j0 : j0 + n]
    hb = half[:n]
    for d in range(8):
        xd = x[d]
        xnd = xn[d]
        wrow = wt[d, j0 : j0 + n]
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


@njit(cache=True, nogil=True, inline='always')
def update_window(wt, w32, keep32, x, win, rf, span, radius, rows, cols):
    """Kohonen update of the non-zero factors around ``win`` only, row by row.

    Same nodes' results as :func:`update_band` (skipped factors are exact zeros), for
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
        update_run(wt, w32, keep32, x, r * cols + c0, rf[dr, off + c0 : off + c1 + 1])


# Training loop structure (each choice measured A/B on the paper's workload, same bits):
# * neighbourhood epochs update whole lattice rows (the band) with a contiguous factor
#   row per row offset, f = 0 outside the neighbourhood, so the inner loops are long and
