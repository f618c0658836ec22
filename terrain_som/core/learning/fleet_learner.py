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

from terrain_som.core.descriptor import COST_FIELDS, FIELD_UNITS, get_profile
from terrain_som.core.learning.fleet import FleetTrail, Offer
from terrain_som.core.learning.refit import RefitResult, RefitWorker
from terrain_som.core.learning.schedule import (
    default_som_class,
    last_refit_point,
    partial_fit_each,
    refit_seed,
)
from terrain_som.core.learning.type_keeper import TypeKeeper
from terrain_som.core.som.settings import SomSettings
from terrain_som.core.terrain_clustering import clustering_space

logger = logging.getLogger(__name__)


class FleetLearner:
    """One model learned from every robot's samples (thread-safe; the model is replaced).

    ``background``: refits in a thread (False: inline, deterministic, as on a local bus).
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
            self._model = self._new_som(self.settings.seed)
            partial_fit_each(self._model, X)  # at once; the refit below makes it the schedule's
            self._n, self._base, self._version = len(X), 0, 1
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
                model = copy.deepcopy(self._model)
                partial_fit_each(model, new)
                self._model, self._n = model, self._n + offer.accepted
                self._version += 1
                self.counters['accepted'] += offer.accepted
                if self._refits.busy:
                    self._arrived.append(new)
                self._maybe_refit()
            return offer

    # -- the schedule ----------------------------------------------------------------
    def _maybe_refit(self) -> None:
        """Start the refit due at the fleet's sample count (lock held)."""
        if self._closed or self._refits.busy:
            return
        s = self.settings
        t = last_refit_point(self._n, s.min_samples, s.retrain_every)
        if t <= self._base:
            return
        _, X, _ = self.trail.load()  # the snapshot: what arrives later is applied on adopt
        self._arrived = []
        logger.info('fleet refit started on %d of %d samples', t, len(X))
        self._refits.refit(t, lambda t: self._fit(t, X), self._adopt, self._failed)

    def _fit(self, t: int, X: np.ndarray) -> RefitResult:
        """Fit a fresh SOM on the first t samples of X, find its types, apply the rest."""
        began = time.perf_counter()
        som = self._new_som(refit_seed(self.settings.seed, t))
        som.fit(X[:t], epochs=self.settings.epochs)
        fresh = np.array(clustering_space(som))
        with self._lock:
            previous, prev_protos = self.type_keeper.reference(self._model)
        types = self.type_keeper.identify(fresh, previous, prev_protos)
        partial_fit_each(som, X[t:])
        return RefitResult(som, t, fresh, types, began)

    def _failed(self) -> None:
        self._arrived = []

    def _adopt(self, r: RefitResult) -> None:
        """Make the refitted SOM the model, with the samples that arrived meanwhile."""
        som = r.som
        for new in self._arrived:
            partial_fit_each(som, new)
        self._arrived = []
        self._model, self._base = som, r.t
        self._version += 1
        self.type_keeper.adopt(r.types, r.lattice, self._version)
        self.counters['refits_done'] += 1
        self._refit_time = time.time()
        self._refits.done()
        logger.info(
            'fleet refit on %d samples done in %.2f s; %d samples',
            *(r.t, time.perf_counter() - r.began, self._n),
        )
        self._maybe_refit()

    # -- model out -------------------------------------------------------------------
    @property
    def model(self) -> Any:
        """The current SOM (never mutated after it is handed out)."""
        return self._model

    @property
    def version(self) -> int:
        """Incremented on every model change."""
        return self._version

    @property
    def n_samples(self) -> int:
        """Samples in the fleet's trail (all in the model)."""
        return self._n

    def model_info(self) -> dict[str, Any]:
        """Describe the model as OnlineLearner.model_info does, plus the samples per robot."""
        with self._lock:
            types, scaler = self.type_keeper.types, self._model.scaler_
            return {
                'version': int(self._version),
                'samples': int(self._n),
                'refit_point': int(self._base),
                'lattice': {'rows': self.settings.rows, 'cols': self.settings.cols},
                'fields': list(self.profile.fields),
                'units': {f: FIELD_UNITS[f] for f in self.profile.fields},
                'predicted': list(COST_FIELDS),
                'refit': {
                    'count': int(self.counters['refits_done']),
                    'finished_unix_s': None
                    if self._refit_time != self._refit_time
                    else round(self._refit_time, 3),
                },
                'terrain_types': None if types is None else types.to_dict(),
                'descriptor': self.profile.name,
                'scaler': None if scaler is None else scaler.to_dict(),
                'fleet': self.trail.counts(),
            }

    def wait_for_refit(self, timeout: float | None = None) -> bool:
        """Block until no refit runs; False on timeout."""
        return self._refits.wait(timeout, self._adopt)

    def close(self, timeout: float | None = None) -> None:
        """Let a running refit finish (no new one starts), close the trail."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self.wait_for_refit(timeout)
        with self._lock:
            self.trail.close()

    def __enter__(self) -> FleetLearner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
