"""k-nearest-prototype prediction with inverse-distance weights (numba, exact float64).

The prediction of M_SOM_k (Faigl and Prágr, k = 3 the paper's best): the k prototypes
nearest to a feature vector in the input dimensions (d_sa for descriptors), averaged with
weights ``1 / (d + IDW_EPS)``; an exact match (nearest distance <= IDW_EPS) returns that
prototype's outputs.  Decisions are taken on float64 distances (bit-identical to a plain
scan); a float32 candidate search in centred coordinates makes them fast.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from terrain_som.core.som.search import F32_SAFE, U32, block_minima, exact_sq
from terrain_som.core.som.training import padded_columns

#: Distance below which a prediction is an exact match (input units).
IDW_EPS = 1e-12
#: Lanes of the k-NN search (fewer, longer blocks than training: its per-block loops
#: run three times per query).
KNN_LANES = 16
#: Queries per parallel chunk.
CHUNK = 2048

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


@njit(cache=True, nogil=True, inline='always')
def _slack(dim, b):
    """Bound on |dd~_j - d_j| of the float32 search for centred squared norms <= b."""
    return (8.0 * (dim + 3.0) + 16.0) * U32 * b * (1.0 + 1e-6) + 1e-37


@njit(cache=True, nogil=True, inline='always')
def _threshold32(d_exact, slack):
    """float32 value >= every dd~_j of a prototype with float64 distance <= d_exact."""
    return np.float32((d_exact + slack) * (1.0 + 4.0 * U32))


# The approximate distances dd[j] = max(0, q32[j] + xx - 2 x32 . w32[:, j]) in float32:
# w32 (dim, padded M) and x32 hold centred coordinates, q32 the squared norms of the
# columns (+inf for padding columns, whose w32 are 0), xx that of x.  These are the only
# kernels compiled with contraction into fused multiply-adds; their result feeds candidate
# selection only (see the error bound above).  One function per case: a single function
# holding both loops was measured 2-5x slower (the unrolled loop lost its vectorisation).


@njit(cache=True, nogil=True, fastmath={'contract'})
def _approx_sq5(w32, q32, x32, xx, dd):
    """Approximate squared distances for dim == 5 (the d_sa inputs of prediction)."""
    a0, a1 = np.float32(-2.0) * x32[0], np.float32(-2.0) * x32[1]
    a2, a3 = np.float32(-2.0) * x32[2], np.float32(-2.0) * x32[3]
    a4 = np.float32(-2.0) * x32[4]
    for j in range(w32.shape[1]):
        v = (
            q32[j]
            + xx
            + a0 * w32[0, j]
            + a1 * w32[1, j]
            + a2 * w32[2, j]
            + a3 * w32[3, j]
            + a4 * w32[4, j]
        )
        dd[j] = max(v, np.float32(0.0))


@njit(cache=True, nogil=True, fastmath={'contract'})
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


@njit(cache=True, nogil=True, inline='always')
def _approx_sq(w32, q32, x32, xx, dd):
    """Approximate squared distances (see above), by the specialised kernel of the dim."""
    if w32.shape[0] == 5:
        _approx_sq5(w32, q32, x32, xx, dd)
    else:
        _approx_sqn(w32, q32, x32, xx, dd)


@njit(cache=True, nogil=True, parallel=True)
def knn_kernel(wt_in, w32, q32, centre, b_protos, m, out_t, feats, k, eps):
    """Find the k nearest columns of wt_in (n_in, padded M) for each row of feats, IDW of out_t.

    w32 / q32 are the centred float32 copy of wt_in and its squared norms (candidate
    search), ``b_protos`` the largest centred squared norm of a prototype.  Returns
    (predictions (m_f, n_out), nearest distance (m_f,)).  Rows with a non-finite feature
    give NaN.  Ties go to the lowest prototype index.
    """
    n_in, mp = wt_in.shape
    n_out = out_t.shape[0]
    nb = mp // KNN_LANES
    nf = feats.shape[0]
    pred = np.empty((nf, n_out))
    near = np.empty(nf)
    n_chunks = (nf + CHUNK - 1) // CHUNK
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
        for q in range(ch * CHUNK, min(nf, (ch + 1) * CHUNK)):
            f = feats[q]
            ok = True
            ff = 0.0
            for d in range(n_in):  # validity, centred float32 copy and its norm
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
            if not bb <= F32_SAFE:
                thr = np.inf  # float32 would overflow: plain float64 scan of all columns
            else:
                slack = _slack(n_in, bb)
                _approx_sq(w32, q32, x32, np.float32(ff), dd)
                block_minima(ddi, bmi, KNN_LANES)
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
                        for lane in range(KNN_LANES):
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
                        v = exact_sq(wt_in, ai[t], f)
                        dk = v if v > dk else dk
                    else:
                        dk = np.inf
                thr = np.inf if dk == np.inf else _threshold32(dk, slack)
            for b in range(nb):
                if thr == np.inf or bmin[b] <= thr:
                    for lane in range(KNN_LANES):
                        j = lane * nb + b
                        if j >= m or (thr != np.inf and dd[j] > thr):
                            continue
                        v = exact_sq(wt_in, j, f)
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


def _search_frame(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre c of the float32 search and bound B >= |p - c|^2 over the rows of points.

    c is the middle of the rows' bounding box; B is inf when float32 would overflow (the
    kernel then scans in float64 only).
    """
    centre = np.ascontiguousarray(0.5 * points.min(axis=0) + 0.5 * points.max(axis=0))
    u = points - centre
    b = float(np.max(np.einsum('ij,ij->i', u, u)))
    return centre, b if b <= F32_SAFE else math.inf


def _float32_copy(wt: np.ndarray, m: int, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centred float32 copy of the first m columns of wt (padding 0) and squared norms (+inf)."""
    dim, mp = wt.shape
    u = wt[:, :m] - centre[:, None]
    w32 = np.zeros((dim, mp), dtype=np.float32)
    w32[:, :m] = u
    q32 = np.full(mp, np.inf, dtype=np.float32)
    q32[:m] = np.einsum('ij,ij->j', u, u)
    return w32, q32


def _resolve_inputs(dim: int, inputs: slice) -> tuple[np.ndarray, np.ndarray]:
    """Return the input and output dimension indices selected by the slice ``inputs``."""
    if not isinstance(inputs, slice):
        raise ValueError(f'inputs must be a slice, got {type(inputs).__name__}')
    idx_in = np.arange(dim)[inputs]
    if idx_in.size == 0 or idx_in.size >= dim:
        raise ValueError(
            f'inputs={inputs} selects {idx_in.size} of {dim} dimensions; '
            'it must leave at least one input and one output dimension'
        )
    idx_out = np.setdiff1d(np.arange(dim), idx_in)
    return idx_in, idx_out


def knn_predict(
    prototypes: np.ndarray,
    F: np.ndarray,
    k: int = 3,
    inputs: slice = slice(0, 5),
    return_distance: bool = False,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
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
        raise ValueError(f'prototypes must be a non-empty (M, dim) array, got {protos.shape}')
    if not np.all(np.isfinite(protos)):
        raise ValueError('prototypes contain NaN or inf')
    dim = protos.shape[1]
    idx_in, idx_out = _resolve_inputs(dim, inputs)
    feats = np.asarray(F, dtype=np.float64)
    if feats.ndim == 1:
        feats = feats[None, :]
    if feats.ndim != 2 or feats.shape[1] != idx_in.size:
        raise ValueError(
            f'F must have shape (m, {idx_in.size}) for inputs={inputs}, got {feats.shape}'
        )
    if isinstance(k, bool) or int(k) != k or k < 1:
        raise ValueError(f'k must be a positive integer, got {k!r}')
    m_protos = protos.shape[0]
    k = min(int(k), m_protos)
    p_in = protos[:, idx_in]
    wt_in = padded_columns(p_in, np.inf, KNN_LANES)
    out_t = padded_columns(protos[:, idx_out], 0.0, KNN_LANES)
    centre, b_protos = _search_frame(p_in)
    if b_protos == math.inf:  # beyond float32: the kernel scans in float64 only
        w32 = np.zeros(wt_in.shape, dtype=np.float32)
        q32 = np.full(wt_in.shape[1], np.inf, dtype=np.float32)
    else:
        w32, q32 = _float32_copy(wt_in, m_protos, centre)
    pred, near = knn_kernel(
        wt_in, w32, q32, centre, b_protos, m_protos, out_t, np.ascontiguousarray(feats), k, IDW_EPS
    )
    if return_distance:
        return pred, near
    return pred
