"""The descriptor layout: field names, dimensions and slices, in one place.

The paper's training descriptor is d = (d_sa, c1, c2, c3), d_sa = (s1, s2, s3, a1, a2):
shape features (dimensionless, [0, 1]) and mean CIELAB a*, b*; c1 [W] mean power,
c2 [m/s] mean forward velocity, c3 [rad^2] roll variance per gait cycle.  Profiles
(:data:`PROFILES`): ``paper`` (d as above, unnormalised) and ``extended`` (+ lightness
l1, roughness r1, inclination n1; its SOM works on scaled dimensions).  The nodes'
profile is the ``descriptor`` parameter (config/terrain_som.yaml).
"""

from __future__ import annotations

from dataclasses import dataclass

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
    'l1': 'CIELAB L*',
    'r1': 'm',
    'n1': 'rad',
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

#: Features the feature grid computes beyond d_sa: l1 the mean CIELAB L* of the cell's
#: points, r1 [m] their roughness sqrt(l3) (the spread across the best-fitting plane:
#: unlike s1..s3 it keeps the scale, so steps of blocks differ from a smooth slope), n1
#: [rad] the inclination of that plane (angle of its normal from the map's z axis:
#: s1..s3 are rotation invariant, so a slope looks flat to them).
EXTRA_FEATURE_FIELDS: tuple[str, ...] = ('l1', 'r1', 'n1')
#: Every feature the feature grid computes, in this order (d_sa first).
ALL_FEATURE_FIELDS: tuple[str, ...] = FEATURE_FIELDS + EXTRA_FEATURE_FIELDS

#: Nominal (centre, spread) of every field, in its unit: the scaling of a scaled profile
#: before it has learned statistics from a trail (the simulator's yard spans about these).
NOMINAL_SCALE: dict[str, tuple[float, float]] = {
    's1': (0.3, 0.2),
    's2': (0.4, 0.25),
    's3': (0.3, 0.2),
    'a1': (0.0, 15.0),
    'a2': (10.0, 15.0),
    'l1': (50.0, 20.0),
    'r1': (0.005, 0.005),
    'n1': (0.1, 0.1),
    'c1': (11.5, 1.0),
    'c2': (0.05, 0.02),
    'c3': (2e-4, 2e-4),
}


@dataclass(frozen=True)
class DescriptorProfile:
    """A descriptor layout: its feature fields (then the costs) and whether it is scaled.

    ``scaled`` False: the SOM sees the raw values (the paper); True: every dimension is
    standardised by statistics of the trail (see :mod:`terrain_som.core.som.scaled`).
    """

    name: str
    feature_fields: tuple[str, ...]
    scaled: bool

    @property
    def fields(self) -> tuple[str, ...]:
        """All descriptor fields: features then costs."""
        return self.feature_fields + COST_FIELDS

    @property
    def n_features(self) -> int:
        """Number of feature (prediction input) dimensions."""
        return len(self.feature_fields)

    @property
    def dim(self) -> int:
        """Descriptor dimensions (features + 3 costs)."""
        return self.n_features + N_COSTS

    @property
    def feature_slice(self) -> slice:
        """Slice of a descriptor holding the features."""
        return slice(0, self.n_features)

    @property
    def cost_slice(self) -> slice:
        """Slice of a descriptor holding the costs."""
        return slice(self.n_features, self.dim)

    @property
    def feature_columns(self) -> list[int]:
        """Columns of :data:`ALL_FEATURE_FIELDS` that make this profile's features."""
        return [ALL_FEATURE_FIELDS.index(f) for f in self.feature_fields]

    def select(self, features: np.ndarray) -> np.ndarray:
        """(..., n_features) of (..., len(ALL_FEATURE_FIELDS)) features of every field."""
        f = np.asarray(features)
        if f.shape[-1] == self.n_features and self.feature_fields == ALL_FEATURE_FIELDS:
            return f
        return f[..., self.feature_columns]

    def nominal(self) -> tuple[np.ndarray, np.ndarray]:
        """(centre, spread) (dim,) of :data:`NOMINAL_SCALE` for this profile's fields."""
        c = np.array([NOMINAL_SCALE[f][0] for f in self.fields])
        s = np.array([NOMINAL_SCALE[f][1] for f in self.fields])
        return c, s


#: The descriptor profiles by name (:func:`get_profile` of None is ``paper``; the nodes
#: use the ``descriptor`` parameter, config/terrain_som.yaml).
PROFILES: dict[str, DescriptorProfile] = {
    'paper': DescriptorProfile('paper', FEATURE_FIELDS, False),
    'extended': DescriptorProfile('extended', ALL_FEATURE_FIELDS, True),
}
#: The profile of the paper.
PAPER = PROFILES['paper']


def get_profile(profile: str | DescriptorProfile | None) -> DescriptorProfile:
    """Return the profile named ``profile`` (None: ``paper``); ValueError names the known ones."""
    if profile is None:
        return PAPER
    if isinstance(profile, DescriptorProfile):
        return profile
    try:
        return PROFILES[profile]
    except KeyError:
        raise ValueError(
            f'unknown descriptor profile {profile!r}; expected one of {", ".join(PROFILES)}'
        ) from None


def feature_cloud_dtype(profile: str | DescriptorProfile | None = None) -> np.dtype:
    """Point layout of /terrain_som/features for ``profile``.

    ``paper``: :data:`FEATURE_CLOUD_DTYPE` itself; another profile adds its extra
    feature fields by name after the d_sa fields (before ``count``), so a consumer that
    reads the paper's fields by name reads either layout.
    """
    prof = get_profile(profile)
    extra = [f for f in prof.feature_fields if f not in FEATURE_FIELDS]
    if not extra:
        return FEATURE_CLOUD_DTYPE
    return np.dtype(
        [('x', '<f4'), ('y', '<f4'), ('z', '<f4')]
        + [(name, '<f4') for name in FEATURE_FIELDS + tuple(extra)]
        + [('count', '<u4')]
    )


def as_feature_image(feature_image: np.ndarray) -> np.ndarray:
    """Return ``feature_image`` as float64 (ny, nx, n) features per cell, or raise naming it."""
    image = np.asarray(feature_image, dtype=np.float64)
    if image.ndim != 3 or image.shape[2] < 1:
        raise ValueError(
            f'feature_image must be (ny, nx, n_features) ({N_FEATURES}: d_sa), got {image.shape}'
        )
    return image
