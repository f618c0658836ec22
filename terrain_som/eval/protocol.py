"""The evaluation protocol of Faigl and Prágr (Tables 2-6, Figs. 2, 4, 5), one function per model.

Models learned from T_all: ``M_ref``, ``GP_tt``, ``GP``, ``SOM_<n>`` / ``SOM3_<n>``,
``clustering_classification``, ``SOM_classification_10``; metrics: correctness ratios
(eq. 2), terrain-type ratios (eq. 3), zig-zag path costs (eq. 4), timings.  Costs in SI
units.  See docs/design/evaluation.md.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from terrain_som.core.descriptor import COST_FIELDS, COST_SLICE, COST_UNITS, DIM, FEATURE_SLICE
from terrain_som.core.planner import (
    PAPER_GOAL,
    PAPER_START,
    ReferenceEvaluation,
    evaluate_on_reference,
)
from terrain_som.core.som import SelfOrganizingMap, knn_predict
from terrain_som.core.table1 import TERRAINS, reference_means, reference_stds
from terrain_som.core.terrain_clustering import (
    label_prototypes,
    select_clusters,
    terrain_ratio_table,
)
from terrain_som.eval.datasets import Dataset
from terrain_som.eval.gp import GPCostModel, TerrainGPModel
from terrain_som.eval.metrics import correctness_ratio, mean_std, reference_model
from terrain_som.eval.paper import DATASET, PAPER
from terrain_som.eval.results import (
    ClusterTable,
    DatasetInfo,
    EvaluationResult,
    GPInfo,
    PathRecord,
    PathResults,
    RatioSummary,
    ReferenceModel,
)

#: Sanity threshold checked by --quick in CI: SOM3_10's mean path Delta [%].
MAX_SOM3_DELTA_PERCENT = 3.0


@dataclass
class EvalConfig:
    """Protocol parameters (full mode defaults; :func:`quick_config` for --quick)."""

    quick: bool = False
    trials: int = 20
    lattices: tuple[int, ...] = (10, 20, 30)
    epochs: int = 300
    gp_subset: int | None = 1000  # M_GP training descriptors (of T_all)
    gp_tt_subset: int | None = None  # per-terrain M_GP^tt training descriptors (None: all)
    gp_kernel: str = 'rbf'
    gp_max_iter: int = 200  # L-BFGS-B iterations per GP hyper-parameter fit
    gp_tt_select: str = 'relative'  # M_GP^tt "lowest variance" reading (gp.SELECT_RULES)
    n_grids: int = 20
    cluster_n_init: int = 10
    minisom_epochs: int = 5
    seed: int = 0
    # simulated data set sizes: the paper's (section 4)
    n_trail: int = DATASET['T_all']
    n_test: int = DATASET['G']
    n_test_labelled: int = DATASET['G_labelled']
    progress: bool = True
    figures: bool = True
    notes: list[str] = field(default_factory=list)


def quick_config(**overrides) -> EvalConfig:
    """Return the --quick protocol: 3 trials, 5 grids, GP subsets 300 / 100, 3 k-means restarts."""
    cfg = EvalConfig(
        quick=True,
        trials=3,
        n_grids=5,
        gp_subset=300,
        gp_tt_subset=100,
        gp_max_iter=30,
        cluster_n_init=3,
        minisom_epochs=1,
    )
    for key, val in overrides.items():
        setattr(cfg, key, val)
    return cfg


@dataclass
class FigureData:
    """Arrays the figures draw: test set, first-trial predictions, U-matrix, grid-1 paths."""

    G: np.ndarray
    G_labels: np.ndarray
    preds: dict[str, np.ndarray]
    ref_mu: np.ndarray
    umatrix: np.ndarray
    proto_clusters: np.ndarray
    cls_lattice: int
    terrain: np.ndarray
    first_paths: dict[str, ReferenceEvaluation]


def _progress(cfg: EvalConfig, total: int, desc: str):
    from tqdm import tqdm

    return tqdm(
        total=total,
        desc=desc,
        file=sys.stderr,
        disable=not cfg.progress,
        leave=False,
        dynamic_ncols=True,
    )


def classification_prototypes(protos: np.ndarray, cluster_labels: np.ndarray) -> np.ndarray:
    """Prototypes whose cost part is replaced by their cluster's mean cost (classification)."""
    P = np.asarray(protos, dtype=np.float64).copy()
    for c in np.unique(cluster_labels):
        sel = cluster_labels == c
        P[sel, COST_SLICE] = P[sel, COST_SLICE].mean(axis=0)
    return P


def predict_nearest(protos: np.ndarray, F: np.ndarray, k: int) -> np.ndarray:
    """(m, 3) costs of the k nearest prototypes in d_sa (IDW, terrain_som.core.som.knn_predict)."""
    return knn_predict(protos, F, k=k, inputs=FEATURE_SLICE)


class _Scorer:
    """Correctness ratios of predictions of G against the three references, per model."""

    def __init__(self, ds: Dataset, ref_mu: np.ndarray, ref_sd: np.ndarray) -> None:
        self.lab = ds.G_labels >= 0
        self.true = ds.G_true >= 0
        self.mu_ref, self.sd_ref = ref_mu[ds.G_labels[self.lab]], ref_sd[ds.G_labels[self.lab]]
        self.mu_true = reference_means()[ds.G_true[self.true]]
        self.sd_true = reference_stds()[ds.G_true[self.true]]
        self.tt_mean = self.tt_std = None
        self.blocks: dict[str, dict[str, list]] = {
            'R_ref': {},
            'R_gptt': {},
            'R_all': {},
            'R_true': {},
        }

    def add(self, key: str, pred: np.ndarray) -> None:
        """Score one trial of model ``key``: pred (m, 3) costs of G."""

        def ratios(p, mu, sd):
            return [float(v) for v in correctness_ratio(p, mu, sd)]

        b = self.blocks
        b['R_ref'].setdefault(key, []).append(ratios(pred[self.lab], self.mu_ref, self.sd_ref))
        b['R_gptt'].setdefault(key, []).append(
            ratios(pred[self.lab], self.tt_mean[self.lab], self.tt_std[self.lab])
        )
        b['R_all'].setdefault(key, []).append(ratios(pred, self.tt_mean, self.tt_std))
        if self.true.any():
            b['R_true'].setdefault(key, []).append(
                ratios(pred[self.true], self.mu_true, self.sd_true)
            )

    def summaries(self) -> dict[str, dict[str, RatioSummary]]:
        """Per table, model -> RatioSummary (M_GP^tt is left out of its own tables)."""
        out = {
            name: {k: RatioSummary.of(v) for k, v in block.items()}
            for name, block in self.blocks.items()
        }
        for name in ('R_gptt', 'R_all'):
            out[name].pop('GP_tt', None)  # the reference itself
        return out


# ----------------------------------------------------------------------------- models


def gp_models(
    ds: Dataset, cfg: EvalConfig
) -> tuple[TerrainGPModel, GPCostModel, GPInfo, dict[str, float], dict[str, np.ndarray]]:
    """M_GP^tt and M_GP fitted on T_all; their info, timings and predictions of G."""
    F_T, C_T, lab_T = ds.T[:, FEATURE_SLICE], ds.T[:, COST_SLICE], ds.T_labels
    F_G = ds.G[:, FEATURE_SLICE]
    n_terr = int(np.unique(lab_T[lab_T >= 0]).size)
    bar = _progress(cfg, n_terr + 1, 'GP fitting')
    gptt = TerrainGPModel(
        cfg.gp_kernel, cfg.gp_tt_subset, cfg.seed, cfg.gp_max_iter, cfg.gp_tt_select
    ).fit(F_T, C_T, lab_T, progress=lambda: bar.update(1))
    gp = GPCostModel(cfg.gp_kernel, cfg.gp_subset, cfg.seed, cfg.gp_max_iter).fit(F_T, C_T)
    bar.update(1)
    bar.close()
    tt_mean, tt_std, tt_pick = gptt.predict(F_G)
    t0 = time.perf_counter()
    gp_mean, _ = gp.predict(F_G)
    gp_pred_s = time.perf_counter() - t0
    timings = {
        'gp_learn_s': gp.fit_seconds_,
        'gp_tt_learn_s': gptt.fit_seconds_,
        'gp_predict_ms_per_cost': 1e3 * gp_pred_s / (len(F_G) * 3),
    }
    info = GPInfo(
        kernel=cfg.gp_kernel,
        gp_train_size=gp.n_train_,
        gp_tt_train_sizes={TERRAINS[k]: m.n_train_ for k, m in gptt.models_.items()},
        gp_kernels=gp.kernels(),
        gp_tt_kernels={TERRAINS[k]: m.kernels() for k, m in gptt.models_.items()},
        convergence_warnings=gp.convergence_warnings_
        + sum(m.convergence_warnings_ for m in gptt.models_.values()),
        gp_tt_choice_counts={
            c: {TERRAINS[k]: int((tt_pick[:, j] == k).sum()) for k in gptt.terrains}
            for j, c in enumerate(COST_FIELDS)
        },
    )
    preds = {'GP_tt': tt_mean, 'GP': gp_mean, '_tt_std': tt_std}
    return gptt, gp, info, timings, preds


def clustering_model(ds: Dataset, cfg: EvalConfig) -> tuple[np.ndarray, ClusterTable, float]:
    """Clustering-classification: k-means + DB on T_all; (centres, Table 5, seconds)."""
    t0 = time.perf_counter()
    cl_T = select_clusters(ds.T, n_init=cfg.cluster_n_init, seed=cfg.seed)
    seconds = time.perf_counter() - t0
    lab_sel = ds.T_labels >= 0
    table5 = terrain_ratio_table(cl_T.labels[lab_sel], ds.T_labels[lab_sel], len(TERRAINS))
    table = ClusterTable(
        cl_T.n_clusters, table5.tolist(), {str(k): v for k, v in cl_T.db_scores.items()}
    )
    return cl_T.centers, table, seconds  # k-means centres = cluster means of all 8 dims


@dataclass
class _SomTrials:
    models: dict[int, list[np.ndarray]]
    cls_models: list[np.ndarray]
    cls_key: str
    cls_lattice: int
    table6: ClusterTable
    umatrix: np.ndarray
    proto_clusters: np.ndarray
    learn_s: dict[int, list[float]]
    cluster_s: list[float]


def som_models(
    ds: Dataset, cfg: EvalConfig, scorer: _Scorer, preds: dict[str, np.ndarray]
) -> _SomTrials:
    """M_SOM, M_SOM3 and the SOM classification model, one SOM per trial and lattice.

    Every trial's predictions of G are scored; the first trial's are kept in ``preds``.
    """
    T, F_G = ds.T, ds.G[:, FEATURE_SLICE]
    lab_sel = ds.T_labels >= 0
    SelfOrganizingMap(2, 2, DIM).fit(T[:10], epochs=1).predict(F_G[:4])  # numba warm-up
    models: dict[int, list[np.ndarray]] = {n: [] for n in cfg.lattices}
    cls_models: list[np.ndarray] = []
    learn_s: dict[int, list[float]] = {n: [] for n in cfg.lattices}
    cluster_s: list[float] = []
    cls_lattice = 10 if 10 in cfg.lattices else min(cfg.lattices)
    cls_key = f'SOM_classification_{cls_lattice}'
    first = None
    bar = _progress(cfg, cfg.trials * len(cfg.lattices), 'SOM trials')
    for trial in range(cfg.trials):
        seed = trial + 1000 * cfg.seed
        for n in cfg.lattices:
            som = SelfOrganizingMap(n, n, DIM, seed=seed)
            t0 = time.perf_counter()
            som.fit(T, epochs=cfg.epochs)
            learn_s[n].append(time.perf_counter() - t0)
            P = som.prototypes
            models[n].append(P)
            for k, key in ((1, f'SOM_{n}'), (3, f'SOM3_{n}')):
                pred = predict_nearest(P, F_G, k)
                if trial == 0:
                    preds[key] = pred
                scorer.add(key, pred)
            if n == cls_lattice:
                t0 = time.perf_counter()
                cl_P = select_clusters(P, n_init=cfg.cluster_n_init, seed=cfg.seed)
                cluster_s.append(time.perf_counter() - t0)
                Pc = classification_prototypes(P, cl_P.labels)
                cls_models.append(Pc)
                pred = predict_nearest(Pc, F_G, 1)
                if trial == 0:
                    preds[cls_key] = pred
                    proto_lab = label_prototypes(P, T[lab_sel], ds.T_labels[lab_sel])
                    table6 = terrain_ratio_table(cl_P.labels, proto_lab, len(TERRAINS))
                    first = (
                        ClusterTable(
                            cl_P.n_clusters,
                            table6.tolist(),
                            {str(k): v for k, v in cl_P.db_scores.items()},
                            lattice=cls_lattice,
                        ),
                        som.umatrix(),
                        cl_P.labels,
                    )
                scorer.add(cls_key, pred)
            bar.update(1)
    bar.close()
    return _SomTrials(
        models, cls_models, cls_key, cls_lattice, first[0], first[1], first[2], learn_s, cluster_s
    )


def _time_predict(protos: np.ndarray, F: np.ndarray, repeat: int = 3) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        predict_nearest(protos, F, 3)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def minisom_seconds(
    T: np.ndarray, n: int, epochs: int, target_epochs: int, seed: int
) -> float | None:
    """MiniSom's training time [s] on T (n x n), run ``epochs`` and scaled to ``target_epochs``."""
    try:
        from minisom import MiniSom
    except ImportError:  # pragma: no cover - optional peer
        return None
    ms = MiniSom(
        n,
        n,
        T.shape[1],
        sigma=10.0,
        learning_rate=0.99,
        neighborhood_function='gaussian',
        random_seed=seed,
    )
    ms.random_weights_init(T)
    t0 = time.perf_counter()
    ms.train(T, epochs * T.shape[0], random_order=True)
    return (time.perf_counter() - t0) * target_epochs / epochs


# ----------------------------------------------------------------------------- paths


def reference_path_evaluation(
    predicted_c1: np.ndarray, reference_c1: np.ndarray
) -> ReferenceEvaluation:
    """Table 4 numbers of one grid: plan on predicted c1, price with reference c1 [W * cells]."""
    return evaluate_on_reference(predicted_c1, reference_c1, PAPER_START, PAPER_GOAL)


def path_evaluation(
    zz: dict,
    ref_mu: np.ndarray,
    gptt: TerrainGPModel,
    gp: GPCostModel,
    cl_centres: np.ndarray,
    soms: _SomTrials,
    cfg: EvalConfig,
) -> tuple[PathResults, dict[str, ReferenceEvaluation], np.ndarray]:
    """Table 4: every model's c1 path on every zig-zag grid; (results, grid-1 paths, terrain)."""
    desc = np.asarray(zz['descriptors'], dtype=np.float64)
    terrain = np.asarray(zz['terrain'], dtype=np.int64)
    if np.any(np.isnan(ref_mu[terrain, 0])):
        raise ValueError('the zig-zag grid has a terrain that the labelled trail lacks')
    ref_c1 = ref_mu[terrain, 0]
    n_grids = desc.shape[0]
    flat = desc[..., FEATURE_SLICE].reshape(-1, FEATURE_SLICE.stop)
    uniq, inv = np.unique(flat, axis=0, return_inverse=True)  # grid descriptors repeat
    inv = inv.reshape(-1)
    shape = desc.shape[:3]
    per_cell: dict[str, np.ndarray] = {'M_ref': np.broadcast_to(ref_c1, shape)}
    per_cell['GP_tt'] = gptt.predict(uniq)[0][inv, 0].reshape(shape)
    per_cell['GP'] = gp.predict(uniq)[0][inv, 0].reshape(shape)
    per_cell['clustering_classification'] = predict_nearest(cl_centres, uniq, 1)[inv, 0].reshape(
        shape
    )

    def trial_grids(models: list[np.ndarray], k: int) -> np.ndarray:
        # grid g uses the model of trial g mod trials
        out = np.empty(shape)
        cache: dict[int, np.ndarray] = {}
        for g in range(n_grids):
            t = g % len(models)
            if t not in cache:
                cache[t] = predict_nearest(models[t], uniq, k)[:, 0]
            out[g] = cache[t][inv].reshape(shape)[g]
        return out

    for n, models in soms.models.items():
        per_cell[f'SOM_{n}'] = trial_grids(models, 1)
        per_cell[f'SOM3_{n}'] = trial_grids(models, 3)
    per_cell[soms.cls_key] = trial_grids(soms.cls_models, 1)
    records: dict[str, PathRecord] = {}
    first: dict[str, ReferenceEvaluation] = {}
    bar = _progress(cfg, n_grids, 'path grids')
    for g in range(n_grids):
        for key, grids in per_cell.items():
            ev = reference_path_evaluation(grids[g], ref_c1)
            rec = records.setdefault(key, PathRecord())
            rec.C.append(ev.cost)
            rec.C_pred.append(ev.predicted_cost)
            rec.delta.append(ev.delta_percent)
            if g == 0:
                first[key] = ev
        bar.update(1)
    bar.close()
    for rec in records.values():
        rec.C_mean, rec.C_std = mean_std(rec.C)
        rec.delta_mean, rec.delta_std = mean_std(rec.delta)
    paths = PathResults(
        records,
        float(first['M_ref'].reference_cost),
        list(PAPER_START),
        list(PAPER_GOAL),
        'W * cells (c1 [W], unit cell size)',
        int(np.prod(desc.shape[1:3])),
        int(len(uniq)),
    )
    return paths, first, terrain


# ----------------------------------------------------------------------------- protocol


def run_evaluation(ds: Dataset, zz: dict, cfg: EvalConfig) -> tuple[EvaluationResult, FigureData]:
    """Run the whole protocol; return (every number, arrays for the figures)."""
    t_start = time.perf_counter()
    C_T = ds.T[:, COST_SLICE]
    F_G = ds.G[:, FEATURE_SLICE]
    lab_mask = ds.G_labels >= 0
    ref_mu, ref_sd, ref_counts = reference_model(C_T, ds.T_labels, len(TERRAINS))
    if np.any(np.isnan(ref_mu[ds.G_labels[lab_mask]])):
        raise ValueError('a labelled test descriptor has a terrain absent from the trail')
    scorer = _Scorer(ds, ref_mu, ref_sd)

    gptt, gp, gp_info, timings, preds = gp_models(ds, cfg)
    scorer.tt_mean, scorer.tt_std = preds['GP_tt'], preds.pop('_tt_std')
    cl_centres, table5, timings['cluster_trail_s'] = clustering_model(ds, cfg)
    preds['clustering_classification'] = predict_nearest(cl_centres, F_G, 1)
    soms = som_models(ds, cfg, scorer, preds)
    for key in ('GP_tt', 'GP', 'clustering_classification'):
        scorer.add(key, preds[key])

    timings['som_learn_s'] = {str(n): float(np.mean(v)) for n, v in soms.learn_s.items()}
    timings['som_learn_s_std'] = {str(n): float(np.std(v)) for n, v in soms.learn_s.items()}
    F_big = np.tile(F_G, (max(1, 200_000 // len(F_G)), 1))
    timings['som_predict_us'] = {
        str(n): 1e6 * _time_predict(soms.models[n][0], F_big) / len(F_big) for n in cfg.lattices
    }
    timings['som_predict_n'] = int(len(F_big))
    if soms.cluster_s:
        timings['cluster_prototypes_s'] = float(np.mean(soms.cluster_s))
    bar = _progress(cfg, len(cfg.lattices), 'MiniSom')
    mini = {}
    for n in cfg.lattices:
        mini[str(n)] = minisom_seconds(ds.T, n, cfg.minisom_epochs, cfg.epochs, cfg.seed)
        bar.update(1)
    bar.close()
    timings['minisom_learn_s'] = mini
    timings['minisom_epochs_run'] = cfg.minisom_epochs

    t0 = time.perf_counter()
    paths, first_paths, terrain = path_evaluation(zz, ref_mu, gptt, gp, cl_centres, soms, cfg)
    timings['paths_s'] = time.perf_counter() - t0

    ratios = scorer.summaries()
    result = EvaluationResult(
        config={k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()},
        dataset=DatasetInfo(
            ds.source,
            int(len(ds.T)),
            int(len(ds.G)),
            int(lab_mask.sum()),
            int((ds.G_true >= 0).sum()),
            {TERRAINS[k]: int(c) for k, c in enumerate(ref_counts)},
            int(len(zz['descriptors'])),
        ),
        M_ref=ReferenceModel(_nan_to_none(ref_mu), _nan_to_none(ref_sd), list(COST_UNITS)),
        gp=gp_info,
        R_ref=ratios['R_ref'],
        R_gptt=ratios['R_gptt'],
        R_all=ratios['R_all'],
        R_true=ratios['R_true'],
        table5=table5,
        table6=soms.table6,
        paths=paths,
        timings=timings,
        paper=PAPER,
    )
    result.checks = sanity_checks(result)
    result.runtime_s = time.perf_counter() - t_start
    figures = FigureData(
        ds.G,
        ds.G_labels,
        preds,
        ref_mu,
        soms.umatrix,
        soms.proto_clusters,
        soms.cls_lattice,
        terrain,
        first_paths,
    )
    return result, figures


def _nan_to_none(a: np.ndarray) -> list:
    return [[None if math.isnan(v) else float(v) for v in row] for row in np.asarray(a)]


def sanity_checks(res: EvaluationResult) -> dict[str, bool]:
    """Evaluate the CI checks: SOM3 beats SOM on R(c1), SOM3 10x10 Delta < 3 %, consistency."""
    from terrain_som.eval.metrics import table_is_consistent

    checks: dict[str, bool] = {}
    for n in res.config['lattices']:
        a, b = res.R_ref.get(f'SOM3_{n}'), res.R_ref.get(f'SOM_{n}')
        if a and b:
            checks[f'SOM3_{n} beats SOM_{n} on R(c1) vs M_ref'] = a.mean[0] > b.mean[0]
    som3 = res.paths.models.get('SOM3_10')
    if som3 is not None:
        checks[f'SOM3_10 path Delta < {MAX_SOM3_DELTA_PERCENT:g} %'] = (
            som3.delta_mean < MAX_SOM3_DELTA_PERCENT
        )
    checks['Table 5 and 6 sum to 100 %'] = table_is_consistent(
        res.table5.table
    ) and table_is_consistent(res.table6.table)
    checks['Table 5/6 row count = chosen cluster count'] = (
        len(res.table5.table) == res.table5.n_clusters
        and len(res.table6.table) == res.table6.n_clusters
    )
    ratios = [
        v
        for block in res.ratio_blocks().values()
        for s in block.values()
        for row in s.trials
        for v in row
    ]
    checks['every R in [0, 100] %'] = bool(ratios) and all(0.0 <= v <= 100.0 for v in ratios)
    deltas = [d for rec in res.paths.models.values() for d in rec.delta]
    checks['every path Delta >= 0 (reference optimum is optimal)'] = all(
        d >= -1e-9 for d in deltas
    )
    checks['M_ref as predictor gives Delta = 0'] = all(
        abs(d) <= 1e-9 for d in res.paths.models['M_ref'].delta
    )
    n_trials = res.config['trials']
    checks['every SOM model has one R per trial'] = all(
        len(s.trials) == n_trials for k, s in res.R_ref.items() if k.startswith('SOM')
    )
    return checks
