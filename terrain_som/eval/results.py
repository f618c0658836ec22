"""Typed results of the evaluation protocol; ``report.json`` is :meth:`EvaluationResult.to_json`.

Costs in SI units (c1 [W], c2 [m/s], c3 [rad^2]); R in %; path costs in W * cells; times
in s unless a name says ms or us.  See docs/design/evaluation.md.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np


@dataclass
class RatioSummary:
    """R of one model over the trials: mean and std per cost, and every trial's (c1, c2, c3)."""

    mean: list[float]
    std: list[float]
    trials: list[list[float]]

    @classmethod
    def of(cls, per_trial: list[list[float]]) -> RatioSummary:
        """Summary of per-trial ratio rows."""
        a = np.asarray(per_trial, dtype=np.float64).reshape(len(per_trial), -1)
        return cls(a.mean(axis=0).tolist(), a.std(axis=0).tolist(), a.tolist())


@dataclass
class ClusterTable:
    """Terrain-type ratios T_{i,l} [%] (eq. 3) of the chosen k-means clustering."""

    n_clusters: int
    table: list[list[float]]
    db_scores: dict[str, float]
    lattice: int | None = None  # set for the clustering of SOM prototypes (Table 6)


@dataclass
class PathRecord:
    """Table 4 numbers of one model over the grids: C (priced with M_ref), C_pred, Delta [%]."""

    C: list[float] = field(default_factory=list)
    C_pred: list[float] = field(default_factory=list)
    delta: list[float] = field(default_factory=list)
    C_mean: float = math.nan
    C_std: float = math.nan
    delta_mean: float = math.nan
    delta_std: float = math.nan


@dataclass
class PathResults:
    """Table 4: per model, the paths planned on its predicted c1 on every zig-zag grid."""

    models: dict[str, PathRecord]
    reference_optimum: float
    start_row_col: list[int]
    goal_row_col: list[int]
    unit: str
    predictions_per_grid: int
    unique_descriptors: int


@dataclass
class DatasetInfo:
    """What was evaluated: source and sizes of T_all and G, trail descriptors per terrain."""

    source: str
    T_all: int
    G: int
    G_labelled: int
    G_true_known: int
    trail_counts: dict[str, int]
    n_grids: int


@dataclass
class ReferenceModel:
    """M_ref: per-terrain (rows, TERRAINS order) mean and std of each cost (None: no data)."""

    mean: list[list[float | None]]
    std: list[list[float | None]]
    units: list[str]


@dataclass
class GPInfo:
    """The Gaussian-process models as fitted: kernel, training sizes, kernels, choices."""

    kernel: str
    gp_train_size: int
    gp_tt_train_sizes: dict[str, int]
    gp_kernels: list[str]
    gp_tt_kernels: dict[str, list[str]]
    convergence_warnings: int
    gp_tt_choice_counts: dict[str, dict[str, int]]


@dataclass
class EvaluationResult:
    """Every number of one ``terrain_som evaluate`` run."""

    config: dict[str, Any]
    dataset: DatasetInfo
    M_ref: ReferenceModel
    gp: GPInfo
    R_ref: dict[str, RatioSummary]
    R_gptt: dict[str, RatioSummary]
    R_all: dict[str, RatioSummary]
    R_true: dict[str, RatioSummary]
    table5: ClusterTable
    table6: ClusterTable
    paths: PathResults
    timings: dict[str, Any]
    paper: dict[str, Any]
    checks: dict[str, bool] = field(default_factory=dict)
    runtime_s: float = math.nan

    def ratio_blocks(self) -> dict[str, dict[str, RatioSummary]]:
        """Return the four correctness-ratio tables by name."""
        return {
            'R_ref': self.R_ref,
            'R_gptt': self.R_gptt,
            'R_all': self.R_all,
            'R_true': self.R_true,
        }

    def to_json(self) -> dict[str, Any]:
        """JSON-able dict of everything (``report.json``)."""
        out = asdict(self)
        if out['table5'].get('lattice') is None:
            out['table5'].pop('lattice')
        return out
