"""The /terrain_som/features point layout <-> the cell features of a grid.

Both directions live here so that the feature node, the learner and the costmap read
and write the same layout (:data:`terrain_som.core.descriptor.FEATURE_CLOUD_DTYPE`: one
point per cell, its centre x, y [m] and mean z [m] in the map frame, the d_sa fields by
name and the point count) the same way.  ROS-free: the message part is
:mod:`terrain_som.ros.conversions`.
"""

from __future__ import annotations

import numpy as np

from terrain_som.core.descriptor import FEATURE_CLOUD_DTYPE, FEATURE_FIELDS, N_FEATURES
from terrain_som.core.features.cells import FeatureSet
from terrain_som.core.grid import GridGeometry


def to_array(fs: FeatureSet) -> np.ndarray:
    """Pack the complete cells of a FeatureSet into FEATURE_CLOUD_DTYPE points."""
    keep = np.asarray(fs.complete, dtype=bool)
    out = np.zeros(int(keep.sum()), dtype=FEATURE_CLOUD_DTYPE)
    c = np.asarray(fs.centres)[keep]
    d = np.asarray(fs.d_sa)[keep]
    out['x'], out['y'], out['z'] = c[:, 0], c[:, 1], c[:, 2]
    for j, name in enumerate(FEATURE_FIELDS):
        out[name] = d[:, j]
    out['count'] = np.asarray(fs.count)[keep]
    return out


def from_array(arr: np.ndarray, geometry: GridGeometry) -> FeatureSet:
    """Unpack a features cloud (any shape, at least x, y, z and the d_sa fields).

    Fields are found by name (others are ignored); points outside ``geometry`` or with
    non-finite d_sa are left out.  A missing ``count`` field gives counts of 0.
    """
    arr = np.asarray(arr).reshape(-1)
    missing = [n for n in ('x', 'y', 'z', *FEATURE_FIELDS) if n not in (arr.dtype.names or ())]
    if missing:
        raise ValueError(f'features cloud lacks fields {missing}')
    d = np.stack([arr[n].astype(np.float64) for n in FEATURE_FIELDS], axis=1)
    row, col, inside = geometry.cell_of(arr['x'], arr['y'])
    keep = inside & np.isfinite(d).all(axis=1)
    count = arr['count'] if 'count' in arr.dtype.names else np.zeros(len(arr), np.uint32)
    centres = np.stack([arr['x'], arr['y'], arr['z']], axis=1).astype(np.float64)
    return FeatureSet(
        indices=np.stack([row, col], axis=1)[keep],
        centres=centres[keep],
        d_sa=d[keep],
        count=np.asarray(count)[keep],
        complete=np.ones(int(keep.sum()), dtype=bool),
    )


def feature_image(fs: FeatureSet, geometry: GridGeometry) -> np.ndarray:
    """(ny, nx, 5) float32 d_sa image of the grid, NaN where a cell has no features."""
    img = np.full((*geometry.shape, N_FEATURES), np.nan, dtype=np.float32)
    if len(fs.indices):
        img[fs.indices[:, 0], fs.indices[:, 1]] = fs.d_sa
    return img
