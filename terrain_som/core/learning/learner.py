"""OnlineLearner: pairing, durable trail and the SOM kept learned (incremental + refits).

ROS-free core of the learner node: feature grids, poses and gait-cycle costs become
descriptors (pairing, in one stamp order by ordering), stored in the trail and learned
with ``partial_fit``; full refits (:mod:`.refit`) and terrain types (:mod:`.type_keeper`)
run in a background thread.  Costs c1 [W], c2 [m/s], c3 [rad^2]; poses in the map frame.
docs/design/learner.md.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import os
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from terrain_som.core.descriptor import DescriptorProfile, get_profile
from terrain_som.core.grid import GridGeometry, RollingWindow
from terrain_som.core.learning.model_info import describe_model
from terrain_som.core.learning.ordering import DEFAULT_WAIT_S, InputOrder, Released
from terrain_som.core.learning.pairing import Pairing, PoseOutcome
from terrain_som.core.learning.refit import RefitResult, RefitWorker, fit_at_refit_point
from terrain_som.core.learning.schedule import (
    default_som_class,
    partial_fit_each,
    refit_due,
)
from terrain_som.core.learning.state import StateDirectory, log_owner
from terrain_som.core.learning.trail import TrailError, TrailStore
from terrain_som.core.learning.type_keeper import TypeKeeper
from terrain_som.core.som.settings import SomSettings
from terrain_som.core.terrain_clustering import TerrainTypes, clustering_space

logger = logging.getLogger(__name__)

#: The feature grid of the default parameters: 40 m x 40 m at 0.1 m around the origin.
DEFAULT_GEOMETRY = GridGeometry(0.1, (-20.0, -20.0), (400, 400))
#: The learner's counters (:attr:`OnlineLearner.counters`), then its times (NaN: never).
COUNTS = (
    'samples_stored cycles cycles_without_cells refits_started refits_done refits_failed '
    'rebuilds saves save_failures resets cycles_paused cycles_discarded_at_pause '
    'descriptors_paused'
).split()
TIMES = ('last_save_time', 'last_refit_duration', 'last_refit_time')


class OnlineLearner:
    """Pairs features with gait-cycle costs, stores the trail durably, keeps the SOM learned.

    Thread-safe (one callback thread while a refit runs); :attr:`model` is replaced, never
    modified.  ``settings`` (``changes``: SomSettings fields replaced), ``k`` prototypes per
    prediction, ``geometry`` the feature grid's; ``on_event(name, info)``: see learner.md.
    """

    def __init__(
        self,
        state_dir: str | os.PathLike,
        settings: SomSettings | None = None,
        *,
        k: int = 3,
        footprint_radius: float = 0.15,
        max_cells_per_cycle: int = 20,
        background: bool = True,
        every_refit_point: bool = False,
        geometry: GridGeometry = DEFAULT_GEOMETRY,
        allow_post_contact: bool = True,
        history_s: float = 60.0,
        pairing_wait: float = DEFAULT_WAIT_S,
        features_by_stamp: bool = False,
        on_event: Callable[[str, dict], None] | None = None,
        som_class: Any = None,
        recentre_margin: float | None = None,
        profile: str | DescriptorProfile | None = None,
        **changes: Any,
    ) -> None:
        #: The descriptor profile learned (default ``paper``).
        self.profile = get_profile(profile)
        #: Records with ``owner``: each node of several learners in one process logs its own
        self.log = logging.LoggerAdapter(logger, {'owner': log_owner(state_dir)})
        #: The SOM's and the schedule's hyper-parameters.
        self.settings = SomSettings.build(settings, **changes)
        if isinstance(k, bool) or int(k) != k or k < 1:
            raise ValueError(f'k must be a positive integer, got {k!r}')
        self.k = int(k)
        self.background = bool(background)
        #: Refit every point, adopted as the trail reaches the next (docs/design/learner.md).
        self.every_refit_point = bool(every_refit_point)
        self.on_event = on_event
        self._som_class = som_class or default_som_class(self.profile)
        seed = self.settings.seed
        sweep = (footprint_radius, max_cells_per_cycle, seed, allow_post_contact, history_s)
        self.pairing = Pairing(geometry, *sweep, self.profile)
        #: Rolling pairing grid (None: the fixed ``geometry``).
        self.window = None if recentre_margin is None else RollingWindow(geometry, recentre_margin)
        self.features_by_stamp = bool(features_by_stamp)
        self.order = self._new_order(pairing_wait)
        extra = {} if self.profile.name == 'paper' else {'descriptor': self.profile.name}
        hyper = {**extra, **self.settings.as_dict()}
        self.state = StateDirectory(state_dir, self._som_class, hyper)
        self.state_dir = self.state.path

        self._lock = threading.RLock()
        self._refits = RefitWorker(self._lock, self.background, self.every_refit_point, self._emit)
        self._closed = False
        self._version = 0
        #: Terrain types of the current model's lattice.
        self.type_keeper = TypeKeeper(self.state_dir, seed, self.settings.n_nodes)
        self._counters = {**dict.fromkeys(COUNTS, 0), **dict.fromkeys(TIMES, float('nan'))}
        self.save_error: str | None = None  # the last save's error, None after a success
        self._learning = True  # False: paused, nothing is stored (set_learning)
        self._trail = TrailStore(self.state.trail_path, self.profile.dim)
        if self._trail.recovered is not None:
            self._emit('trail_recovered', {'recovery': self._trail.recovered})
        self._counters['samples_stored'] = len(self._trail)
        self._start_up()

    # -- helpers ---------------------------------------------------------------------
    @property
    def counters(self) -> dict[str, float]:
        """Learning, ordering and pairing counters (a copy)."""
        types = {'type_failures': self.type_keeper.failures}
        return {**self._counters, **types, **self.order.counters, **self.pairing.counters}

    @property
    def geometry(self) -> GridGeometry:
        """The pairing grid now (it moves with the robot when rolling)."""
        return self.pairing.geometry

    def _new_som(self, seed: int) -> Any:
        return self.settings.new_som(self._som_class, self.profile.dim, seed)

    def _emit(self, name: str, info: dict) -> None:
        if self.on_event is not None:
            try:
                self.on_event(name, info)
            except Exception:  # noqa: BLE001 - a faulty observer must not stop learning
                self.log.exception('on_event callback failed for %s', name)

    # -- start-up --------------------------------------------------------------------
    def _start_up(self) -> None:
        with self._lock:
            saved = self.state.load(len(self._trail), self._emit)
            if saved is None:
                self._model, self._n_applied, self._base = self._new_som(self.settings.seed), 0, 0
                rebuilt = len(self._trail) > 0 or self.state.model_path.exists()
                if rebuilt:
                    self._counters['rebuilds'] += 1
            else:
                self._model, self._n_applied, self._base = saved
                rebuilt = False
            missing = len(self._trail) - self._n_applied
            if missing:
                _, X = self._trail.load(self._n_applied)
                model = copy.deepcopy(self._model)
                partial_fit_each(model, X)
                self._model, self._n_applied = model, len(self._trail)
                self.log.info('applied %d trail descriptors missing from the model', missing)
            self._version = 1
            if saved is None or missing:
                self._save()
            if rebuilt:
                self._emit('rebuilt', {'n_samples': self._n_applied})
            self.log.info(
                'learner started in %s: %d descriptors, model based on refit point %d',
                *(self.state_dir, self._n_applied, self._base),
            )
            self._maybe_refit()
            self._maybe_identify()

    # -- terrain types ---------------------------------------------------------------
    def _maybe_identify(self) -> None:
        """Cluster a refitted model that has no types yet (a loaded one). Lock held."""
        if self.type_keeper.types is None:
            self.type_keeper.load(self._base, self._version)
        if self._closed or self._refits.thread is not None or self.type_keeper.types is not None:
            return
        if self._base <= 0 or not self._model.is_fitted:
            return
        protos, base = clustering_space(self._model), self._base

        def run() -> None:
            types = self.type_keeper.identify(protos, None, None)
            with self._lock:
                if types is not None and self._base == base:
                    self.type_keeper.adopt(types, protos, self._version)
                    self.type_keeper.save(self._base)
                self._refits.release()
                self._maybe_refit()

        self._refits.run('som-types', run)

    # -- persistence -----------------------------------------------------------------
    def _save(self) -> None:
        """Save the model and learner.json (lock held); a failure is noted in :attr:`save_error`.

        Learning goes on: the trail, written first, keeps every descriptor.
        """
        if not self._model.is_fitted:
            return
        try:
            self._counters['last_save_time'] = self.state.save(
                self._model, self._n_applied, self._base
            )
        except OSError as exc:
            self._counters['save_failures'] += 1
            if self.save_error is None:
                self.log.error('saving the model in %s failed: %s', self.state_dir, exc)
            self.save_error = f'{type(exc).__name__}: {exc}'
            return
        self.save_error = None
        self._counters['saves'] += 1

    def save(self) -> Path:
        """Save the model now (the trail is durable); return the directory, or raise OSError."""
        with self._lock:
            self._save()
            if self.save_error is not None:
                raise OSError(self.save_error)
            return self.state_dir

    def reset(self) -> Path:
        """Move the state aside to ``<state_dir>/reset-<UTC time>/``, start empty; return it."""
        with self._lock:
            self._closed = True  # no new refit starts meanwhile
        self.wait_for_refit()
        with self._lock:
            self._trail.close()
            aside = self.state.move_aside(self.type_keeper.path)
            self._trail = TrailStore(self.state.trail_path, self.profile.dim)
            self._model, self._n_applied, self._base = self._new_som(self.settings.seed), 0, 0
            self.type_keeper.clear()
            self._version += 1
            self._counters['samples_stored'] = 0
            self._counters['resets'] += 1
            self.order = self._new_order(self.order.wait_s)
            self.pairing.reset()
            self._closed = False
            self.log.info('learner state moved to %s; learning starts empty', aside)
            return aside

    # -- refit policy ----------------------------------------------------------------
    def _maybe_refit(self) -> None:
        """Start (or, if not background, run) the refit due at the current count. Lock held."""
        t = refit_due(self._n_applied, self.settings, self._base)
        if self._closed or self._refits.busy or not t:
            return
        self._counters['refits_started'] += 1
        self._emit('refit_started', {'target': t})
        epochs = self.settings.epochs
        self.log.info('refit started on the first %d descriptors (%d epochs)', t, epochs)
        self._refits.refit(t, self._fit, self._adopt, self._refit_failed)

    def _fit(self, t: int) -> RefitResult:
        """Fit a fresh SOM on the first t descriptors and find its types (no lock)."""
        _, X = self._trail.load(0, t)
        return fit_at_refit_point(self._new_som, self.settings, X, t, self.type_keeper, self._ref)

    def _ref(self) -> tuple:
        with self._lock:  # match with the lattice the previous types came from
            return self.type_keeper.reference(self._model)

    def _refit_failed(self) -> None:
        self._counters['refits_failed'] += 1

    def _adopt(self, r: RefitResult) -> None:
        """Make a refitted SOM the model: descriptors after t applied, types, save. Lock held."""
        som, t = r.som, r.t
        pending = self._n_applied - t
        if pending:
            partial_fit_each(som, self._trail.load(t, self._n_applied)[1])
        self._model, self._base = som, t
        self._version += 1
        # types of the old lattice mean nothing on the new one
        self.type_keeper.adopt(r.types, r.lattice, self._version)
        self.type_keeper.save(self._base)
        duration = time.perf_counter() - r.began
        self._counters['refits_done'] += 1
        self._counters['last_refit_duration'] = duration
        self._counters['last_refit_time'] = time.time()
        self._save()
        qe = self._qe_locked(None)
        self._refits.done()
        self.log.info(
            'refit on %d descriptors done in %.2f s (+%d applied incrementally); '
            '%d samples, quantization error %.4g',
            *(t, duration, pending, self._n_applied, qe),
        )
        info = {'target': t, 'pending': pending, 'duration': duration}
        self._emit('refit_done', {**info, 'quantization_error': qe, 'version': self._version})
        self._maybe_refit()

    # -- pause -----------------------------------------------------------------------
    @property
    def learning(self) -> bool:
        """False while paused (:meth:`set_learning`)."""
        return self._learning

    def set_learning(self, learning: bool) -> int:
        """Pause (False) or resume (True) storing; return the cycles the pause discarded.

        Once it has returned False nothing is stored until True; waiting cycles are discarded.
        """
        learning = bool(learning)
        with self._lock:
            discarded = 0
            if self._learning and not learning:
                discarded = self.order.discard_cycles()
                self._counters['cycles_discarded_at_pause'] += discarded
            dropped = f'; {discarded} gait cycles waiting for poses discarded' if discarded else ''
            if learning != self._learning:
                self.log.info(
                    'learning %s; %d descriptors in the trail%s',
                    *('resumed' if learning else 'paused', self._n_applied, dropped),
                )
            self._learning = learning
            return discarded

    # -- public API: data in ---------------------------------------------------------
    def _new_order(self, wait_s: float) -> InputOrder:
        return InputOrder(
            self.pairing, wait_s, on_pose=self._follow, features_by_stamp=self.features_by_stamp
        )

    def _follow(self, x: float, y: float) -> None:
        """Move a rolling pairing grid to follow the pose (x, y) [m] (the cells near it stay)."""
        if self.window is not None and self.window.update(x, y) is not None:
            self.pairing.move_to(self.window.geometry)

    def observe_features(self, feature_set: Any) -> None:
        """Take the latest feature grid (complete cells replace a cell's d_sa); see Pairing."""
        with self._lock:
            self.pairing.observe_features(feature_set)

    def observe_pose(self, stamp: float, x: float, y: float) -> PoseOutcome:
        """Take a base_link pose (stamp [s], x, y [m], map frame); a rolling grid follows it."""
        with self._lock:
            self._follow(x, y)
            return self.pairing.observe_pose(stamp, x, y)

    def add_gait_cycle(
        self, start: float, end: float, c1: float, c2: float, c3: float
    ) -> np.ndarray:
        """Pair the cycle's costs with the swept cells now (arrival order), store, learn; return d.

        c1 [W], c2 [m/s], c3 [rad^2] over [start, end) [s]; acknowledged (fsync'ed) on return.
        """
        with self._lock:
            if not self._learning:
                self._counters['cycles_paused'] += 1
                return np.empty((0, self.profile.dim))
            X = self.pairing.form_descriptors(start, end, c1, c2, c3)
            self._store_cycle(start, end, X)
            return X

    def _store_cycle(self, start: float, end: float, X: np.ndarray) -> None:
        with self._lock:
            self._counters['cycles'] += 1
            if len(X) == 0:
                self._counters['cycles_without_cells'] += 1
                self.log.warning(
                    'gait cycle [%.3f, %.3f) s swept no cell with features: nothing learned',
                    *(start, end),
                )
                return
        self.add_descriptors(np.full(len(X), float(end)), X)

    # -- public API: data in, in stamp order ------------------------------------------
    def _stored(self, released: Released) -> Released:
        """Store the released cycles; one not stored says why (``not_stored``: paused, error)."""
        for i, cycle in enumerate(released):
            why = None
            if not self._learning:
                self._counters['cycles_paused'] += 1
                why = 'paused'
            else:
                try:
                    self._store_cycle(cycle.start, cycle.end, cycle.X)
                except (TrailError, OSError) as exc:
                    why = f'{type(exc).__name__}: {exc}'
            if why is not None:
                released[i] = dataclasses.replace(cycle, not_stored=why)
        return released

    def submit_pose(self, stamp: float, x: float, y: float) -> Released:
        """Take a base_link pose (stamp [s], x, y [m], map frame); return the cycles stored."""
        with self._lock:
            return self._stored(self.order.submit_pose(stamp, x, y))

    def submit_features(self, feature_set: Any, stamp: float | None) -> Released:
        """Take a feature grid stamped with its data time [s] (None: not stamped); see ordering."""
        with self._lock:
            return self._stored(self.order.submit_features(feature_set, stamp))

    def submit_gait_cycle(
        self, start: float, end: float, c1: float, c2: float, c3: float
    ) -> Released:
        """Take a gait cycle's costs (c1 [W], c2 [m/s], c3 [rad^2] over [start, end) [s]).

        Paired and stored once its poses are there; paused, discarded (outcome ``'paused'``).
        """
        with self._lock:
            if not self._learning:
                self._counters['cycles_paused'] += 1
                return Released('paused')
            return self._stored(self.order.submit_cycle(start, end, c1, c2, c3))

    def set_pairing(
        self,
        footprint_radius: float | None = None,
        wait_s: float | None = None,
        max_cells_per_cycle: int | None = None,
    ) -> None:
        """Change the footprint radius [m], pairing wait [s] or cell cap at run time."""
        with self._lock:
            if footprint_radius is not None:
                self.pairing.sweep.radius = float(footprint_radius)
            if wait_s is not None:
                self.order.wait_s = float(wait_s)
            if max_cells_per_cycle is not None:
                self.pairing.max_cells_per_cycle = int(max_cells_per_cycle)

    def pairing_settings(self) -> dict[str, float | int]:
        """Return the pairing settings: footprint_radius [m], wait_s [s], max_cells_per_cycle."""
        with self._lock:
            return {
                'footprint_radius': self.pairing.sweep.radius,
                'wait_s': self.order.wait_s,
                'max_cells_per_cycle': self.pairing.max_cells_per_cycle,
            }

    def tick(self, elapsed: float) -> Released:
        """Advance the ordering's arrival clock by ``elapsed`` [s] (bounded waits)."""
        with self._lock:
            return self._stored(self.order.tick(elapsed))

    def flush_inputs(self) -> Released:
        """End of input: pair and store every cycle still waiting (called by close)."""
        with self._lock:
            if self._closed:
                return Released()
            return self._stored(self.order.flush())

    def add_descriptors(self, stamps: Iterable[float] | np.ndarray, X: np.ndarray) -> int:
        """Store descriptors X (n, dim) with stamps (n,) [s] and learn them; return the count.

        Trail append + fsync, ``partial_fit`` on a copy, swap, refit policy, save; paused:
        nothing is stored (``descriptors_paused``).
        """
        stamps = np.asarray(stamps, dtype=np.float64).reshape(-1)
        X = np.asarray(X, dtype=np.float64)
        if X.ndim == 1 and X.size == self.profile.dim:
            X = X.reshape(1, self.profile.dim)
        with self._lock:
            if self._closed:
                raise RuntimeError('learner is closed')
            if not self._learning:
                self._counters['descriptors_paused'] += len(X)
                return len(self._trail)
            # every_refit_point: the refit is adopted as the next point is reached
            after = lambda: len(self._trail) + len(X)  # noqa: E731
            self._refits.hold_for(after, self.settings.retrain_every, self._adopt)
            n_total = self._trail.append(stamps, X)  # validates shapes and finiteness
            if len(X) == 0:
                return n_total
            model = copy.deepcopy(self._model)
            partial_fit_each(model, X)
            self._model, self._n_applied = model, n_total
            self._version += 1
            self._counters['samples_stored'] = n_total
            self._maybe_refit()
            self._save()
            qe = self._qe_locked(X)
            self.log.info(
                'stored %d descriptors (%d in the trail); quantization error on them %.4g',
                *(len(X), n_total, qe),
            )
            info = {'n': len(X), 'n_samples': n_total, 'version': self._version}
            self._emit('stored', {**info, 'quantization_error': qe})
            return n_total

    # -- public API: model out -------------------------------------------------------
    @property
    def model(self) -> Any:
        """The current SelfOrganizingMap (never mutated after it has been handed out)."""
        return self._model

    @property
    def n_samples(self) -> int:
        """Number of descriptors in the trail (all of them are in the model)."""
        return self._n_applied

    @property
    def version(self) -> int:
        """Counter incremented on every model change (publish when it changes)."""
        return self._version

    @property
    def terrain_types(self) -> TerrainTypes | None:
        """Terrain types of the current model's prototypes (None before the first refit)."""
        return self.type_keeper.types

    def model_info(self) -> dict[str, Any]:
        """Describe the current model as JSON-able data (the core of /terrain_som/model_info).

        :func:`~terrain_som.core.learning.model_info.describe_model`.
        """
        with self._lock:
            c, types = self._counters, self.type_keeper.types
            counts = {
                'version': self._version,
                'samples': self._n_applied,
                'refit_point': self._base,
            }
            return describe_model(
                self._model,
                self.settings,
                self.profile,
                c['refits_done'],
                types,
                c['last_refit_time'],
                counts,
                c['last_refit_duration'],
            )

    @property
    def base(self) -> int:
        """Refit point the current model was fitted at (0: purely incremental)."""
        return self._base

    @property
    def refit_running(self) -> bool:
        """True while a background refit is in progress."""
        return self._refits.thread is not None

    def snapshot(self) -> tuple[int, Any]:
        """(version, model) taken together under the lock."""
        with self._lock:
            return self._version, self._model

    def trail(self, start: int = 0, stop: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Return copies of trail records [start, stop): stamps (m,) [s], descriptors (m, dim)."""
        return self._trail.load(start, stop)

    def _qe_locked(self, X: np.ndarray | None) -> float:
        if X is None:
            X = self._trail.load()[1]
        if len(X) == 0 or not self._model.is_fitted:
            return float('nan')
        return float(self._model.quantization_error(X))

    def quantization_error(self, window: int | None = None) -> float:
        """Mean quantization error of the model over the trail (or its last ``window``)."""
        with self._lock:
            n = len(self._trail)
            X = self._trail.load(0 if window is None else max(0, n - window))[1]
            return self._qe_locked(X)

    def predict(self, F: np.ndarray) -> np.ndarray:
        """Predict (c1, c2, c3) for d_sa rows F (m, 5) with the current model and k."""
        return self._model.predict(F, k=self.k, inputs=self.profile.feature_slice)

    def wait_for_refit(self, timeout: float | None = None) -> bool:
        """Block until no refit is running or due; return False on timeout."""
        return self._refits.wait(timeout, self._adopt)

    def close(self, timeout: float | None = None) -> None:
        """Pair what still waits, let a running refit finish (no new one starts), save, close."""
        self.flush_inputs()
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self.wait_for_refit(timeout)
        with self._lock:
            self._save()
            self._trail.close()

    def __enter__(self) -> OnlineLearner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
