"""Gaussian-process cost models of the paper's evaluation: M_GP and M_GP^tt (section 2).

Faigl and Prágr use GPy; we use scikit-learn's ``GaussianProcessRegressor``.  Choices
(documented because results may differ from GPy's):

* one GP per cost (c1 [W], c2 [m/s], c3 [rad^2]) over the five exteroceptive features
  d_sa = (s1, s2, s3, a1, a2);
* inputs are z-scored with the training set's mean / standard deviation (GPy on raw
  features would need very different length scales per feature); targets are
  normalised (``normalize_y=True``);
* kernel ``ConstantKernel * RBF(ARD, one length scale per feature) + WhiteKernel``
  (``kernel="matern"`` uses a Matern nu = 2.5 instead of the RBF); hyper-parameters are
  fitted by maximising the log marginal likelihood with L-BFGS-B from one start
  (``n_restarts_optimizer = 0``, scikit-learn's default optimizer);
* the predictive standard deviation includes the fitted white noise, like GPy's
  ``predict`` (``include_likelihood=True``): it is the spread of an observed cost, which
  is what the 2-sigma test of eq. (2) compares with;
* ``subset`` caps the number of training descriptors (a seeded random subset) because
  exact GP training is O(n^3); the evaluation documents the sizes it uses.

M_GP^tt (:class:`TerrainGPModel`) is one :class:`GPCostModel` per labelled terrain; per
descriptor and cost it returns the prediction of the terrain GP with the lowest
predictive variance (:func:`select_lowest_variance`).
"""

from __future__ import annotations

import time
import warnings

import numpy as np
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Matern, WhiteKernel

#: Rows predicted per call (bounds the (rows x n_train) cross-kernel memory).
_PREDICT_CHUNK = 4096


def make_kernel(n_features: int, kind: str = "rbf"):
    """ConstantKernel * (ARD RBF | Matern 2.5) + WhiteKernel on z-scored inputs."""
    if kind == "rbf":
        base = RBF(length_scale=np.ones(n_features), length_scale_bounds=(1e-2, 1e3))
    elif kind == "matern":
        base = Matern(length_scale=np.ones(n_features), length_scale_bounds=(1e-2, 1e3),
                      nu=2.5)
    else:
        raise ValueError(f"kernel must be 'rbf' or 'matern', got {kind!r}")
    return (ConstantKernel(1.0, (1e-3, 1e3)) * base
            + WhiteKernel(noise_level=0.5, noise_level_bounds=(1e-5, 1e1)))


class GPCostModel:
    """One GP per cost column over the features; predicts (mean, std) per cost (M_GP)."""

    def __init__(self, kernel: str = "rbf", subset: int | None = 1000, seed: int = 0) -> None:
        if subset is not None and subset < 2:
            raise ValueError(f"subset must be >= 2 or None, got {subset!r}")
        make_kernel(1, kernel)  # validates the kernel name
        self.kernel = kernel
        self.subset = subset
        self.seed = int(seed)
        self.gps_: list[GaussianProcessRegressor] = []
        self.fit_seconds_ = 0.0
        self.n_train_ = 0
        self.convergence_warnings_ = 0

    def fit(self, F: np.ndarray, C: np.ndarray) -> GPCostModel:
        """Fit on features F (n, f) and costs C (n, k); uses a seeded subset if n > subset."""
        F = np.asarray(F, dtype=np.float64)
        C = np.asarray(C, dtype=np.float64)
        if F.ndim != 2 or C.ndim != 2 or F.shape[0] != C.shape[0] or F.shape[0] < 2:
            raise ValueError(f"F {F.shape} and C {C.shape} must be (n >= 2, f) and (n, k)")
        if not (np.all(np.isfinite(F)) and np.all(np.isfinite(C))):
            raise ValueError("GPCostModel.fit: F or C contains NaN or inf")
        n = F.shape[0]
        if self.subset is not None and n > self.subset:
            idx = np.sort(np.random.default_rng(self.seed).choice(n, self.subset, replace=False))
            F, C = F[idx], C[idx]
        self.n_train_ = F.shape[0]
        self.x_mean_ = F.mean(axis=0)
        sd = F.std(axis=0)
        self.x_std_ = np.where(sd > 0, sd, 1.0)
        Z = (F - self.x_mean_) / self.x_std_
        t0 = time.perf_counter()
        self.gps_ = []
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ConvergenceWarning)
            for j in range(C.shape[1]):
                gp = GaussianProcessRegressor(make_kernel(F.shape[1], self.kernel),
                                              normalize_y=True, n_restarts_optimizer=0,
                                              random_state=self.seed)
                self.gps_.append(gp.fit(Z, C[:, j]))
        self.convergence_warnings_ = sum(issubclass(w.category, ConvergenceWarning)
                                         for w in caught)
        self.fit_seconds_ = time.perf_counter() - t0
        return self

    def predict(self, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(mean (m, k), std (m, k)) predictive cost distribution, noise included."""
        if not self.gps_:
            raise ValueError("GPCostModel.predict: not fitted; call fit first")
        F = np.asarray(F, dtype=np.float64)
        if F.ndim != 2 or F.shape[1] != self.x_mean_.shape[0]:
            raise ValueError(f"F must be (m, {self.x_mean_.shape[0]}), got {F.shape}")
        Z = (F - self.x_mean_) / self.x_std_
        mean = np.empty((F.shape[0], len(self.gps_)))
        std = np.empty_like(mean)
        for start in range(0, F.shape[0], _PREDICT_CHUNK):
            z = Z[start:start + _PREDICT_CHUNK]
            for j, gp in enumerate(self.gps_):
                m, s = gp.predict(z, return_std=True)
                mean[start:start + z.shape[0], j] = m
                std[start:start + z.shape[0], j] = s
        return mean, std

    def kernels(self) -> list[str]:
        """Fitted kernels as strings (one per cost), for the report."""
        return [str(gp.kernel_) for gp in self.gps_]


def select_lowest_variance(means: np.ndarray,
                           stds: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row and cost, the model with the smallest predictive std (M_GP^tt rule).

    ``means``, ``stds``: (n_models, m, k).  Returns (mean (m, k), std (m, k),
    model index (m, k)); ties go to the lowest model index, NaN stds never win unless
    all are NaN.
    """
    mu = np.asarray(means, dtype=np.float64)
    sd = np.asarray(stds, dtype=np.float64)
    if mu.shape != sd.shape or mu.ndim != 3 or mu.shape[0] == 0:
        raise ValueError(f"means {mu.shape} and stds {sd.shape} must be equal (n_models, m, k)")
    key = np.where(np.isnan(sd), np.inf, sd)
    idx = np.argmin(key, axis=0)
    pick = idx[None]
    return (np.take_along_axis(mu, pick, 0)[0], np.take_along_axis(sd, pick, 0)[0], idx)


class TerrainGPModel:
    """M_GP^tt: one GPCostModel per labelled terrain, lowest-variance prediction wins."""

    def __init__(self, kernel: str = "rbf", subset: int | None = None, seed: int = 0) -> None:
        self.kernel = kernel
        self.subset = subset
        self.seed = int(seed)
        self.models_: dict[int, GPCostModel] = {}
        self.fit_seconds_ = 0.0

    def fit(self, F: np.ndarray, C: np.ndarray, labels: np.ndarray,
            progress=None) -> TerrainGPModel:
        """Fit one GP set per label >= 0 that has at least 2 descriptors.

        ``progress`` is an optional callable called once per fitted terrain (a tqdm update).
        """
        lab = np.asarray(labels)
        F = np.asarray(F, dtype=np.float64)
        C = np.asarray(C, dtype=np.float64)
        if lab.shape != (F.shape[0],):
            raise ValueError(f"labels must have shape ({F.shape[0]},), got {lab.shape}")
        t0 = time.perf_counter()
        self.models_ = {}
        for k in np.unique(lab[lab >= 0]):
            sel = lab == k
            if sel.sum() >= 2:
                self.models_[int(k)] = GPCostModel(self.kernel, self.subset,
                                                   self.seed + int(k)).fit(F[sel], C[sel])
            if progress is not None:
                progress()
        if not self.models_:
            raise ValueError("TerrainGPModel.fit: no label has 2 or more descriptors")
        self.fit_seconds_ = time.perf_counter() - t0
        return self

    @property
    def terrains(self) -> list[int]:
        """Labels with a fitted GP set, ascending (model index order of predict)."""
        return sorted(self.models_)

    def predict(self, F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(mean (m, k), std (m, k), chosen terrain label (m, k)) by lowest variance."""
        if not self.models_:
            raise ValueError("TerrainGPModel.predict: not fitted; call fit first")
        labels = self.terrains
        outs = [self.models_[k].predict(F) for k in labels]
        mean, std, idx = select_lowest_variance(np.stack([o[0] for o in outs]),
                                                np.stack([o[1] for o in outs]))
        return mean, std, np.asarray(labels)[idx]
