"""Shape features (s1, s2, s3) of a point set, and exactly combinable cell statistics.

From the eigenvalues l1 >= l2 >= l3 >= 0 of the covariance of a cell's points (map
frame, metres): linearity (l1 - l2) / l1, planarity (l2 - l3) / l1, scattering l3 / l1
(Demantke/Weinmann; dimensionless, in [0, 1], NaN for l1 == 0).  :class:`CellStats` holds
sufficient statistics of K point sets that combine exactly (parallel variance).
Details: docs/design/features.md.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from terrain_som.core.descriptor import ALL_FEATURE_FIELDS, COLOUR_SLICE, N_FEATURES, SHAPE_SLICE
from terrain_som.core.features.colour import rgb_to_ab, rgb_to_lightness


def as_points(xyz: np.ndarray) -> np.ndarray:
    xyz = np.asarray(xyz)
    if xyz.shape[-1:] != (3,):
        raise ValueError(f'points must have shape (..., 3), got {xyz.shape}')
    if not np.issubdtype(xyz.dtype, np.floating):
        raise ValueError(f'points must be float, got {xyz.dtype}')
    return xyz.reshape(-1, 3)


# --------------------------------------------------------------------------------------
# Shape features and cell statistics
# --------------------------------------------------------------------------------------


def shape_features(cov: np.ndarray) -> np.ndarray:
    """(..., 3, 3) covariance -> (..., 3) (s1 linearity, s2 planarity, s3 scattering).

    NaN where l1 == 0 or the covariance is not finite.
    """
    cov = np.asarray(cov, dtype=np.float64)
    if cov.shape[-2:] != (3, 3):
        raise ValueError(f'covariance must have shape (..., 3, 3), got {cov.shape}')
    out = np.full(cov.shape[:-2] + (3,), np.nan)
    ok = np.all(np.isfinite(cov), axis=(-2, -1))
    if not np.any(ok):
        return out
    lam = np.linalg.eigvalsh(cov[ok])[..., ::-1]  # descending
    lam = np.maximum(lam, 0.0)
    l1 = lam[..., 0]
    good = l1 > 0
    with np.errstate(invalid='ignore', divide='ignore'):
        f = np.stack(
            [(lam[..., 0] - lam[..., 1]) / l1, (lam[..., 1] - lam[..., 2]) / l1, lam[..., 2] / l1],
            axis=-1,
        )
    f[~good] = np.nan
    out[ok] = f
    return out


@dataclass(frozen=True)
class CellStats:
    """Reference-free sufficient statistics of K point sets (cells), exactly combinable.

    count (K,) points; mean (K, 3) [m] mean x, y, z (NaN if empty); scatter (K, 3, 3)
    [m^2] sum of outer products of deviations from the mean; count_ab (K,) points with
    colour; sum_ab (K, 2) sums of CIELAB a*, b*; count_l (K,) points with a lightness and
    sum_l (K,) sums of CIELAB L* (None: no lightness known, l1 is NaN).
    """

    count: np.ndarray
    mean: np.ndarray
    scatter: np.ndarray
    count_ab: np.ndarray
    sum_ab: np.ndarray
    count_l: np.ndarray | None = None
    sum_l: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.count.shape[0])

    @classmethod
    def from_points(
        cls, xyz: np.ndarray, ab: np.ndarray | None = None, lightness: np.ndarray | None = None
    ) -> CellStats:
        """Statistics of one point set (K = 1); non-finite points/colours are ignored.

        ``ab`` (N, 2) CIELAB a*, b*; ``lightness`` (N,) CIELAB L* (or None).
        """
        p = as_points(xyz).astype(np.float64)
        ok = np.all(np.isfinite(p), axis=1)
        p = p[ok]
        n = p.shape[0]
        mean = p.mean(axis=0) if n else np.full(3, np.nan)
        d = p - mean if n else p
        scatter = d.T @ d
        if ab is None:
            n_ab, s_ab = 0, np.zeros(2)
        else:
            ab = np.asarray(ab, dtype=np.float64).reshape(-1, 2)
            if ab.shape[0] != ok.shape[0]:
                raise ValueError(f'ab has {ab.shape[0]} rows for {ok.shape[0]} points')
            ab = ab[ok]
            ab = ab[np.all(np.isfinite(ab), axis=1)]
            n_ab, s_ab = ab.shape[0], ab.sum(axis=0)
        n_l, s_l = 0.0, 0.0
        if lightness is not None:
            lum = np.asarray(lightness, dtype=np.float64).reshape(-1)
            if lum.shape[0] != ok.shape[0]:
                raise ValueError(f'lightness has {lum.shape[0]} values for {ok.shape[0]} points')
            lum = lum[ok]
            lum = lum[np.isfinite(lum)]
            n_l, s_l = float(lum.shape[0]), float(lum.sum())
        return cls(
            np.array([float(n)]),
            mean[None],
            scatter[None],
            np.array([float(n_ab)]),
            s_ab[None],
            np.array([n_l]),
            np.array([s_l]),
        )

    def combined(self) -> CellStats:
        """Statistics of the union of all K sets (K = 1), by the parallel-variance formula."""
        n_i = self.count
        nz = n_i > 0
        n = float(n_i.sum())
        if n == 0:
            mean = np.full(3, np.nan)
            scatter = np.zeros((3, 3))
        else:
            mean = (n_i[nz, None] * self.mean[nz]).sum(axis=0) / n
            d = self.mean[nz] - mean
            scatter = self.scatter[nz].sum(axis=0) + np.einsum('k,ki,kj->ij', n_i[nz], d, d)
        return CellStats(
            np.array([n]),
            mean[None],
            scatter[None],
            np.array([float(self.count_ab.sum())]),
            self.sum_ab.sum(axis=0)[None],
            None if self.count_l is None else np.array([float(self.count_l.sum())]),
            None if self.sum_l is None else np.array([float(self.sum_l.sum())]),
        )

    def take(self, which: np.ndarray) -> CellStats:
        """Statistics of the sets selected by ``which`` (a mask or indices of the K sets)."""
        return CellStats(
            *(
                None if v is None else v[which]
                for v in (getattr(self, f.name) for f in fields(self))
            )
        )

    def covariance(self) -> np.ndarray:
        """(K, 3, 3) population covariance [m^2] (NaN for empty sets)."""
        with np.errstate(invalid='ignore', divide='ignore'):
            return self.scatter / np.where(self.count > 0, self.count, np.nan)[:, None, None]

    def descriptors(self, min_points: int = 1) -> np.ndarray:
        """(K, 5) d_sa; shape NaN below min_points points, a1/a2 NaN below min_points colours."""
        out = np.full((len(self), N_FEATURES), np.nan)
        enough = self.count >= max(min_points, 1)
        if np.any(enough):
            out[enough, SHAPE_SLICE] = shape_features(self.covariance()[enough])
        col = self.count_ab >= max(min_points, 1)
        out[col, COLOUR_SLICE] = self.sum_ab[col] / self.count_ab[col, None]
        return out

    def lightness(self, min_points: int = 1) -> np.ndarray:
        """(K,) mean CIELAB L* (feature l1); NaN below min_points points with a lightness."""
        out = np.full(len(self), np.nan)
        if self.count_l is None or self.sum_l is None:
            return out
        ok = self.count_l >= max(min_points, 1)
        out[ok] = self.sum_l[ok] / self.count_l[ok]
        return out

    def plane(self, min_points: int = 1) -> np.ndarray:
        """(K, 2) roughness r1 [m] and inclination n1 [rad] of the points' best plane.

        r1 = sqrt(l3), the points' sd across the plane; n1 the angle of the plane's normal
        from the z axis.  NaN below min_points points.
        """
        out = np.full((len(self), 2), np.nan)
        enough = np.flatnonzero(self.count >= max(min_points, 1))
        cov = self.covariance()[enough]
        ok = np.all(np.isfinite(cov), axis=(-2, -1))
        if np.any(ok):
            lam, vec = np.linalg.eigh(cov[ok])
            out[enough[ok], 0] = np.sqrt(np.maximum(lam[:, 0], 0.0))
            out[enough[ok], 1] = np.arccos(np.clip(np.abs(vec[:, 2, 0]), 0.0, 1.0))
        return out

    def features(self, min_points: int = 1) -> np.ndarray:
        """(K, 8) every feature of :data:`ALL_FEATURE_FIELDS`: d_sa, then l1, r1, n1."""
        out = np.empty((len(self), len(ALL_FEATURE_FIELDS)))
        out[:, :N_FEATURES] = self.descriptors(min_points)
        out[:, N_FEATURES] = self.lightness(min_points)
        out[:, N_FEATURES + 1 :] = self.plane(min_points)
        return out


def points_descriptor(
    xyz: np.ndarray, rgb: np.ndarray | None = None, min_points: int = 1
) -> np.ndarray:
    """(5,) d_sa of one point set, with exactly the grid's feature definition.

    ``xyz`` (N, 3) [m]; ``rgb`` (N, 3) uint8 or float in [0, 1], or None (a1 = a2 = NaN).
    """
    ab = None if rgb is None else rgb_to_ab(np.asarray(rgb).reshape(-1, 3))
    return CellStats.from_points(xyz, ab).descriptors(min_points)[0]


def points_features(
    xyz: np.ndarray, rgb: np.ndarray | None = None, min_points: int = 1
) -> np.ndarray:
    """(6,) every feature (d_sa, then l1 = mean L*) of one point set, as the grid has them.

    ``xyz`` (N, 3) [m]; ``rgb`` (N, 3) uint8 or float in [0, 1], or None (colour NaN).
    The first five are exactly :func:`points_descriptor`.
    """
    if rgb is None:
        ab = lum = None
    else:
        c = np.asarray(rgb).reshape(-1, 3)
        ab, lum = rgb_to_ab(c), rgb_to_lightness(c)
    return CellStats.from_points(xyz, ab, lum).features(min_points)[0]
