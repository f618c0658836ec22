"""Online Kohonen Self-Organizing Map for traversal-cost learning (paper section 4).

``rows * cols`` prototypes of the descriptor (d_sa, c1 [W], c2 [m/s], c3 [rad^2]) on a
rectangular lattice; ``fit`` is the paper's online rule, ``partial_fit`` our incremental
schedule, ``predict`` the k-nearest-prototype IDW (:mod:`.knn`).  docs/design/som.md.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from terrain_som.core.som.knn import knn_predict
from terrain_som.core.som.persistence import load_model, save_model
from terrain_som.core.som.training import (
    RADIUS_PER_GAIN,
    neighbourhood_table,
    norm_bound,
    padded_columns,
    train_epochs,
)


def _check_samples(X: np.ndarray, dim: int, what: str) -> np.ndarray:
    arr = np.asarray(X, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise ValueError(
            f'{what}: expected samples of shape (n, {dim}) or ({dim},), got {np.shape(X)}'
        )
    if arr.shape[0] == 0:
        raise ValueError(f'{what}: no samples given')
    bad = ~np.all(np.isfinite(arr), axis=1)
    if bad.any():
        rows = np.flatnonzero(bad)
        raise ValueError(
            f'{what}: {rows.size} sample row(s) contain NaN or inf '
            f'(first at row {rows[0]}); remove them before training'
        )
    return np.ascontiguousarray(arr)


class SelfOrganizingMap:
    """Online Kohonen SOM on a rows x cols lattice of dim-D prototypes (see module doc)."""

    def __init__(
        self,
        rows: int = 10,
        cols: int = 10,
        dim: int = 8,
        gain: float = 10.0,
        learning_rate: float = 0.99,
        gain_decay: float = 0.05,
        seed: int | None = 0,
        gain_floor: float = 0.5,
        converged_learning_rate: float = 0.1,
    ) -> None:
        for name, val in (('rows', rows), ('cols', cols), ('dim', dim)):
            if isinstance(val, bool) or int(val) != val or val < 1:
                raise ValueError(f'{name} must be a positive integer, got {val!r}')
        if not (gain > 0.0 and math.isfinite(gain)):
            raise ValueError(f'gain must be > 0, got {gain!r}')
        if not 0.0 < learning_rate <= 1.0:
            raise ValueError(f'learning_rate must be in (0, 1], got {learning_rate!r}')
        if not 0.0 <= gain_decay < 1.0:
            raise ValueError(f'gain_decay must be in [0, 1), got {gain_decay!r}')
        if not (gain_floor >= 0.0 and math.isfinite(gain_floor)):
            raise ValueError(f'gain_floor must be >= 0, got {gain_floor!r}')
        if not 0.0 < converged_learning_rate <= 1.0:
            raise ValueError(
                f'converged_learning_rate must be in (0, 1], got {converged_learning_rate!r}'
            )
        if seed is not None and (isinstance(seed, bool) or int(seed) != seed or seed < 0):
            raise ValueError(f'seed must be a non-negative integer or None, got {seed!r}')
        self.rows = int(rows)
        self.cols = int(cols)
        self.dim = int(dim)
        self.gain = float(gain)
        self.learning_rate = float(learning_rate)
        self.gain_decay = float(gain_decay)
        self.seed = None if seed is None else int(seed)
        self.gain_floor = float(gain_floor)
        self.converged_learning_rate = float(converged_learning_rate)
        self._wt: np.ndarray | None = None
        self._rng = np.random.default_rng(self.seed)
        self.gain_ = self.gain
        self.n_epochs_ = 0
        self.n_samples_seen_ = 0
        self.epoch_size_ = self.rows * self.cols
        self.epoch_pos_ = 0

    # ------------------------------------------------------------------ properties
    @property
    def n_prototypes(self) -> int:
        """Number of lattice nodes, rows * cols."""
        return self.rows * self.cols

    @property
    def is_fitted(self) -> bool:
        """True once the prototypes exist (after fit, partial_fit, from_prototypes, load)."""
        return self._wt is not None

    @property
    def prototypes(self) -> np.ndarray:
        """(rows*cols, dim) copy of the prototypes, row-major lattice order."""
        self._require_fitted('prototypes')
        return self._wt[:, : self.n_prototypes].T.copy()

    @property
    def prototype_grid(self) -> np.ndarray:
        """(rows, cols, dim) copy of the prototypes (the shape sent over ROS)."""
        return self.prototypes.reshape(self.rows, self.cols, self.dim)

    # -- the model interface every SOM class has (the scaled one overrides these) ----
    #: The descriptor scaler of a scaled profile; None: the engine learns in descriptor
    #: units (this class, the paper's SOM).
    scaler_ = None

    @property
    def raw_prototypes(self) -> np.ndarray:
        """(rows*cols, dim) prototypes in descriptor units (W, m/s, rad^2 for the costs)."""
        return self.prototypes

    @property
    def prediction_table(self) -> np.ndarray:
        """(rows*cols, dim) k-NN table: features in feature_space, costs in their units."""
        return self.prototypes

    def feature_space(self, F: np.ndarray) -> np.ndarray:
        """Features (..., n_features) in their units -> the space of prediction_table."""
        return np.asarray(F, dtype=np.float64)

    def _require_fitted(self, what: str) -> None:
        if self._wt is None:
            raise ValueError(f'{what}: the SOM is not fitted yet; call fit or partial_fit')

    def _set_prototypes(self, protos: np.ndarray) -> None:
        self._wt = padded_columns(np.asarray(protos, dtype=np.float64), np.inf)

    # ------------------------------------------------------------------ training
    def fit(self, X: np.ndarray, epochs: int = 300) -> SelfOrganizingMap:
        """Train from scratch on X (n, dim) for ``epochs`` epochs of the paper schedule.

        Re-seeds the generator from ``seed``, initialises the prototypes from random
        samples, and leaves ``gain_ = gain * (1 - gain_decay)**epochs``.
        """
        if isinstance(epochs, bool) or int(epochs) != epochs or epochs < 0:
            raise ValueError(f'epochs must be a non-negative integer, got {epochs!r}')
        X = _check_samples(X, self.dim, 'fit')
        n = X.shape[0]
        self._rng = np.random.default_rng(self.seed)
        init = self._rng.choice(n, size=self.n_prototypes, replace=n < self.n_prototypes)
        self._set_prototypes(X[init])
        epochs = int(epochs)
        orders = np.empty((epochs, n), dtype=np.int64)
        for e in range(epochs):
            orders[e] = self._rng.permutation(n)
        gain = self.gain
        tables = [np.array([[self.learning_rate]])]  # winner-only (radius 0) epochs
        tidx = np.zeros(epochs, dtype=np.int64)
        for e in range(epochs):
            if min(max(self.rows, self.cols) - 1, math.floor(gain * RADIUS_PER_GAIN)) > 0:
                tidx[e] = len(tables)
                tables.append(neighbourhood_table(gain, self.learning_rate, self.rows, self.cols))
            gain *= 1.0 - self.gain_decay
        if epochs:
            self._train(X, orders, tables, tidx, norm_bound(X, X[init]))
        self.gain_ = gain
        self.n_epochs_ = int(epochs)
        self.n_samples_seen_ = n * int(epochs)
        self.epoch_size_ = n
        self.epoch_pos_ = 0
        return self

    def _train(
        self,
        X: np.ndarray,
        orders: np.ndarray,
        tables: list[np.ndarray],
        tidx: np.ndarray,
        sqrt_b: float,
    ) -> None:
        """Run the training kernel: epoch e visits X[orders[e]] with tables[tidx[e]]."""
        size = max(t.shape[0] for t in tables)
        packed = np.zeros((len(tables), size, size))
        for i, t in enumerate(tables):
            packed[i, : t.shape[0], : t.shape[1]] = t
        w32 = self._wt.astype(np.float32)
        train_epochs(
            self._wt, w32, self.n_prototypes, X, orders, packed, tidx, self.rows, self.cols, sqrt_b
        )

    def partial_fit(self, X: np.ndarray) -> SelfOrganizingMap:
        """Continue training with one (dim,) sample or an (n, dim) sequence, in order.

        See the module docstring for the incremental schedule and the initialisation of
        an unfitted model.
        """
        X = _check_samples(X, self.dim, 'partial_fit')
        if self._wt is None:
            x0 = X[0]
            jitter = self._rng.normal(size=(self.n_prototypes, self.dim))
            self._set_prototypes(x0 + jitter * (1e-3 * np.abs(x0) + 1e-6))
        pos = 0
        n = X.shape[0]
        sqrt_b = norm_bound(X, self.prototypes)
        while pos < n:
            take = min(n - pos, self.epoch_size_ - self.epoch_pos_)
            converged = self.gain_ <= self.gain_floor
            if converged:
                table = neighbourhood_table(
                    self.gain_floor, self.converged_learning_rate, self.rows, self.cols
                )
            else:
                table = neighbourhood_table(self.gain_, self.learning_rate, self.rows, self.cols)
            self._train(
                X[pos : pos + take],
                np.arange(take, dtype=np.int64)[None, :],
                [table],
                np.zeros(1, dtype=np.int64),
                sqrt_b,
            )
            pos += take
            self.epoch_pos_ += take
            self.n_samples_seen_ += take
            if self.epoch_pos_ >= self.epoch_size_:
                self.epoch_pos_ = 0
                self.n_epochs_ += 1
                self.gain_ *= 1.0 - self.gain_decay
        return self

    # ------------------------------------------------------------------ prediction
    def predict(
        self, F: np.ndarray, k: int = 3, inputs: slice = slice(0, 5), return_distance: bool = False
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Predict the non-input dimensions (costs) for features F (m, n_in); see knn_predict."""
        self._require_fitted('predict')
        return knn_predict(self.prototypes, F, k=k, inputs=inputs, return_distance=return_distance)

    def winners(self, X: np.ndarray) -> np.ndarray:
        """(n,) index of the best matching prototype of each sample (all dimensions)."""
        self._require_fitted('winners')
        return self._two_nearest(X, 'winners')[0]

    def _two_nearest(self, X: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        X = _check_samples(X, self.dim, what)
        P = self.prototypes
        out = np.empty((X.shape[0], 2), dtype=np.int64)
        dmin = np.empty(X.shape[0])
        for start in range(0, X.shape[0], 4096):
            xs = X[start : start + 4096]
            d2 = np.sum(xs * xs, axis=1)[:, None] - 2.0 * xs @ P.T + np.sum(P * P, axis=1)[None, :]
            d2 = np.maximum(d2, 0.0)
            if P.shape[0] > 1:
                part = np.argsort(d2, axis=1, kind='stable')[:, :2]
            else:
                part = np.zeros((xs.shape[0], 2), dtype=np.int64)
            out[start : start + xs.shape[0]] = part
            dmin[start : start + xs.shape[0]] = np.sqrt(np.sum((xs - P[part[:, 0]]) ** 2, axis=1))
        return out[:, 0], out[:, 1], dmin

    def quantization_error(self, X: np.ndarray) -> float:
        """Mean Euclidean distance from each sample to its best matching prototype."""
        self._require_fitted('quantization_error')
        return float(np.mean(self._two_nearest(X, 'quantization_error')[2]))

    def topographic_error(self, X: np.ndarray) -> float:
        """Fraction of samples whose two nearest prototypes are not 8-neighbours on the lattice."""
        self._require_fitted('topographic_error')
        if self.n_prototypes < 2:
            return 0.0
        first, second, _ = self._two_nearest(X, 'topographic_error')
        dr = np.abs(first // self.cols - second // self.cols)
        dc = np.abs(first % self.cols - second % self.cols)
        return float(np.mean(np.maximum(dr, dc) > 1))

    def umatrix(self) -> np.ndarray:
        """(rows, cols) U-matrix: mean distance of each prototype to its 4-neighbours.

        Ultsch's U-matrix, compact variant: the height of node (r, c) is the mean
        Euclidean distance (all dim dimensions) between its prototype and those of its
        up/down/left/right lattice neighbours (2 or 3 at the border and corners).
        """
        self._require_fitted('umatrix')
        g = self.prototype_grid
        total = np.zeros((self.rows, self.cols))
        count = np.zeros((self.rows, self.cols))
        dv = np.linalg.norm(g[1:] - g[:-1], axis=2)
        dh = np.linalg.norm(g[:, 1:] - g[:, :-1], axis=2)
        total[1:] += dv
        total[:-1] += dv
        count[1:] += 1
        count[:-1] += 1
        total[:, 1:] += dh
        total[:, :-1] += dh
        count[:, 1:] += 1
        count[:, :-1] += 1
        return np.divide(total, count, out=np.zeros_like(total), where=count > 0)

    # ------------------------------------------------------------------ construction
    def _hyper(self) -> dict:
        return {
            'rows': self.rows,
            'cols': self.cols,
            'dim': self.dim,
            'gain': self.gain,
            'learning_rate': self.learning_rate,
            'gain_decay': self.gain_decay,
            'seed': self.seed,
            'gain_floor': self.gain_floor,
            'converged_learning_rate': self.converged_learning_rate,
        }

    @classmethod
    def from_prototypes(
        cls, prototypes: np.ndarray, current_gain: float | None = None, **hyper
    ) -> SelfOrganizingMap:
        """Build a fitted model from (rows, cols, dim) prototypes (e.g. received over ROS).

        ``hyper`` are constructor arguments (rows/cols/dim come from the shape).  The
        schedule is taken as converged (``gain_ = 0``) unless ``current_gain`` is given,
        so a later partial_fit uses the converged regime instead of restarting at G0.
        """
        protos = np.asarray(prototypes, dtype=np.float64)
        if protos.ndim != 3 or min(protos.shape) < 1:
            raise ValueError(f'prototypes must be a (rows, cols, dim) array, got {protos.shape}')
        if not np.all(np.isfinite(protos)):
            raise ValueError('prototypes contain NaN or inf')
        rows, cols, dim = protos.shape
        for key, val in (('rows', rows), ('cols', cols), ('dim', dim)):
            if key in hyper and hyper.pop(key) != val:
                raise ValueError(f'{key} argument disagrees with prototypes shape {protos.shape}')
        som = cls(rows=rows, cols=cols, dim=dim, **hyper)
        som._set_prototypes(protos.reshape(rows * cols, dim))
        som.gain_ = 0.0 if current_gain is None else float(current_gain)
        return som

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike) -> Path:
        """Write the model to one .npz atomically (temp file + fsync + rename); return path."""
        return save_model(self, path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> SelfOrganizingMap:
        """Read a model written by :meth:`save`; ModelFileError naming the file on any defect."""
        return load_model(cls, path)
