"""The learning schedule: refit points and model = reconstruct(trail).

Every descriptor is applied with ``partial_fit``; at every refit point t_j = min_samples +
j * retrain_every a fresh SOM seeded with ``refit_seed(seed, t)`` is fitted on the first
t descriptors.  docs/design/learner.md (schedule).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from terrain_som.core.descriptor import DescriptorProfile, get_profile
from terrain_som.core.som.settings import SomSettings


def refit_seed(seed: int, t: int) -> int:
    """Seed of the fresh SOM fitted at refit point t (deterministic in (seed, t))."""
    return int(np.random.SeedSequence([int(seed), int(t)]).generate_state(1)[0])


def last_refit_point(n: int, min_samples: int, retrain_every: int) -> int:
    """Largest refit point t_j = min_samples + j * retrain_every <= n, or 0 if none."""
    if n < min_samples:
        return 0
    return min_samples + ((n - min_samples) // retrain_every) * retrain_every


def refit_due(n: int, settings: Any, base: int) -> int:
    """Return the refit point due at ``n`` samples when the model's is ``base`` (0: none)."""
    t = last_refit_point(n, settings.min_samples, settings.retrain_every)
    return t if t > base else 0


def default_som_class(profile: str | DescriptorProfile | None = None) -> type:
    """Return the SOM engine of ``profile`` used unless another is given (imported on use).

    ``paper``: :class:`terrain_som.core.som.SelfOrganizingMap`; a scaled profile:
    :class:`terrain_som.core.som.scaled.ScaledSelfOrganizingMap` (its scaler is learned
    by ``fit`` from the trail prefix, so it too is a function of the trail).
    """
    from terrain_som.core.som.scaled import som_class_for

    return som_class_for(profile)


def partial_fit_each(som: Any, X: np.ndarray) -> None:
    """Apply the descriptors X (n, dim) in order with partial_fit.

    The engine's partial_fit is batching-invariant (a sequence gives the same model as its
    samples one by one; test_learning checks it), so one call is used.
    """
    if len(X):
        som.partial_fit(X)


def reconstruct(
    X: np.ndarray,
    settings: SomSettings | None = None,
    som_class: Any = None,
    profile: str | DescriptorProfile | None = None,
    **changes: Any,
) -> Any:
    """Return the model M(T) the learner converges to for trail descriptors X (n, dim).

    Fit at the last refit point, then ``partial_fit`` of the rest, one descriptor at a
    time; pure ``partial_fit`` below ``min_samples``.  ``settings`` with ``changes``
    (SomSettings fields) as the learner's; ``profile`` (default ``paper``) gives the
    descriptor layout and the engine.
    """
    s = SomSettings.build(settings, **changes)
    prof = get_profile(profile)
    som_class = som_class or default_som_class(prof)
    X = np.asarray(X, dtype=np.float64).reshape(-1, prof.dim)
    t = last_refit_point(len(X), s.min_samples, s.retrain_every)
    som = s.new_som(som_class, prof.dim, refit_seed(s.seed, t) if t else s.seed)
    if t:
        som.fit(X[:t], epochs=s.epochs)
    partial_fit_each(som, X[t:])
    return som
