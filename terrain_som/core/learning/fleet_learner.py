"""FleetLearner: the paper's schedule on the fleet's trail, every robot's samples once.

Samples offered per robot go to a :class:`~terrain_som.core.learning.fleet.FleetTrail`
(kept once, durable) and are learned with ``partial_fit`` as they arrive; at every refit
point t (of the fleet's sample count) a fresh SOM is fitted on the first t samples of the
trail's (stamp, robot, seq) order, the rest of the trail applied in that order, what came
meanwhile in arrival order.  At a refit point the model is thus ``reconstruct(trail)``
whatever the arrival order.  The model is not saved: a start rebuilds it from the trail.
docs/design/fleet.md.
"""

from __future__ import annotations

import copy
import logging
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from terrain_som.core.descriptor import get_profile
from terrain_som.core.learning.fleet import FleetTrail, Offer
from terrain_som.core.learning.model_info import describe_model
from terrain_som.core.learning.refit import RefitResult, RefitWorker, fit_at_refit_point
from terrain_som.core.learning.schedule import (
    default_som_class,
    partial_fit_each,
    refit_due,
)
from terrain_som.core.learning.type_keeper import TypeKeeper
from terrain_som.core.som.settings import SomSettings

logger = logging.getLogger(__name__)


class FleetLearner:
    """One model learned from every robot's samples (thread-safe; the model is replaced).

    ``background``: refits in a thread (False: inline, deterministic, as on a local bus).
    ``model`` is the current SOM (never mutated once handed out), ``version`` counts its
    changes, ``n_samples`` the samples in the fleet's trail (all in the model).
    """

    def __init__(
        self,
        directory: str | Path,
        robots: Sequence[str],
        settings: SomSettings | None = None,
        profile: Any = None,
        *,
        background: bool = True,
        som_class: Any = None,
    ) -> None:
        self.profile = get_profile(profile)
        self.settings = SomSettings.build(settings)
        self._som_class = som_class or default_som_class(self.profile)
        self.directory = Path(directory)
        self.trail = FleetTrail(self.directory, robots, self.profile.dim)
        self._lock = threading.RLock()
        self._refits = RefitWorker(self._lock, background, False, lambda name, info: None)
        self.type_keeper = TypeKeeper(self.directory, self.settings.seed, self.settings.n_nodes)
        self.counters = dict.fromkeys(('accepted', 'duplicates', 'gaps', 'refits_done'), 0)
        self._arrived: list[np.ndarray] = []  # accepted since the running refit's snapshot
        self._closed = False
        self._refit_time = float('nan')
        with self._lock:
            _, X, _ = self.trail.load()
            self.model = self._new_som(self.settings.seed)
            partial_fit_each(self.model, X)  # at once; the refit below makes it the schedule's
            self.n_samples, self._base, self.version = len(X), 0, 1
            logger.info('fleet learner started in %s: %d samples', self.directory, len(X))
            self._maybe_refit()

    def _new_som(self, seed: int) -> Any:
        return self.settings.new_som(self._som_class, self.profile.dim, seed)

    # -- samples in ------------------------------------------------------------------
    def offer(self, robot: str, first_seq: int, stamps: np.ndarray, X: np.ndarray) -> Offer:
        """Store the new samples of ``robot`` (FleetTrail.offer) and learn them."""
        with self._lock:
            if self._closed:
                raise RuntimeError('fleet learner is closed')
            offer = self.trail.offer(robot, first_seq, stamps, X)
            self.counters['duplicates'] += offer.duplicates
            self.counters['gaps'] += offer.missing_from is not None
            if offer.accepted:
                new = np.asarray(X, dtype=np.float64).reshape(-1, self.profile.dim)
                new = new[len(new) - offer.accepted :]
                model = copy.deepcopy(self.model)
                partial_fit_each(model, new)
                self.model, self.n_samples = model, self.n_samples + offer.accepted
                self.version += 1
                self.counters['accepted'] += offer.accepted
                if self._refits.busy:
                    self._arrived.append(new)
                self._maybe_refit()
            return offer

    # -- the schedule ----------------------------------------------------------------
    def _maybe_refit(self) -> None:
        """Start the refit due at the fleet's sample count (lock held)."""
        t = refit_due(self.n_samples, self.settings, self._base)
        if self._closed or self._refits.busy or not t:
            return
        _, X, _ = self.trail.load()  # the snapshot: what arrives later is applied on adopt
        self._arrived = []
        logger.info('fleet refit started on %d of %d samples', t, len(X))
        self._refits.refit(t, lambda t: self._fit(t, X), self._adopt, self._failed)

    def _fit(self, t: int, X: np.ndarray) -> RefitResult:
        """Fit a fresh SOM on the first t samples of X, find its types, apply the rest."""

        def reference() -> tuple:
            with self._lock:
                return self.type_keeper.reference(self.model)

        r = fit_at_refit_point(self._new_som, self.settings, X[:t], t, self.type_keeper, reference)
        partial_fit_each(r.som, X[t:])
        return r

    def _failed(self) -> None:
        self._arrived = []

    def _adopt(self, r: RefitResult) -> None:
        """Make the refitted SOM the model, with the samples that arrived meanwhile."""
        som = r.som
        for new in self._arrived:
            partial_fit_each(som, new)
        self._arrived = []
        self.model, self._base = som, r.t
        self.version += 1
        self.type_keeper.adopt(r.types, r.lattice, self.version)
        self.counters['refits_done'] += 1
        self._refit_time = time.time()
        self._refits.done()
        logger.info(
            'fleet refit on %d samples done in %.2f s; %d samples',
            *(r.t, time.perf_counter() - r.began, self.n_samples),
        )
        self._maybe_refit()

    # -- model out -------------------------------------------------------------------
    def model_info(self) -> dict[str, Any]:
        """Describe the model as OnlineLearner.model_info does, plus the samples per robot."""
        with self._lock:
            done = (self.counters['refits_done'], self.type_keeper.types, self._refit_time)
            info = describe_model(self.model, self.settings, self.profile, *done, self._counts())
            info['refit'].pop('duration_s')  # (the fleet's refits are not timed)
            info['fleet'] = self.trail.counts()
            return info

    def _counts(self) -> dict[str, int]:
        return {'version': self.version, 'samples': self.n_samples, 'refit_point': self._base}

    def wait_for_refit(self, timeout: float | None = None) -> bool:
        """Block until no refit runs; False on timeout."""
        return self._refits.wait(timeout, self._adopt)

    def close(self, timeout: float | None = None) -> None:
        """Let a running refit finish (no new one starts), close the trail."""
        with self._lock:
            closing, self._closed = not self._closed, True
        if closing:  # (once)
            self.wait_for_refit(timeout)
            with self._lock:
                self.trail.close()

    def __enter__(self) -> FleetLearner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
