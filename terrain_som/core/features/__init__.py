"""Exteroception: d_sa = (s1, s2, s3, a1, a2) per grid cell from RGB-D point clouds.

- :mod:`.colour`: packed colours, sRGB -> CIELAB a*, b* (a1, a2);
- :mod:`.shape`: covariance-eigenvalue shape features (s1, s2, s3), cell statistics;
- :mod:`.cells`: the feature grid that accumulates clouds per cell (numba kernels);
- :mod:`.cloud`: the /terrain_som/features point layout <-> cell features.
"""

from terrain_som.core.features.cells import FeatureGrid, FeatureSet
from terrain_som.core.features.colour import pack_rgb, rgb_to_ab, unpack_rgb
from terrain_som.core.features.shape import (
    CellStats,
    points_descriptor,
    points_features,
    shape_features,
)

__all__ = [
    'CellStats',
    'FeatureGrid',
    'FeatureSet',
    'pack_rgb',
    'points_descriptor',
    'points_features',
    'rgb_to_ab',
    'shape_features',
    'unpack_rgb',
]
