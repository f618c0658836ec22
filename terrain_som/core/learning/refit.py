"""RefitWorker: runs the learner's full refits (and type clusterings) off the callback thread.

One job at a time, in a daemon thread (or inline when not background); with
``every_refit_point`` a finished refit is held until the learner adopts it.
docs/design/learner.md.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class RefitResult:
    """A refit done: the fitted SOM, its refit point, its prototypes, their types."""

    som: Any
    t: int
    lattice: np.ndarray  # prototypes in descriptor units (the types were found on them)
    types: Any
    began: float  # time.perf_counter() when the refit began


class RefitWorker:
    """The running job, the refit point it fits and a finished refit not yet adopted.

    Shares the learner's lock; every method but the job itself is called with it held.
    """

    def __init__(
        self,
        lock: threading.RLock,
        background: bool,
        every_refit_point: bool,
        emit: Callable[[str, dict], None],
    ) -> None:
        self.idle = threading.Condition(lock)
        self.emit = emit  # the learner's event callback
        self.background = bool(background)
        self.every_refit_point = bool(every_refit_point)
        self.thread: threading.Thread | None = None
        self.target = 0  # refit point being fitted (0: none)
        self.finished: RefitResult | None = None  # done, not adopted yet (every_refit_point)

    @property
    def busy(self) -> bool:
        """A job runs or a finished refit waits to be adopted."""
        return self.thread is not None or self.finished is not None

    def run(self, name: str, job: Callable[[], None]) -> None:
        """Run ``job`` in a thread called ``name`` (background) or now; it calls :meth:`done`."""
        if self.background:
            self.thread = threading.Thread(target=job, name=name, daemon=True)
            self.thread.start()
        else:
            self.thread = threading.current_thread()
            job()

    def release(self) -> None:
        """Mark the running job over (waiters wake when the lock is released)."""
        self.thread = None
        self.idle.notify_all()

    def done(self) -> None:
        """Mark the refit over: adopted or failed (nothing is held)."""
        self.target, self.finished = 0, None
        self.release()

    def refit(
        self,
        t: int,
        fit: Callable[[int], RefitResult],
        adopt: Callable[[RefitResult], None],
        failed: Callable[[], None],
    ) -> None:
        """Start the refit at point ``t``: ``fit(t)`` unlocked, then ``adopt`` (or hold) it.

        A failure calls ``failed()`` (lock held) and emits 'refit_failed'.
        """
        self.target = t

        def job() -> None:
            try:
                result = fit(t)
            except Exception as exc:  # noqa: BLE001 - reported, the live model stays
                with self.idle:
                    failed()
                    self.done()
                logger.exception('refit on %d descriptors failed; keeping the current model', t)
                self.emit('refit_failed', {'target': t, 'error': str(exc)})
                return
            with self.idle:
                if self.every_refit_point:  # adopted when the trail reaches the next point
                    self.finished = result
                    self.release()
                else:
                    adopt(result)

        self.run(f'som-refit-{t}', job)

    def hold_for(
        self, n: Callable[[], int], retrain_every: int, adopt: Callable[[RefitResult], None]
    ) -> None:
        """Adopt the refit before the trail passes the next refit point (every_refit_point).

        ``n()``: the trail length after the store to come; a running refit is waited for.
        """
        while self.every_refit_point and self.target and n() >= self.target + retrain_every:
            if self.finished is not None:
                adopt(self.finished)
            elif self.thread is not None and self.thread.is_alive():
                self.idle.wait(1.0)  # releases the lock for the refit to finish
            else:
                break

    def wait(self, timeout: float | None, adopt: Callable[[RefitResult], None]) -> bool:
        """Block until no job runs and nothing waits (adopting it); False on timeout."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self.idle:
            while self.busy:
                if self.finished is not None:
                    adopt(self.finished)
                    continue
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return False
                self.idle.wait(remaining)
            return True


def fit_at_refit_point(
    new_som: Callable[[int], Any],
    settings: Any,
    X: np.ndarray,
    t: int,
    keeper: Any,
    reference: Callable[[], tuple],
) -> RefitResult:
    """Fit a fresh SOM (the seed of refit point t) on X, and find its terrain types.

    ``new_som(seed)`` makes the SOM; ``keeper`` (a TypeKeeper) numbers the types after
    ``reference()``, its (types, lattice) of the model now (read under the learner's lock).
    """
    from terrain_som.core.learning.schedule import refit_seed
    from terrain_som.core.terrain_clustering import clustering_space

    began = time.perf_counter()
    som = new_som(refit_seed(settings.seed, t))
    som.fit(X, epochs=settings.epochs)
    fresh = np.array(clustering_space(som))
    previous, prev_protos = reference()
    return RefitResult(som, t, fresh, keeper.identify(fresh, previous, prev_protos), began)
