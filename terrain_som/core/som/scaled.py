"""A SOM over standardised descriptors: the scaling of a scaled descriptor profile.

:class:`ScaledSelfOrganizingMap` is the engine of :class:`SelfOrganizingMap` behind a
:class:`FeatureScaler` learned by ``fit``; prototypes are also given in descriptor units
(``raw_prototypes``).  docs/design/som.md (scaled profiles).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from terrain_som.core.descriptor import PROFILES, DescriptorProfile
from terrain_som.core.som.estimator import SelfOrganizingMap
from terrain_som.core.som.knn import knn_predict

#: A learned spread is never smaller than this fraction of the field's nominal spread
#: (a constant dimension, e.g. c3 on a flat-only trail, must not blow up the distances).
MIN_SCALE_FRACTION = 1e-3


@dataclass(frozen=True)
class FeatureScaler:
    """Per-dimension affine standardisation z = (x - centre) / scale (both (dim,))."""

    centre: np.ndarray
    scale: np.ndarray
    n_features: int

    @classmethod
    def nominal(cls, profile: DescriptorProfile) -> FeatureScaler:
        """Return the scaler before any data: the profile's nominal centre and spread."""
        c, s = profile.nominal()
        return cls(c, s, profile.n_features)

    @classmethod
    def from_data(cls, X: np.ndarray, profile: DescriptorProfile) -> FeatureScaler:
        """Mean and population standard deviation of the descriptors X (n, dim) per dimension.

        Non-finite values are ignored; a spread below ``MIN_SCALE_FRACTION`` of the
        nominal one (or a dimension without data) falls back to that floor (and the
        nominal centre).
        """
        X = np.asarray(X, dtype=np.float64).reshape(-1, profile.dim)
        c0, s0 = profile.nominal()
        ok = np.isfinite(X)
        n = ok.sum(axis=0)
        Xz = np.where(ok, X, 0.0)
        with np.errstate(invalid='ignore', divide='ignore'):
            mean = Xz.sum(axis=0) / n
            var = (np.where(ok, X - mean, 0.0) ** 2).sum(axis=0) / n
        centre = np.where(n > 0, mean, c0)
        scale = np.maximum(np.where(n > 0, np.sqrt(var), s0), MIN_SCALE_FRACTION * s0)
        return cls(centre, scale, profile.n_features)

    def transform(self, X: np.ndarray) -> np.ndarray:
        """(n, dim) scaled descriptors of X (n, dim) in descriptor units."""
        return (np.asarray(X, dtype=np.float64) - self.centre) / self.scale

    def inverse(self, Z: np.ndarray) -> np.ndarray:
        """(n, dim) descriptors in their units of scaled Z (n, dim)."""
        return np.asarray(Z, dtype=np.float64) * self.scale + self.centre

    def transform_features(self, F: np.ndarray) -> np.ndarray:
        """(..., n_features) scaled features of F (..., n_features) (NaN stays NaN)."""
        nf = self.n_features
        return (np.asarray(F, dtype=np.float64) - self.centre[:nf]) / self.scale[:nf]

    def to_dict(self) -> dict[str, list[float]]:
        """JSON-able form (centre, scale, n_features)."""
        return {
            'centre': [float(v) for v in self.centre],
            'scale': [float(v) for v in self.scale],
            'n_features': self.n_features,
        }


def calibrate_costs(prototypes: np.ndarray, Z: np.ndarray, n_features: int) -> np.ndarray:
    """Prototypes (M, dim) whose costs are the mean costs of the samples they win on features.

    ``Z`` (n, dim) are the (scaled) training descriptors; each sample goes to the prototype
    nearest in the first ``n_features`` dimensions (ties to the lowest index), and every
    prototype that wins at least one sample takes the mean of their cost dimensions (the
    others keep theirs).  Prediction is by features alone, so this makes each
    prototype predict what was measured where it answers, instead of a cost pulled by
    the lattice neighbourhood and by the cost noise the SOM also fits.
    """
    P = np.array(prototypes, dtype=np.float64)
    Z = np.asarray(Z, dtype=np.float64)
    pf = P[:, :n_features]
    best = np.empty(len(Z), dtype=np.int64)
    for start in range(0, len(Z), 4096):  # bounded memory: 4096 x M distances at a time
        z = Z[start : start + 4096, :n_features]
        d = (z * z).sum(1)[:, None] - 2.0 * z @ pf.T + (pf * pf).sum(1)[None, :]
        best[start : start + len(z)] = np.argmin(d, axis=1)
    count = np.bincount(best, minlength=len(P))
    won = count > 0
    for j in range(n_features, P.shape[1]):
        sums = np.bincount(best, weights=Z[:, j], minlength=len(P))
        P[won, j] = sums[won] / count[won]
    return P


class ScaledSelfOrganizingMap(SelfOrganizingMap):
    """The SOM of a scaled profile: the engine on standardised descriptors (module doc).

    Same constructor as :class:`SelfOrganizingMap`; ``dim`` defaults to the profile's
    (11 for ``extended``: s1 s2 s3 a1 a2 l1 r1 n1 c1 c2 c3).  Every method takes and
    returns descriptors and costs in their units.  ``fit`` ends with
    :func:`calibrate_costs` (module doc) unless ``calibrate`` is False.
    """

    profile: DescriptorProfile = PROFILES['extended']
    calibrate: bool = True

    def __init__(self, *args: Any, dim: int | None = None, **kwargs: Any) -> None:
        dim = self.profile.dim if dim is None else dim
        if dim != self.profile.dim:
            raise ValueError(
                f'profile {self.profile.name!r} has {self.profile.dim} dimensions, got dim={dim}'
            )
        super().__init__(*args, dim=dim, **kwargs)
        self.scaler_ = FeatureScaler.nominal(self.profile)

    # ------------------------------------------------------------------ training
    def fit(self, X: np.ndarray, epochs: int = 300) -> ScaledSelfOrganizingMap:
        """Learn the scaler from X (n, dim), then train on the scaled X (paper schedule)."""
        X = np.asarray(X, dtype=np.float64)
        if X.ndim == 2 and X.shape[1] == self.dim and X.shape[0] > 0:
            self.scaler_ = FeatureScaler.from_data(X, self.profile)
        Z = self.scaler_.transform(X) if X.ndim == 2 else X
        super().fit(Z, epochs=epochs)
        if self.calibrate and epochs:
            self._set_prototypes(calibrate_costs(self.prototypes, Z, self.profile.n_features))
        return self

    def partial_fit(self, X: np.ndarray) -> ScaledSelfOrganizingMap:
        """Continue training on X (dim,) or (n, dim), scaled by the current scaler."""
        super().partial_fit(self.scaler_.transform(X))
        return self

    def _two_nearest(self, X: np.ndarray, what: str):
        return super()._two_nearest(self.scaler_.transform(X), what)

    # ------------------------------------------------------------------ prediction
    @property
    def raw_prototypes(self) -> np.ndarray:
        """(rows * cols, dim) prototypes in descriptor units."""
        return self.scaler_.inverse(self.prototypes)

    @property
    def prediction_table(self) -> np.ndarray:
        """(rows * cols, dim): scaled features, costs in their units (see module doc)."""
        P = self.prototypes.copy()
        nf = self.profile.n_features
        P[:, nf:] = self.raw_prototypes[:, nf:]
        return P

    def feature_space(self, F: np.ndarray) -> np.ndarray:
        """Features (..., n_features) in their units, scaled as prediction_table's."""
        return self.scaler_.transform_features(F)

    def predict(
        self,
        F: np.ndarray,
        k: int = 3,
        inputs: slice | None = None,
        return_distance: bool = False,
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Costs (m, 3) in their units for features F (m, n_features) in their units.

        ``inputs`` must be the profile's feature slice (or None); the distance returned
        with ``return_distance`` is in the scaled space.
        """
        self._require_fitted('predict')
        nf = self.profile.n_features
        if inputs is not None and (inputs.start or 0, inputs.stop) != (0, nf):
            raise ValueError(f'a scaled SOM predicts from its {nf} features, got inputs={inputs}')
        return knn_predict(
            self.prediction_table,
            self.scaler_.transform_features(F),
            k=k,
            inputs=slice(0, nf),
            return_distance=return_distance,
        )

    # ------------------------------------------------------------------ persistence
    def extra_state_arrays(self) -> dict[str, np.ndarray]:
        """Return the scaler's arrays, saved beside the engine's in the model file."""
        return {'scaler_centre': self.scaler_.centre, 'scaler_scale': self.scaler_.scale}

    def restore_extra_state(self, arrays: dict[str, np.ndarray]) -> None:
        """Read the scaler back from the model file's arrays (ValueError if absent)."""
        if 'scaler_centre' not in arrays or 'scaler_scale' not in arrays:
            raise ValueError('the model file has no scaler (not a scaled SOM)')
        c = np.asarray(arrays['scaler_centre'], dtype=np.float64)
        s = np.asarray(arrays['scaler_scale'], dtype=np.float64)
        if c.shape != (self.dim,) or s.shape != (self.dim,) or not np.all(s > 0):
            raise ValueError(f'scaler of shape {c.shape}/{s.shape}, need ({self.dim},) > 0')
        self.scaler_ = FeatureScaler(c, s, self.profile.n_features)


def som_class_for(profile: str | DescriptorProfile | None) -> type:
    """Return the SOM engine class of a profile (scaled: :class:`ScaledSelfOrganizingMap`)."""
    from terrain_som.core.descriptor import get_profile

    prof = get_profile(profile)
    if not prof.scaled:
        return SelfOrganizingMap
    if prof is ScaledSelfOrganizingMap.profile:
        return ScaledSelfOrganizingMap
    return type(f'Scaled_{prof.name}', (ScaledSelfOrganizingMap,), {'profile': prof})
