"""The /terrain_som/features layout (topics.FEATURE_CLOUD_DTYPE) <-> grid-cell features.

Both directions live here so that the feature node, the learner and the costmap read
and write the same layout the same way.  ROS-free: the message part is
:mod:`terrain_som.ros.conversions`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terrain_som.ros.topics import FEATURE_CLOUD_DTYPE

D_SA = ('s1', 's2', 's3', 'a1', 'a2')


@dataclass(frozen=True)
class GridGeometry:
    """Cells of the feature grid: resolution [m], corner of cell (0, 0) [m], (ny, nx)."""

    resolution: float
    origin: tuple[float, float]
    shape: tuple[int, int]

    @classmethod
    def from_params(cls, p: dict) -> 'GridGeometry':
        res = float(p['resolution'])
        shape = (int(round(p['grid_size_y'] / res)), int(round(p['grid_size_x'] / res)))
        return cls(res, (float(p['grid_origin_x']), float(p['grid_origin_y'])), shape)

    def cell_of(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(row, col, inside) of map points: row = y index, col = x index."""
        with np.errstate(invalid='ignore'):   # NaN/inf land outside (checked below)
            col = np.floor((np.asarray(x, float) - self.origin[0])
                           / self.resolution).astype(np.int64)
            row = np.floor((np.asarray(y, float) - self.origin[1])
                           / self.resolution).astype(np.int64)
        finite = np.isfinite(np.asarray(x, float)) & np.isfinite(np.asarray(y, float))
        inside = finite & (row >= 0) & (row < self.shape[0]) & (col >= 0) & (col < self.shape[1])
        return row, col, inside


@dataclass(frozen=True)
class CellFeatures:
    """Features of K cells: indices (K, 2) as (row, col), centres (K, 3), d_sa (K, 5)."""

    indices: np.ndarray
    centres: np.ndarray
    d_sa: np.ndarray
    count: np.ndarray
    complete: np.ndarray


def to_array(fs) -> np.ndarray:
    """Pack the complete cells of a FeatureSet/CellFeatures into FEATURE_CLOUD_DTYPE."""
    keep = np.asarray(fs.complete, dtype=bool)
    out = np.zeros(int(keep.sum()), dtype=FEATURE_CLOUD_DTYPE)
    c = np.asarray(fs.centres)[keep]
    d = np.asarray(fs.d_sa)[keep]
    out['x'], out['y'], out['z'] = c[:, 0], c[:, 1], c[:, 2]
    for j, name in enumerate(D_SA):
        out[name] = d[:, j]
    out['count'] = np.asarray(fs.count)[keep]
    return out


def from_array(arr: np.ndarray, geometry: GridGeometry) -> CellFeatures:
    """Unpack a features cloud (any shape, FEATURE_CLOUD_DTYPE fields) into cell features.

    Points outside the grid or with non-finite d_sa are left out.
    """
    arr = np.asarray(arr).reshape(-1)
    missing = [n for n in ('x', 'y', 'z', *D_SA) if n not in (arr.dtype.names or ())]
    if missing:
        raise ValueError(f'features cloud lacks fields {missing}')
    d = np.stack([arr[n].astype(np.float64) for n in D_SA], axis=1)
    row, col, inside = geometry.cell_of(arr['x'], arr['y'])
    keep = inside & np.isfinite(d).all(axis=1)
    count = arr['count'] if 'count' in arr.dtype.names else np.zeros(len(arr), np.uint32)
    centres = np.stack([arr['x'], arr['y'], arr['z']], axis=1).astype(np.float64)
    return CellFeatures(indices=np.stack([row, col], axis=1)[keep], centres=centres[keep],
                        d_sa=d[keep], count=np.asarray(count)[keep],
                        complete=np.ones(int(keep.sum()), dtype=bool))


def feature_image(fs: CellFeatures, geometry: GridGeometry) -> np.ndarray:
    """(ny, nx, 5) float32 d_sa image of the grid, NaN where a cell has no features."""
    img = np.full((*geometry.shape, 5), np.nan, dtype=np.float32)
    if len(fs.indices):
        img[fs.indices[:, 0], fs.indices[:, 1]] = fs.d_sa
    return img
