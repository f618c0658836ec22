"""The descriptor layout: field names, dimensions and slices, in one place.

A training descriptor of the paper is d = (d_sa, c1, c2, c3) with the exteroceptive part
d_sa = (s1, s2, s3, a1, a2):

- s1, s2, s3: linearity, planarity, scattering of the cell's point covariance
  (dimensionless, in [0, 1]);
- a1, a2: mean CIELAB a*, b* of the cell's points (CIELAB units);
- c1 [W] mean power, c2 [m/s] mean forward velocity, c3 [rad^2] roll variance over one
  gait cycle.

Every module that names descriptor fields, counts them or slices a descriptor uses the
names below; the /terrain_som/features point layout (:data:`FEATURE_CLOUD_DTYPE`) is
built from them too.
"""

from __future__ import annotations

import numpy as np

#: Exteroceptive features d_sa, in descriptor order (prediction inputs).
FEATURE_FIELDS: tuple[str, ...] = ('s1', 's2', 's3', 'a1', 'a2')
#: Proprioceptive costs, in descriptor order (what the SOM predicts).
COST_FIELDS: tuple[str, ...] = ('c1', 'c2', 'c3')
#: Units of the costs.
COST_UNITS: tuple[str, ...] = ('W', 'm/s', 'rad^2')
#: Unit of every descriptor field ('1': dimensionless).
FIELD_UNITS: dict[str, str] = {
    's1': '1',
    's2': '1',
    's3': '1',
    'a1': 'CIELAB a*',
    'a2': 'CIELAB b*',
    'c1': 'W',
    'c2': 'm/s',
    'c3': 'rad^2',
}
#: All descriptor fields: d = (d_sa, c1, c2, c3).
FIELDS: tuple[str, ...] = FEATURE_FIELDS + COST_FIELDS
#: Number of features (5), costs (3) and descriptor dimensions (8).
N_FEATURES, N_COSTS, DIM = len(FEATURE_FIELDS), len(COST_FIELDS), len(FIELDS)
#: Slice of a descriptor holding d_sa.
FEATURE_SLICE = slice(0, N_FEATURES)
#: Slice of a descriptor holding the costs.
COST_SLICE = slice(N_FEATURES, DIM)
#: Index of the shape features (s1, s2, s3) and of the colour features (a1, a2) in d_sa.
SHAPE_SLICE = slice(0, 3)
COLOUR_SLICE = slice(3, 5)

#: Layout of one point of the /terrain_som/features cloud: cell centre x, y [m] in the
#: map frame, mean height z [m], the d_sa fields (float32) and the cell's point count.
FEATURE_CLOUD_DTYPE = np.dtype(
    [('x', '<f4'), ('y', '<f4'), ('z', '<f4')]
    + [(name, '<f4') for name in FEATURE_FIELDS]
    + [('count', '<u4')]
)
