"""Online learning of the traversal-cost SOM: pairing, durable trail, incremental + refit.

ROS-free core of the learner node.  It turns the stream of feature grids, poses and gait
cycle costs into training descriptors d = (s1, s2, s3, a1, a2, c1, c2, c3), stores them
durably (:class:`terrain_som.core.learning.trail.TrailStore`) and keeps a SOM learned from them.

Pairing (one descriptor per swept cell)
---------------------------------------
The robot's footprint is a disc of radius ``footprint_radius`` [m] (default 0.15 m)
centred on base_link's (x, y) in the map frame.  A grid cell is *swept* in a gait cycle
[start, end) when its centre lies within the radius of the path the disc centre travelled
in that window; the path is the polyline through the poses of the window, linearly
interpolated in time at the window borders, and the distance is computed exactly to each
segment, so no cell is skipped whatever the pose rate (50 Hz or sparse).

For every swept cell the training descriptor is the cell's d_sa *as it was known before
the footprint first touched it* (snapshot taken by :meth:`OnlineLearner.observe_pose` at
the moment the cell enters the footprint: once the robot stands on a cell, the legs
occlude it and its features degrade), concatenated with the cycle's (c1, c2, c3).  A cell
that stays covered across a cycle boundary keeps its entry snapshot; a cell that leaves
and re-enters the footprint gets a new snapshot at re-entry.  Where no complete snapshot
exists (the cell had no complete features at contact), the latest complete features are
used instead (``allow_post_contact``, counted in ``counters['post_contact_cells']``);
cells without any complete features are skipped.  Cells already used in an earlier cycle
are used again when swept again (the robot walked on them again; that is new evidence).
At most ``max_cells_per_cycle`` descriptors are formed per cycle, chosen by a seeded even
subsample of the cells in order of first contact (stride n/m with a random offset drawn
from a generator seeded by (seed, cycle start stamp)), so a cycle with a large swept area
does not dominate the trail.  Every descriptor of a cycle carries the cycle's end stamp.

Training descriptors and the costmap's prediction inputs thus share one feature
definition (the feature grid's per-cell d_sa) and one spatial scale (one grid cell).

Learning schedule and the reconstruction rule
---------------------------------------------
Every new descriptor updates the live SOM with ``partial_fit``, one descriptor at a time
in trail order (so the result does not depend on how descriptors were batched).  Refit
points are the trail lengths t_j = min_samples + j * retrain_every (j = 0, 1, ...): when
the trail reaches one, a fresh SOM seeded with ``refit_seed(seed, t)`` is fitted with the
paper's schedule (``epochs`` epochs) on the first t descriptors in a background thread;
the descriptors that arrived meanwhile are then applied with ``partial_fit`` and the new
model is swapped in under a lock.  If several refit points pass during one refit, only the
latest one is run next.  Hence, once no refit is pending, the model is exactly

    M(T) = partial_fit(fit(SOM(refit_seed(seed, t)), T[:t]), T[t:])   with t the largest
           refit point <= |T|,   or   partial_fit(SOM(seed), T)   if |T| < min_samples,

which :func:`reconstruct` computes.  It is deterministic given the seed, so after a kill
(also during a background refit) and a restart the learner reaches the same model once
:meth:`OnlineLearner.wait_for_refit` returns (the interim model may differ while the
interrupted refit re-runs).

State directory
---------------
``trail.bin`` (the trail), ``model.npz`` (the SOM engine's atomic save) and
``learner.json`` (how many trail records the model holds, which refit point it is based on,
the SHA-256 of the model file and the hyper-parameters).  Start-up loads the trail, then the
model; if the model file does not load it is moved to ``model.npz.corrupt-<ts>`` with an
error and the model is rebuilt from the trail; if learner.json does not match the model
file or the hyper-parameters changed, the model is rebuilt too; if the model is behind the
trail (crash between the trail append and the model save) the missing descriptors are
applied with ``partial_fit``; a due refit is started.  A rebuild starts from ``SOM(seed)``
fed the whole trail with ``partial_fit`` (a usable interim model, fast) and relies on the
background refit to reach M(T).
"""

from __future__ import annotations

import copy
import hashlib
import json
import logging
import math
import os
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from terrain_som.core.terrains import COSTS, FEATURES
from terrain_som.core.learning.trail import TrailStore, unique_backup_path

logger = logging.getLogger("terrain_som.core.learning.learner")

TRAIL_FILE = "trail.bin"
MODEL_FILE = "model.npz"
META_FILE = "learner.json"
META_VERSION = 1
#: Poses closer than this share of a cell to the last kept pose are skipped ...
POSE_STEP = 0.25
#: ... unless they are this much later [s] (so a standing robot's pose stays fresh).
POSE_STEP_S = 1.0
_EPS = 1e-9  # [m] tolerance of the "centre within the radius" test


# --------------------------------------------------------------------------------------
# Footprint sweep
# --------------------------------------------------------------------------------------

class FootprintSweep:
    """Cells of a regular grid whose centres the footprint disc covers along a path.

    ``radius`` [m] of the disc; grid geometry: ``resolution`` [m], ``origin`` (x0, y0) [m]
    = corner of cell (0, 0) in the map frame, ``shape`` (ny, nx).  Cell (row, col) =
    (iy, ix) has its centre at (x0 + (ix + 0.5) res, y0 + (iy + 0.5) res).  Cells outside
    the shape are never returned.
    """

    def __init__(self, radius: float = 0.15, resolution: float = 0.1,
                 origin: tuple[float, float] = (0.0, 0.0),
                 shape: tuple[int, int] = (100, 100)) -> None:
        radius = float(radius)
        if not (math.isfinite(radius) and radius > 0):
            raise ValueError(f"footprint radius must be a positive number of metres, got {radius}")
        self.radius = radius
        self.set_grid_geometry(resolution, origin, shape)

    def set_grid_geometry(self, resolution: float, origin: tuple[float, float],
                          shape: tuple[int, int]) -> None:
        """Set the grid: resolution [m], origin (x0, y0) [m] of cell (0, 0)'s corner, (ny, nx)."""
        resolution = float(resolution)
        if not (math.isfinite(resolution) and resolution > 0):
            raise ValueError(f"resolution must be a positive number of metres, got {resolution}")
        x0, y0 = (float(v) for v in origin)
        if not (math.isfinite(x0) and math.isfinite(y0)):
            raise ValueError(f"grid origin must be finite, got {origin}")
        ny, nx = (int(v) for v in shape)
        if ny <= 0 or nx <= 0:
            raise ValueError(f"grid shape must be positive (ny, nx), got {shape}")
        self.resolution, self.origin, self.shape = resolution, (x0, y0), (ny, nx)

    def _candidates(self, xmin: float, xmax: float, ymin: float, ymax: float):
        res, (x0, y0), (ny, nx) = self.resolution, self.origin, self.shape
        r = self.radius
        ix0 = max(0, int(math.floor((xmin - r - x0) / res - 0.5)))
        ix1 = min(nx - 1, int(math.ceil((xmax + r - x0) / res - 0.5)))
        iy0 = max(0, int(math.floor((ymin - r - y0) / res - 0.5)))
        iy1 = min(ny - 1, int(math.ceil((ymax + r - y0) / res - 0.5)))
        if ix1 < ix0 or iy1 < iy0:
            return np.empty((0, 2), dtype=np.int64), np.empty((0, 2))
        iy, ix = np.mgrid[iy0:iy1 + 1, ix0:ix1 + 1]
        cells = np.stack([iy.ravel(), ix.ravel()], axis=1).astype(np.int64)
        centres = np.stack([x0 + (cells[:, 1] + 0.5) * res, y0 + (cells[:, 0] + 0.5) * res],
                           axis=1)
        return cells, centres

    def segment(self, p0: tuple[float, float], p1: tuple[float, float]
                ) -> tuple[np.ndarray, np.ndarray]:
        """Cells covered while the disc centre moves from p0 to p1 [m], in order of contact.

        Returns (cells (M, 2) int (row, col), u (M,)) where u in [0, 1] is the fraction of
        the segment at which the disc first covers the cell centre.
        """
        ax, ay = float(p0[0]), float(p0[1])
        bx, by = float(p1[0]), float(p1[1])
        cells, c = self._candidates(min(ax, bx), max(ax, bx), min(ay, by), max(ay, by))
        if len(cells) == 0:
            return cells, np.empty(0)
        dx, dy = bx - ax, by - ay
        length2 = dx * dx + dy * dy
        r2 = (self.radius + _EPS) ** 2
        wx, wy = c[:, 0] - ax, c[:, 1] - ay
        if length2 == 0.0:
            inside = wx * wx + wy * wy <= r2
            return cells[inside], np.zeros(int(inside.sum()))
        proj = (wx * dx + wy * dy) / length2  # along-segment parameter of the foot point
        perp2 = np.maximum(wx * wx + wy * wy - (proj * proj) * length2, 0.0)
        t = np.clip(proj, 0.0, 1.0)
        ex, ey = wx - t * dx, wy - t * dy
        inside = ex * ex + ey * ey <= r2
        half = np.sqrt(np.maximum(r2 - perp2, 0.0) / length2)
        u = np.clip(proj - half, 0.0, 1.0)[inside]
        cells = cells[inside]
        order = np.lexsort((cells[:, 1], cells[:, 0], np.round(u, 9)))  # ties: row-major
        return cells[order], u[order]

    def disc(self, x: float, y: float) -> np.ndarray:
        """Cells (M, 2) (row, col) whose centres the disc at (x, y) [m] covers."""
        return self.segment((x, y), (x, y))[0]

    def path(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cells swept along the polyline xy (P, 2) [m], each once, in order of first contact.

        Returns (cells (M, 2) int (row, col), segment (M,) int): the index of the polyline
        segment (from point i to i + 1; 0 for a single point) that first covers the cell.
        """
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if len(xy) == 0:
            return np.empty((0, 2), dtype=np.int64), np.empty(0, dtype=np.int64)
        if not np.all(np.isfinite(xy)):
            raise ValueError("path points must be finite")
        segs = [(xy[0], xy[0])] if len(xy) == 1 else list(zip(xy[:-1], xy[1:]))
        seen: set[tuple[int, int]] = set()
        out: list[tuple[int, int]] = []
        seg_of: list[int] = []
        for k, (a, b) in enumerate(segs):
            cells, _ = self.segment(a, b)
            for row, col in cells.tolist():
                if (row, col) not in seen:
                    seen.add((row, col))
                    out.append((row, col))
                    seg_of.append(k)
        return (np.array(out, dtype=np.int64).reshape(-1, 2),
                np.array(seg_of, dtype=np.int64))


# --------------------------------------------------------------------------------------
# Reconstruction rule
# --------------------------------------------------------------------------------------

def refit_seed(seed: int, t: int) -> int:
    """Seed of the fresh SOM fitted at refit point t (deterministic in (seed, t))."""
    return int(np.random.SeedSequence([int(seed), int(t)]).generate_state(1)[0])


def last_refit_point(n: int, min_samples: int, retrain_every: int) -> int:
    """Largest refit point t_j = min_samples + j * retrain_every <= n, or 0 if none."""
    if n < min_samples:
        return 0
    return min_samples + ((n - min_samples) // retrain_every) * retrain_every


def _default_som_class():
    from terrain_som.core.som.estimator import SelfOrganizingMap
    return SelfOrganizingMap


def _partial_fit_each(som: Any, X: np.ndarray) -> None:
    """Apply X (n, 8) in order with partial_fit.

    The engine's partial_fit is batching-invariant (a sequence gives the same model as its
    samples one by one; test_learning checks it), so one call is used.
    """
    if len(X):
        som.partial_fit(X)


def reconstruct(X: np.ndarray, rows: int = 10, cols: int = 10, gain: float = 10.0,
                learning_rate: float = 0.99, gain_decay: float = 0.05, epochs: int = 300,
                min_samples: int = 50, retrain_every: int = 100, seed: int = 0,
                som_class: Any = None) -> Any:
    """Return the model M(T) the learner converges to for trail descriptors X (n, 8).

    See the module docstring: fit at the last refit point, then ``partial_fit`` of the rest,
    one descriptor at a time; pure ``partial_fit`` below ``min_samples``.
    """
    som_class = som_class or _default_som_class()
    X = np.asarray(X, dtype=np.float64).reshape(-1, 8)
    t = last_refit_point(len(X), min_samples, retrain_every)
    hyper = dict(rows=rows, cols=cols, dim=8, gain=gain, learning_rate=learning_rate,
                 gain_decay=gain_decay)
    if t:
        som = som_class(seed=refit_seed(seed, t), **hyper)
        som.fit(X[:t], epochs=epochs)
    else:
        som = som_class(seed=seed, **hyper)
    _partial_fit_each(som, X[t:])
    return som


# --------------------------------------------------------------------------------------
# Online learner
# --------------------------------------------------------------------------------------

def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{threading.get_ident()}")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _set_aside(path: Path) -> Path:
    target = unique_backup_path(path)
    os.replace(path, target)
    return target


class OnlineLearner:
    """Pairs features with gait-cycle costs, stores the trail durably, keeps the SOM learned.

    Thread-safe: the observe_*/add_* methods may be called from one callback thread while
    the background refit runs; the model is replaced atomically (copy-on-write), so the
    object returned by :attr:`model` is never modified afterwards.  Parameters as in the
    paper (10 x 10 lattice, g0 = 10, mu = 0.99, alpha = 0.05, 300 epochs, k = 3 for
    prediction); the grid geometry (``resolution`` [m], ``origin`` (x0, y0) [m], ``shape``
    (ny, nx)) must match the feature grid's.  ``on_event(name, info)`` is called for
    'stored', 'refit_started', 'refit_done', 'refit_failed', 'rebuilt', 'model_corrupt',
    'trail_recovered' (from the thread where it happens; keep it cheap).
    """

    def __init__(self, state_dir: str | os.PathLike, rows: int = 10, cols: int = 10, k: int = 3,
                 gain: float = 10.0, learning_rate: float = 0.99, gain_decay: float = 0.05,
                 epochs: int = 300, min_samples: int = 50, retrain_every: int = 100,
                 seed: int = 0, footprint_radius: float = 0.15, max_cells_per_cycle: int = 20,
                 background: bool = True, resolution: float = 0.1,
                 origin: tuple[float, float] = (-20.0, -20.0), shape: tuple[int, int] = (400, 400),
                 allow_post_contact: bool = True, history_s: float = 60.0,
                 on_event: Callable[[str, dict], None] | None = None,
                 som_class: Any = None) -> None:
        for name, value in (("rows", rows), ("cols", cols), ("k", k), ("epochs", epochs),
                            ("min_samples", min_samples), ("retrain_every", retrain_every),
                            ("max_cells_per_cycle", max_cells_per_cycle)):
            if int(value) != value or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value}")
        if not (history_s > 0):
            raise ValueError(f"history_s must be positive [s], got {history_s}")
        self.rows, self.cols, self.k = int(rows), int(cols), int(k)
        self.gain, self.learning_rate, self.gain_decay = float(gain), float(learning_rate), \
            float(gain_decay)
        self.epochs, self.min_samples = int(epochs), int(min_samples)
        self.retrain_every, self.seed = int(retrain_every), int(seed)
        self.max_cells_per_cycle = int(max_cells_per_cycle)
        self.background = bool(background)
        self.allow_post_contact = bool(allow_post_contact)
        self.history_s = float(history_s)
        self.on_event = on_event
        self._som_class = som_class or _default_som_class()
        self.sweep = FootprintSweep(footprint_radius, resolution, origin, shape)

        self.state_dir = Path(state_dir)
        self.state_dir.mkdir(parents=True, exist_ok=True)
        self.model_path = self.state_dir / MODEL_FILE
        self.meta_path = self.state_dir / META_FILE

        self._lock = threading.RLock()
        self._idle = threading.Condition(self._lock)
        self._thread: threading.Thread | None = None
        self._refit_target = 0  # refit point being fitted in the background (0: none)
        self._closed = False
        self._version = 0
        self.counters: dict[str, float] = {
            "samples_stored": 0, "cycles": 0, "cycles_without_cells": 0,
            "post_contact_cells": 0, "poses_ignored": 0, "poses_decimated": 0, "refits_started": 0,
            "refits_done": 0, "refits_failed": 0, "rebuilds": 0, "saves": 0,
            "last_save_time": float("nan"), "last_refit_duration": float("nan"),
        }

        # pairing state
        self._dsa = np.full((*self.sweep.shape, 5), np.nan)  # latest complete d_sa per cell
        self._entries: dict[tuple[int, int], list[tuple[float, np.ndarray | None]]] = {}
        self._covered: set[tuple[int, int]] = set()
        self._poses: list[tuple[float, float, float]] = []  # (stamp [s], x [m], y [m])
        self._n_poses = 0
        self._features_seen = 0      # observe_features calls so far
        self._features_at_pose = -1  # ... at the last kept pose
        self._pending = (-math.inf, 0.0, 0.0)  # newest pose skipped by decimation

        self._trail = TrailStore(self.state_dir / TRAIL_FILE)
        if self._trail.recovered is not None:
            self._emit("trail_recovered", {"recovery": self._trail.recovered})
        self.counters["samples_stored"] = len(self._trail)
        self._start_up()

    # -- helpers ---------------------------------------------------------------------
    @property
    def _hyper(self) -> dict[str, Any]:
        return dict(rows=self.rows, cols=self.cols, gain=self.gain,
                    learning_rate=self.learning_rate, gain_decay=self.gain_decay,
                    epochs=self.epochs, min_samples=self.min_samples,
                    retrain_every=self.retrain_every, seed=self.seed)

    def _new_som(self, seed: int) -> Any:
        return self._som_class(rows=self.rows, cols=self.cols, dim=8, gain=self.gain,
                               learning_rate=self.learning_rate, gain_decay=self.gain_decay,
                               seed=seed)

    def _emit(self, name: str, info: dict) -> None:
        if self.on_event is not None:
            try:
                self.on_event(name, info)
            except Exception:  # noqa: BLE001 - a faulty observer must not stop learning
                logger.exception("on_event callback failed for %s", name)

    # -- start-up --------------------------------------------------------------------
    def _load_saved(self) -> tuple[Any, int, int] | None:
        """Return the saved (model, n_applied, base) if usable, else None (logging why)."""
        n_trail = len(self._trail)
        if not self.model_path.exists():
            if n_trail:
                logger.warning("no model file in %s but the trail has %d descriptors: "
                               "rebuilding the model from the trail", self.state_dir, n_trail)
            return None
        try:
            som = self._som_class.load(self.model_path)
        except Exception as exc:  # noqa: BLE001 - any failure to load means "corrupted"
            aside = _set_aside(self.model_path)
            logger.error("model file %s does not load (%s); moved it to %s and rebuilding "
                         "the model from the trail (%d descriptors)",
                         self.model_path, exc, aside, n_trail)
            self._emit("model_corrupt", {"error": str(exc), "moved_to": str(aside)})
            return None
        try:
            meta = json.loads(self.meta_path.read_text())
            ok = (meta.get("version") == META_VERSION
                  and meta.get("model_sha256") == _sha256(self.model_path))
        except (OSError, ValueError, AttributeError):
            meta, ok = {}, False
        if not ok:
            logger.warning("%s does not describe %s (crash between the two saves?): "
                           "rebuilding the model from the trail", self.meta_path, self.model_path)
            return None
        if meta.get("hyper") != self._hyper:
            logger.warning("learning hyper-parameters changed (%s -> %s): rebuilding the "
                           "model from the trail", meta.get("hyper"), self._hyper)
            return None
        n_applied, base = int(meta["n_applied"]), int(meta["base"])
        if n_applied > n_trail:
            logger.error("the model holds %d descriptors but the trail only %d (trail damaged?):"
                         " rebuilding the model from the trail", n_applied, n_trail)
            return None
        return som, n_applied, base

    def _start_up(self) -> None:
        with self._lock:
            saved = self._load_saved()
            if saved is None:
                self._model, self._n_applied, self._base = self._new_som(self.seed), 0, 0
                rebuilt = len(self._trail) > 0 or self.model_path.exists()
                if rebuilt:
                    self.counters["rebuilds"] += 1
            else:
                self._model, self._n_applied, self._base = saved
                rebuilt = False
            missing = len(self._trail) - self._n_applied
            if missing:
                _, X = self._trail.load(self._n_applied)
                model = copy.deepcopy(self._model)
                _partial_fit_each(model, X)
                self._model, self._n_applied = model, len(self._trail)
                logger.info("applied %d trail descriptors missing from the model", missing)
            self._version = 1
            if saved is None or missing:
                self._save()
            if rebuilt:
                self._emit("rebuilt", {"n_samples": self._n_applied})
            logger.info("learner started in %s: %d descriptors, model based on refit point %d",
                        self.state_dir, self._n_applied, self._base)
            self._maybe_refit()

    # -- persistence -----------------------------------------------------------------
    def _save(self) -> None:
        """Save the model (engine's atomic save), then learner.json (atomic). Lock held.

        An unfitted model (empty trail) has nothing to save.
        """
        if not getattr(self._model, "is_fitted", True):
            return
        self._model.save(self.model_path)
        meta = {"version": META_VERSION, "n_applied": self._n_applied, "base": self._base,
                "model_sha256": _sha256(self.model_path),
                "model_n_samples_seen": int(getattr(self._model, "n_samples_seen_", 0) or 0),
                "hyper": self._hyper, "saved_at": time.time()}
        _write_atomic(self.meta_path, json.dumps(meta, indent=1).encode())
        self.counters["saves"] += 1
        self.counters["last_save_time"] = time.time()

    # -- refit policy ----------------------------------------------------------------
    def _maybe_refit(self) -> None:
        """Start (or, if not background, run) the refit due at the current count. Lock held."""
        if self._closed or self._thread is not None:
            return
        t = last_refit_point(self._n_applied, self.min_samples, self.retrain_every)
        if t <= self._base:
            return
        self._refit_target = t
        self.counters["refits_started"] += 1
        self._emit("refit_started", {"target": t})
        logger.info("refit started on the first %d descriptors (%d epochs)", t, self.epochs)
        if self.background:
            self._thread = threading.Thread(target=self._refit, args=(t,),
                                            name=f"som-refit-{t}", daemon=True)
            self._thread.start()
        else:
            self._refit(t)

    def _refit(self, t: int) -> None:
        began = time.perf_counter()
        try:
            _, X = self._trail.load(0, t)
            som = self._new_som(refit_seed(self.seed, t))
            som.fit(X, epochs=self.epochs)
        except Exception as exc:  # noqa: BLE001 - reported, the live model stays
            with self._lock:
                self.counters["refits_failed"] += 1
                self._refit_target = 0
                self._thread = None
                self._idle.notify_all()
            logger.exception("refit on %d descriptors failed; keeping the current model", t)
            self._emit("refit_failed", {"target": t, "error": str(exc)})
            return
        with self._lock:
            pending = self._n_applied - t
            if pending:
                _, Xp = self._trail.load(t, self._n_applied)
                _partial_fit_each(som, Xp)
            self._model, self._base = som, t
            self._version += 1
            duration = time.perf_counter() - began
            self.counters["refits_done"] += 1
            self.counters["last_refit_duration"] = duration
            self._save()
            qe = self._qe_locked(None)
            self._refit_target = 0
            self._thread = None
            logger.info("refit on %d descriptors done in %.2f s (+%d applied incrementally); "
                        "%d samples, quantization error %.4g", t, duration, pending,
                        self._n_applied, qe)
            self._emit("refit_done", {"target": t, "pending": pending, "duration": duration,
                                      "quantization_error": qe, "version": self._version})
            self._maybe_refit()
            self._idle.notify_all()

    # -- public API: data in ---------------------------------------------------------
    def set_grid_geometry(self, resolution: float, origin: tuple[float, float],
                          shape: tuple[int, int]) -> None:
        """Change the feature grid geometry; forgets features, snapshots and poses."""
        with self._lock:
            self.sweep.set_grid_geometry(resolution, origin, shape)
            self._dsa = np.full((*self.sweep.shape, 5), np.nan)
            self._entries.clear()
            self._covered.clear()
            self._poses.clear()
            self._pending = (-math.inf, 0.0, 0.0)

    def observe_features(self, feature_set: Any) -> None:
        """Take the latest feature grid (indices (K, 2) (row, col), d_sa (K, 5), complete (K,)).

        Complete cells replace the stored d_sa of the cell; cells missing from the set or
        incomplete keep their last complete d_sa.
        """
        idx = np.asarray(feature_set.indices).reshape(-1, 2)
        dsa = np.asarray(feature_set.d_sa, dtype=np.float64).reshape(-1, 5)
        complete = np.asarray(feature_set.complete, dtype=bool).reshape(-1)
        if not (len(idx) == len(dsa) == len(complete)):
            raise ValueError(f"feature set fields disagree: {len(idx)} indices, {len(dsa)} "
                             f"d_sa rows, {len(complete)} complete flags")
        ny, nx = self.sweep.shape
        ok = (complete & np.all(np.isfinite(dsa), axis=1) & (idx[:, 0] >= 0)
              & (idx[:, 0] < ny) & (idx[:, 1] >= 0) & (idx[:, 1] < nx))
        with self._lock:
            self._flush_pending()       # cells touched so far see the features before this
            self._dsa[idx[ok, 0], idx[ok, 1]] = dsa[ok]
            self._features_seen += 1

    def _feature(self, cell: tuple[int, int]) -> np.ndarray | None:
        d = self._dsa[cell]
        return d.copy() if np.isfinite(d[0]) else None

    def observe_pose(self, stamp: float, x: float, y: float) -> None:
        """Take a base_link pose (stamp [s], x, y [m] in the map frame).

        Cells entering the footprint get a snapshot of their current d_sa (pre-contact
        features).  Poses not newer than the last one are ignored (counted).
        """
        stamp, x, y = float(stamp), float(x), float(y)
        if not (math.isfinite(stamp) and math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"pose must be finite, got stamp={stamp}, x={x}, y={y}")
        with self._lock:
            if self._poses and stamp <= max(self._poses[-1][0], self._pending[0]):
                self.counters["poses_ignored"] += 1
                return
            self._keep_pose(stamp, x, y, decimate=True)

    def _flush_pending(self) -> None:
        """Sweep up to the newest pose if decimation skipped it (lock held)."""
        if self._pending[0] > -math.inf:
            self._keep_pose(*self._pending, decimate=False)

    def _keep_pose(self, stamp: float, x: float, y: float, decimate: bool) -> None:
        """Sweep from the last kept pose to (x, y) (lock held); see observe_pose."""
        if self._poses:
            pt, px, py = self._poses[-1]
            # The hexapod moves ~0.4 mm between 50 Hz odometry poses: sweeping every
            # one is wasted work.  A pose closer than POSE_STEP of the cell size to
            # the last kept one (and less than POSE_STEP_S later) is skipped unless
            # features changed since that pose, so every snapshot holds exactly the
            # features a per-pose sweep would have taken (new features first sweep up
            # to the skipped pose); only the entry stamps of cells touched in between
            # are those of the next kept pose.
            step = POSE_STEP * self.sweep.resolution
            if decimate and self._features_seen == self._features_at_pose \
                    and (x - px) ** 2 + (y - py) ** 2 < step * step \
                    and stamp - pt < POSE_STEP_S:
                self.counters["poses_decimated"] += 1
                self._pending = (stamp, x, y)
                return
            touched, _ = self.sweep.segment((px, py), (x, y))
        else:
            touched = self.sweep.disc(x, y)
        for cell in map(tuple, touched.tolist()):
            if cell not in self._covered:
                snap = self._feature(cell)
                self._entries.setdefault(cell, []).append(
                    (stamp, snap))
        self._covered = set(map(tuple, self.sweep.disc(x, y).tolist()))
        self._poses.append((stamp, x, y))
        self._pending = (-math.inf, 0.0, 0.0)
        self._features_at_pose = self._features_seen
        self._prune(stamp - self.history_s)

    def _prune(self, cutoff: float) -> None:
        """Forget poses and superseded snapshots older than ``cutoff`` [s]."""
        if self._poses[0][0] < cutoff:
            keep = next((i for i, p in enumerate(self._poses) if p[0] >= cutoff),
                        len(self._poses))
            del self._poses[:max(0, keep - 1)]  # keep one pose before the cutoff
        self._n_poses += 1
        if self._n_poses % 500 == 0:
            for entries in self._entries.values():
                while len(entries) > 1 and entries[1][0] < cutoff:
                    entries.pop(0)

    def _window(self, start: float, end: float) -> tuple[np.ndarray, np.ndarray]:
        """Polyline (P, 2) [m] of the window [start, end) and, per segment, its end pose stamp.

        The points are the poses with stamps in [start, end) plus the positions linearly
        interpolated at ``start`` and ``end`` where poses exist on both sides of them.  The
        "end pose stamp" of a segment is the stamp of the first pose at or after its end,
        i.e. of the observe_pose call that swept it (the reference for the snapshots).
        """
        if not self._poses:
            return np.empty((0, 2)), np.empty(0)
        poses = np.array(self._poses, dtype=np.float64)
        t = poses[:, 0]
        i0 = int(np.searchsorted(t, start, side="left"))  # first pose >= start
        i1 = int(np.searchsorted(t, end, side="left"))    # first pose >= end
        taus = list(t[i0:i1])
        if 0 < i0 < len(t) and t[i0] > start:
            taus.insert(0, start)
        if taus and 0 < i1 < len(t):
            taus.append(end)
        if not taus:
            return np.empty((0, 2)), np.empty(0)
        taus_a = np.array(taus)
        xy = np.stack([np.interp(taus_a, t, poses[:, 1]), np.interp(taus_a, t, poses[:, 2])],
                      axis=1)
        ends = taus_a[1:] if len(taus_a) > 1 else taus_a
        seg_end = t[np.minimum(np.searchsorted(t, ends, side="left"), len(t) - 1)]
        return xy, seg_end

    def _snapshot(self, cell: tuple[int, int], t_ref: float) -> np.ndarray | None:
        for stamp, snap in reversed(self._entries.get(cell, [])):
            if stamp <= t_ref:
                return snap
        return None

    def form_descriptors(self, start: float, end: float, c1: float, c2: float,
                         c3: float) -> np.ndarray:
        """Training descriptors (n, 8) of the gait cycle [start, end) [s] (nothing stored)."""
        start, end = float(start), float(end)
        costs = np.array([c1, c2, c3], dtype=np.float64)
        if not (math.isfinite(start) and math.isfinite(end) and start < end):
            raise ValueError(f"gait cycle needs finite start < end [s], got [{start}, {end})")
        if not np.all(np.isfinite(costs)):
            raise ValueError(f"gait cycle costs must be finite, got {costs}")
        with self._lock:
            self._flush_pending()
            xy, seg_end = self._window(start, end)
            cells, seg = self.sweep.path(xy)
            rows: list[np.ndarray] = []
            for (row, col), k in zip(cells.tolist(), seg.tolist()):
                snap = self._snapshot((row, col), float(seg_end[k]))
                if snap is None and self.allow_post_contact:
                    snap = self._feature((row, col))
                    if snap is not None:
                        self.counters["post_contact_cells"] += 1
                if snap is not None:
                    rows.append(snap)
        n, m = len(rows), self.max_cells_per_cycle
        if n > m:
            rng = np.random.default_rng([self.seed, int(round(start * 1e6)) & (2**63 - 1)])
            stride = n / m
            pick = np.floor(rng.uniform(0.0, stride) + stride * np.arange(m)).astype(int)
            rows = [rows[i] for i in np.minimum(pick, n - 1)]
        X = np.empty((len(rows), 8))
        if rows:
            X[:, FEATURES] = np.array(rows)
            X[:, COSTS] = costs
        return X

    def add_gait_cycle(self, start: float, end: float, c1: float, c2: float,
                       c3: float) -> np.ndarray:
        """Pair the cycle's costs with the swept cells, store and learn; return d (n, 8).

        c1 [W], c2 [m/s], c3 [rad^2] over the window [start, end) [s].  The descriptors are
        acknowledged (fsync'ed in the trail) when this returns; their stamp is ``end``.
        """
        X = self.form_descriptors(start, end, c1, c2, c3)
        with self._lock:
            self.counters["cycles"] += 1
            if len(X) == 0:
                self.counters["cycles_without_cells"] += 1
                logger.warning("gait cycle [%.3f, %.3f) s swept no cell with features: "
                               "nothing learned", start, end)
                return X
        self.add_descriptors(np.full(len(X), float(end)), X)
        return X

    def add_descriptors(self, stamps: Iterable[float] | np.ndarray, X: np.ndarray) -> int:
        """Store descriptors X (n, 8) with stamps (n,) [s] and learn them; return the count.

        Order: trail append + fsync (acknowledged), ``partial_fit`` one at a time on a copy
        of the model, swap, refit policy, atomic model save.
        """
        stamps = np.asarray(stamps, dtype=np.float64).reshape(-1)
        X = np.asarray(X, dtype=np.float64)
        if X.ndim == 1 and X.size == 8:
            X = X.reshape(1, 8)
        with self._lock:
            if self._closed:
                raise RuntimeError("learner is closed")
            n_total = self._trail.append(stamps, X)  # validates shapes and finiteness
            if len(X) == 0:
                return n_total
            model = copy.deepcopy(self._model)
            _partial_fit_each(model, X)
            self._model, self._n_applied = model, n_total
            self._version += 1
            self.counters["samples_stored"] = n_total
            self._maybe_refit()
            self._save()
            qe = self._qe_locked(X)
            logger.info("stored %d descriptors (%d in the trail); quantization error on them "
                        "%.4g", len(X), n_total, qe)
            self._emit("stored", {"n": len(X), "n_samples": n_total, "version": self._version,
                                  "quantization_error": qe})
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
    def base(self) -> int:
        """Refit point the current model was fitted at (0: purely incremental)."""
        return self._base

    @property
    def refit_running(self) -> bool:
        """True while a background refit is in progress."""
        return self._thread is not None

    def snapshot(self) -> tuple[int, Any]:
        """(version, model) taken together under the lock."""
        with self._lock:
            return self._version, self._model

    def trail(self) -> tuple[np.ndarray, np.ndarray]:
        """Return copies of the whole trail: stamps (n,) [s], descriptors (n, 8)."""
        return self._trail.load()

    def _qe_locked(self, X: np.ndarray | None) -> float:
        if X is None:
            X = self._trail.load()[1]
        if len(X) == 0 or not getattr(self._model, "is_fitted", True):
            return float("nan")
        return float(self._model.quantization_error(X))

    def quantization_error(self, window: int | None = None) -> float:
        """Mean quantization error of the model over the trail (or its last ``window``)."""
        with self._lock:
            n = len(self._trail)
            X = self._trail.load(0 if window is None else max(0, n - window))[1]
            return self._qe_locked(X)

    def predict(self, F: np.ndarray) -> np.ndarray:
        """Predict (c1, c2, c3) for d_sa rows F (m, 5) with the current model and k."""
        return self._model.predict(F, k=self.k, inputs=FEATURES)

    def wait_for_refit(self, timeout: float | None = None) -> bool:
        """Block until no refit is running or due; return False on timeout."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._idle:
            while self._thread is not None:
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return False
                self._idle.wait(remaining)
            return True

    def close(self, timeout: float | None = None) -> None:
        """Let a running refit finish (no new one starts), save, close the trail."""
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
