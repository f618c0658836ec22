"""The /terrain_som/features point layout <-> the cell features of a grid.

Both directions live here so that the feature node, the learner and the costmap read
and write the same layout (:data:`terrain_som.core.descriptor.FEATURE_CLOUD_DTYPE`: one
point per cell, its centre x, y [m] and mean z [m] in the map frame, the d_sa fields by
name and the point count) the same way.  ROS-free: the message part is
:mod:`terrain_som.ros.conversions`.
"""

from __future__ import annotations

import numpy as np

from terrain_som.core.descriptor import (
    EXTRA_FEATURE_FIELDS,
    FEATURE_FIELDS,
    DescriptorProfile,
    feature_cloud_dtype,
    get_profile,
)
from terrain_som.core.features.cells import FeatureSet
from terrain_som.core.grid import GridGeometry


def to_array(fs: FeatureSet, profile: str | DescriptorProfile | None = None) -> np.ndarray:
    """Pack the complete cells of a FeatureSet into the points of ``profile``'s layout.

    ``paper`` (default): FEATURE_CLOUD_DTYPE; another profile adds its extra features by
    name (:func:`terrain_som.core.descriptor.feature_cloud_dtype`).
    """
    prof = get_profile(profile)
    keep = np.asarray(fs.complete, dtype=bool)
    out = np.zeros(int(keep.sum()), dtype=feature_cloud_dtype(prof))
    c = np.asarray(fs.centres)[keep]
    out['x'], out['y'], out['z'] = c[:, 0], c[:, 1], c[:, 2]
    if prof.feature_fields == FEATURE_FIELDS:
        d, names = np.asarray(fs.d_sa)[keep], FEATURE_FIELDS
    else:
        d, names = np.asarray(fs.features(prof))[keep], prof.feature_fields
    for j, name in enumerate(names):
        out[name] = d[:, j]
    out['count'] = np.asarray(fs.count)[keep]
    return out


def from_array(arr: np.ndarray, geometry: GridGeometry) -> FeatureSet:
    """Unpack a features cloud (any shape, at least x, y, z and the d_sa fields).

    Fields are found by name (others are ignored); points outside ``geometry`` or with
    non-finite d_sa are left out.  A missing ``count`` field gives counts of 0.  The extra
    features (l1, r1, n1) are read when present (NaN otherwise).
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
    names = arr.dtype.names or ()
    extra = np.full((int(keep.sum()), len(EXTRA_FEATURE_FIELDS)), np.nan)
    for j, name in enumerate(EXTRA_FEATURE_FIELDS):
        if name in names:
            extra[:, j] = arr[name][keep]
    present = any(name in names for name in EXTRA_FEATURE_FIELDS)
    return FeatureSet(
        indices=np.stack([row, col], axis=1)[keep],
        centres=centres[keep],
        d_sa=d[keep],
        count=np.asarray(count)[keep],
        complete=np.ones(int(keep.sum()), dtype=bool),
        lightness=extra[:, 0] if present else None,
        plane=extra[:, 1:3] if present else None,
    )


def feature_image(
    fs: FeatureSet, geometry: GridGeometry, profile: str | DescriptorProfile | None = None
) -> np.ndarray:
    """(ny, nx, n_features) float32 image of ``profile``'s features (default d_sa), NaN unseen."""
    prof = get_profile(profile)
    img = np.full((*geometry.shape, prof.n_features), np.nan, dtype=np.float32)
    if len(fs.indices):
        img[fs.indices[:, 0], fs.indices[:, 1]] = fs.features(prof)
    return img
