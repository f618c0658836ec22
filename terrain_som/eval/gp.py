"""Gaussian-process cost models of the paper's evaluation: M_GP and M_GP^tt (section 2).

scikit-learn's ``GaussianProcessRegressor`` (the paper: GPy), one GP per cost over the
z-scored d_sa; the predictive std includes the fitted noise.  M_GP^tt keeps one model
per terrain and answers with the terrain GP of lowest variance (:data:`SELECT_RULES`).
Costs in SI units.  See docs/design/evaluation.md.
"""

from __future__ import annotations

import time
import warnings

import numpy as np
from scipy.optimize import fmin_l_bfgs_b
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Matern, WhiteKernel

#: Readings of M_GP^tt's "lowest variance" rule (see the module docstring).
SELECT_RULES: tuple[str, ...] = ('relative', 'latent', 'predictive')
#: Rows predicted per call (bounds the (rows x n_train) cross-kernel memory).
_PREDICT_CHUNK = 4096


def make_kernel(n_features: int, kind: str = 'rbf'):
    """ConstantKernel * (ARD RBF | Matern 2.5) + WhiteKernel on z-scored inputs."""
    if kind == 'rbf':
        base = RBF(length_scale=np.ones(n_features), length_scale_bounds=(1e-2, 1e3))
    elif kind == 'matern':
        base = Matern(length_scale=np.ones(n_features), length_scale_bounds=(1e-2, 1e3), nu=2.5)
    else:
        raise ValueError(f"kernel must be 'rbf' or 'matern', got {kind!r}")
    return ConstantKernel(1.0, (1e-3, 1e3)) * base + WhiteKernel(
        noise_level=0.5, noise_level_bounds=(1e-5, 1e1)
    )


def _optimizer(max_iter: int):
    """L-BFGS-B hyper-parameter optimizer for scikit-learn with an iteration cap."""

    def run(obj_func, initial_theta, bounds):
        theta, fval, info = fmin_l_bfgs_b(obj_func, initial_theta, bounds=bounds, maxiter=max_iter)
        if info['warnflag'] != 0:
            warnings.warn(
                f'GP hyper-parameter fit stopped: {info.get("task")}',
                ConvergenceWarning,
                stacklevel=2,
            )
        return theta, fval

    return run


class GPCostModel:
    """One GP per cost column over the features; predicts (mean, std) per cost (M_GP)."""

    def __init__(
        self, kernel: str = 'rbf', subset: int | None = 1000, seed: int = 0, max_iter: int = 200
    ) -> None:
        if subset is not None and subset < 2:
            raise ValueError(f'subset must be >= 2 or None, got {subset!r}')
        if max_iter < 1:
            raise ValueError(f'max_iter must be >= 1, got {max_iter!r}')
        make_kernel(1, kernel)  # validates the kernel name
        self.kernel = kernel
        self.subset = subset
        self.seed = int(seed)
        self.max_iter = int(max_iter)
        self.gps_: list[GaussianProcessRegressor] = []
        self.fit_seconds_ = 0.0
        self.n_train_ = 0
        self.convergence_warnings_ = 0

    def fit(
        self, F: np.ndarray, C: np.ndarray, scale: tuple[np.ndarray, np.ndarray] | None = None
    ) -> GPCostModel:
        """Fit on features F (n, f) and costs C (n, k); uses a seeded subset if n > subset.

        ``scale`` = (mean, std) of the input z-score; default: those of the training set.
        """
        F = np.asarray(F, dtype=np.float64)
        C = np.asarray(C, dtype=np.float64)
        if F.ndim != 2 or C.ndim != 2 or F.shape[0] != C.shape[0] or F.shape[0] < 2:
            raise ValueError(f'F {F.shape} and C {C.shape} must be (n >= 2, f) and (n, k)')
        if not (np.all(np.isfinite(F)) and np.all(np.isfinite(C))):
            raise ValueError('GPCostModel.fit: F or C contains NaN or inf')
        n = F.shape[0]
        if self.subset is not None and n > self.subset:
            idx = np.sort(np.random.default_rng(self.seed).choice(n, self.subset, replace=False))
            F, C = F[idx], C[idx]
        self.n_train_ = F.shape[0]
        self.x_mean_ = F.mean(axis=0) if scale is None else np.asarray(scale[0], dtype=float)
        sd = F.std(axis=0) if scale is None else np.asarray(scale[1], dtype=float)
        self.x_std_ = np.where(sd > 0, sd, 1.0)
        Z = (F - self.x_mean_) / self.x_std_
        t0 = time.perf_counter()
        self.gps_ = []
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter('always', ConvergenceWarning)
            for j in range(C.shape[1]):
                gp = GaussianProcessRegressor(
                    make_kernel(F.shape[1], self.kernel),
                    normalize_y=True,
                    n_restarts_optimizer=0,
                    optimizer=_optimizer(self.max_iter),
                    random_state=self.seed,
                )
                self.gps_.append(gp.fit(Z, C[:, j]))
        self.convergence_warnings_ = sum(
            issubclass(w.category, ConvergenceWarning) for w in caught
        )
        self.fit_seconds_ = time.perf_counter() - t0
        return self

    def predict(self, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(mean (m, k), std (m, k)) predictive cost distribution, noise included."""
        mean, std, _ = self.predict_full(F)
        return mean, std

    def predict_full(self, F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(mean, noise-included std, latent-mean std), each (m, k), in the cost units.

        See :meth:`prior_variance` for the latent prior that bounds the latent std.
        """
        if not self.gps_:
            raise ValueError('GPCostModel.predict: not fitted; call fit first')
        F = np.asarray(F, dtype=np.float64)
        if F.ndim != 2 or F.shape[1] != self.x_mean_.shape[0]:
            raise ValueError(f'F must be (m, {self.x_mean_.shape[0]}), got {F.shape}')
        Z = (F - self.x_mean_) / self.x_std_
        mean = np.empty((F.shape[0], len(self.gps_)))
        std = np.empty_like(mean)
        for start in range(0, F.shape[0], _PREDICT_CHUNK):
            z = Z[start : start + _PREDICT_CHUNK]
            for j, gp in enumerate(self.gps_):
                m, s = gp.predict(z, return_std=True)
                mean[start : start + z.shape[0], j] = m
                std[start : start + z.shape[0], j] = s
        noise_var = np.array([self.noise_variance(j) for j in range(len(self.gps_))])
        latent = np.sqrt(np.maximum(std**2 - noise_var[None, :], 0.0))
        return mean, std, latent

    def _y_scale(self, j: int) -> float:
        return float(np.atleast_1d(getattr(self.gps_[j], '_y_train_std', 1.0))[0])

    def noise_variance(self, j: int) -> float:
        """Fitted white-noise variance of cost j, in squared cost units."""
        return float(self.gps_[j].kernel_.k2.noise_level) * self._y_scale(j) ** 2

    def prior_variance(self, j: int) -> float:
        """Fitted prior signal variance (ConstantKernel) of cost j, in squared cost units."""
        return float(self.gps_[j].kernel_.k1.k1.constant_value) * self._y_scale(j) ** 2

    def kernels(self) -> list[str]:
        """Fitted kernels as strings (one per cost), for the report."""
        return [str(gp.kernel_) for gp in self.gps_]


def select_lowest_variance(
    means: np.ndarray, stds: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row and cost, the model with the smallest predictive std (M_GP^tt rule).

    ``means``, ``stds``: (n_models, m, k).  Returns (mean (m, k), std (m, k),
    model index (m, k)); ties go to the lowest model index, NaN stds never win unless
    all are NaN.
    """
    mu = np.asarray(means, dtype=np.float64)
    sd = np.asarray(stds, dtype=np.float64)
    if mu.shape != sd.shape or mu.ndim != 3 or mu.shape[0] == 0:
        raise ValueError(f'means {mu.shape} and stds {sd.shape} must be equal (n_models, m, k)')
    key = np.where(np.isnan(sd), np.inf, sd)
    idx = np.argmin(key, axis=0)
    pick = idx[None]
    return (np.take_along_axis(mu, pick, 0)[0], np.take_along_axis(sd, pick, 0)[0], idx)


class TerrainGPModel:
    """M_GP^tt: one GPCostModel per labelled terrain, lowest-variance prediction wins."""

    def __init__(
        self,
        kernel: str = 'rbf',
        subset: int | None = None,
        seed: int = 0,
        max_iter: int = 200,
        select: str = 'relative',
    ) -> None:
        if select not in SELECT_RULES:
            raise ValueError(f'select must be one of {SELECT_RULES}, got {select!r}')
        self.kernel = kernel
        self.subset = subset
        self.seed = int(seed)
        self.max_iter = int(max_iter)
        self.select = select
        self.models_: dict[int, GPCostModel] = {}
        self.fit_seconds_ = 0.0

    def fit(
        self, F: np.ndarray, C: np.ndarray, labels: np.ndarray, progress=None
    ) -> TerrainGPModel:
        """Fit one GP set per label >= 0 that has at least 2 descriptors.

        ``progress`` is an optional callable called once per fitted terrain (a tqdm update).
        """
        lab = np.asarray(labels)
        F = np.asarray(F, dtype=np.float64)
        C = np.asarray(C, dtype=np.float64)
        if lab.shape != (F.shape[0],):
            raise ValueError(f'labels must have shape ({F.shape[0]},), got {lab.shape}')
        t0 = time.perf_counter()
        self.models_ = {}
        known = F[lab >= 0]
        scale = (known.mean(axis=0), known.std(axis=0)) if known.shape[0] else None
        for k in np.unique(lab[lab >= 0]):
            sel = lab == k
            if sel.sum() >= 2:
                self.models_[int(k)] = GPCostModel(
                    self.kernel, self.subset, self.seed + int(k), self.max_iter
                ).fit(F[sel], C[sel], scale)
            if progress is not None:
                progress()
        if not self.models_:
            raise ValueError('TerrainGPModel.fit: no label has 2 or more descriptors')
        self.fit_seconds_ = time.perf_counter() - t0
        return self

    @property
    def terrains(self) -> list[int]:
        """Labels with a fitted GP set, ascending (model index order of predict)."""
        return sorted(self.models_)

    def predict(self, F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(mean (m, k), std (m, k), chosen terrain label (m, k)) by lowest variance."""
        if not self.models_:
            raise ValueError('TerrainGPModel.predict: not fitted; call fit first')
        labels = self.terrains
        outs = [self.models_[k].predict_full(F) for k in labels]
        means = np.stack([o[0] for o in outs])
        stds = np.stack([o[1] for o in outs])
        if self.select == 'relative':
            prior = [
                np.sqrt([self.models_[k].prior_variance(j) for j in range(means.shape[2])])
                for k in labels
            ]
            key = np.stack([o[2] / p[None, :] for o, p in zip(outs, prior)])
        else:
            key = np.stack([o[2] if self.select == 'latent' else o[1] for o in outs])
        _, _, idx = select_lowest_variance(means, key)
        pick = idx[None]
        return (
            np.take_along_axis(means, pick, 0)[0],
            np.take_along_axis(stds, pick, 0)[0],
            np.asarray(labels)[idx],
        )
