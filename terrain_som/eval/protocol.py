"""``terrain_som evaluate``: reproduce Faigl and Prágr's evaluation (Tables 2-6, Figs 2, 4, 5).

Data: by default the simulator's descriptor-level data sets (``terrain_som simulate
trails``: labelled trail T_all and test set G, cached under ``OUT/data``) and the
paper's 380 x 30 zig-zag grids (:func:`terrain_som.sim.scenarios.generate_zigzag`,
descriptors drawn per cell from T_all of the cell's true terrain).  ``--trails PATH``
evaluates any data set in the documented layout instead (``trails.npz`` or a directory
with ``T_all.csv`` and ``G.csv``, columns ``s1,s2,s3,a1,a2,c1,c2,c3,label,true_label``;
label = index in :data:`terrain_som.core.terrains.TERRAINS` or -1; true_label -1 if unknown);
``--zigzag FILE`` takes a ``zigzag.npz``, else the grids are drawn from the given trail.

Models (section 2 and 4), learned from T_all:

* ``M_ref``: per-terrain mean / std of each cost of the labelled trail;
* ``GP_tt`` (M_GP^tt): one GP per terrain and cost; lowest predictive variance wins;
* ``GP`` (M_GP): one GP per cost over a seeded subset of the unlabelled T_all;
* ``SOM_<n>`` / ``SOM3_<n>``: n x n SOM, paper schedule (G0 = 10, mu = 0.99,
  alpha = 0.05, 300 epochs, raw descriptors), k = 1 / k = 3 IDW prediction, one SOM per
  trial (seed = trial index + 1000 * --seed);
* ``clustering_classification``: k-means + Davies-Bouldin (2..30) on the 8-D trail
  descriptors; a feature is classified to the nearest cluster mean in d_sa and gets
  that cluster's mean cost;
* ``SOM_classification_10``: the same clustering of the 10 x 10 prototypes; a feature
  gets the mean cost of the cluster of its nearest prototype (in d_sa).

Metrics: correctness ratios (eq. 2) against M_ref on the labelled test descriptors
(Table 2 top), against M_GP^tt on the labelled ones (Table 2 bottom) and on all of them
(Table 3), and against the true Table 1 cost model where ``true_label`` is known;
terrain-type ratios T_{i,l} (eq. 3, Tables 5 and 6); path costs on the zig-zag grids
with c1 (eq. 4, Table 4; grid g uses the SOM of trial g mod trials); timings.

Outputs under ``--out``: ``report.md`` (tables beside the paper's values), ``report.json``
(every number), ``fig2_predicted_c2.png``, ``fig4_paths.png``, ``fig5_umatrix.png``.
Exit status: 0 when the sanity checks pass, 1 when one fails.

Runtime on the 2-core development machine (measured, including data generation):
``--quick`` 49 s, the full protocol (20 trials, GP subsets 1000 / all, 20 grids) 170 s;
the report's ``runtime`` line gives the value of each run.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from terrain_som.eval.gp import SELECT_RULES, GPCostModel, TerrainGPModel
from terrain_som.eval.metrics import correctness_ratio, mean_std, reference_model, table_is_consistent
from terrain_som.eval.paper import PAPER
from terrain_som.core.planner import PAPER_GOAL, PAPER_GRID_SHAPE, PAPER_START, evaluate_on_reference
from terrain_som.core.som.estimator import SelfOrganizingMap, knn_predict
from terrain_som.core.terrain_types import label_prototypes, select_clusters, terrain_ratio_table
from terrain_som.core.terrains import FEATURES, TERRAINS, reference_means, reference_stds

COSTS = ("c1", "c2", "c3")
COST_UNITS = ("W", "m/s", "rad^2")
#: Human-readable names of the model keys.
MODEL_NAMES: dict[str, str] = {
    "M_ref": "M_ref", "GP_tt": "M_GP^tt", "GP": "M_GP",
    "clustering_classification": "M_clustering-classification",
    "SOM_classification_10": "M_SOM^10x10-classification",
}
for _n in (10, 20, 30):
    MODEL_NAMES[f"SOM_{_n}"] = f"M_SOM^{_n}x{_n}"
    MODEL_NAMES[f"SOM3_{_n}"] = f"M_SOM3^{_n}x{_n}"
#: Sanity thresholds checked by --quick in CI.
MAX_SOM3_DELTA_PERCENT = 3.0


@dataclass
class EvalConfig:
    """Protocol parameters (full mode defaults; :func:`quick_config` for --quick)."""

    quick: bool = False
    trials: int = 20
    lattices: tuple[int, ...] = (10, 20, 30)
    epochs: int = 300
    gp_subset: int | None = 1000       # M_GP training descriptors (of T_all)
    gp_tt_subset: int | None = None    # per-terrain M_GP^tt training descriptors (None: all)
    gp_kernel: str = "rbf"
    gp_max_iter: int = 200             # L-BFGS-B iterations per GP hyper-parameter fit
    gp_tt_select: str = "relative"     # M_GP^tt "lowest variance" reading (gp.SELECT_RULES)
    n_grids: int = 20
    cluster_n_init: int = 10
    minisom_epochs: int = 5
    seed: int = 0
    n_trail: int = 2177
    n_test: int = 4355
    n_test_labelled: int = 1153
    progress: bool = True
    figures: bool = True
    notes: list[str] = field(default_factory=list)


def quick_config(**overrides) -> EvalConfig:
    """Return the --quick protocol: 3 trials, 5 grids, GP subsets 300 / 100, 3 k-means restarts."""
    cfg = EvalConfig(quick=True, trials=3, n_grids=5, gp_subset=300, gp_tt_subset=100,
                     gp_max_iter=30, cluster_n_init=3, minisom_epochs=1)
    for key, val in overrides.items():
        setattr(cfg, key, val)
    return cfg


# ----------------------------------------------------------------------------- data


@dataclass
class Dataset:
    """Trail T (n, 8) + labels, test set G (m, 8) + labels (-1 = unlabelled) + true labels."""

    T: np.ndarray
    T_labels: np.ndarray
    G: np.ndarray
    G_labels: np.ndarray
    G_true: np.ndarray
    source: str


def validate_dataset(T, T_labels, G, G_labels, G_true, source: str) -> Dataset:
    """Check shapes, finiteness and label ranges of a trails data set; return a Dataset."""
    T = np.asarray(T, dtype=np.float64)
    G = np.asarray(G, dtype=np.float64)
    n_lab = len(TERRAINS)
    arrays = {}
    for name, d in (("T", T), ("G", G)):
        if d.ndim != 2 or d.shape[1] != 8 or d.shape[0] == 0:
            raise ValueError(f"{source}: {name} must be a non-empty (n, 8) array of "
                             f"s1,s2,s3,a1,a2,c1,c2,c3, got shape {d.shape}")
        if name == "T" and not np.all(np.isfinite(d)):
            raise ValueError(f"{source}: the trail contains NaN or inf descriptors")
        if name == "G" and not np.all(np.isfinite(d[:, FEATURES])):
            raise ValueError(f"{source}: the test set contains NaN or inf features")
    for name, lab, n in (("T_labels", T_labels, T.shape[0]), ("G_labels", G_labels, G.shape[0]),
                         ("G_true", G_true, G.shape[0])):
        a = np.asarray(lab)
        if a.shape != (n,) or not np.all(np.equal(np.mod(a, 1), 0)):
            raise ValueError(f"{source}: {name} must be {n} integer labels, got {a.shape}")
        a = a.astype(np.int64)
        if a.min() < -1 or a.max() >= n_lab:
            raise ValueError(f"{source}: {name} must be -1 or 0..{n_lab - 1} "
                             f"(indices into {', '.join(TERRAINS)})")
        arrays[name] = a
    if not np.any(arrays["T_labels"] >= 0):
        raise ValueError(f"{source}: the trail has no labelled descriptor; M_ref and "
                         "M_GP^tt need a labelled trail")
    if not np.any(arrays["G_labels"] >= 0):
        raise ValueError(f"{source}: the test set has no labelled descriptor (R needs some)")
    return Dataset(T, arrays["T_labels"], G, arrays["G_labels"], arrays["G_true"], source)


def load_dataset(path: str | Path) -> Dataset:
    """Read ``trails.npz`` or a directory with it or with ``T_all.csv`` and ``G.csv``."""
    from terrain_som.sim.scenarios import load_trails
    p = Path(path)
    if not p.exists():
        raise ValueError(f"{p}: no such file or directory")
    if p.is_dir() and not (p / "trails.npz").exists():
        missing = [f for f in ("T_all.csv", "G.csv") if not (p / f).exists()]
        if missing:
            raise ValueError(f"{p}: needs trails.npz or {' and '.join(missing)}")
    try:
        ds = load_trails(p)
    except (KeyError, OSError) as exc:
        raise ValueError(f"{p}: not a trails data set: {exc}") from exc
    return validate_dataset(ds.T, ds.T_labels, ds.G, ds.G_labels, ds.G_true, str(p))


def simulated_dataset(cfg: EvalConfig, cache_dir: Path | None) -> Dataset:
    """Generate (or reload) the simulator trails of cfg, cached as ``cache_dir/trails.npz``."""
    from terrain_som.sim.scenarios import generate_trails, save_trails
    key = {"seed": cfg.seed, "n_trail": cfg.n_trail, "n_test": cfg.n_test,
           "n_test_labelled": cfg.n_test_labelled}
    if cache_dir is not None:
        key_file = cache_dir / "cache_key.json"
        if (cache_dir / "trails.npz").exists() and key_file.exists():
            if json.loads(key_file.read_text()) == key:
                ds = load_dataset(cache_dir / "trails.npz")
                ds.source = f"simulator (cached {cache_dir / 'trails.npz'})"
                return ds
    ds = generate_trails(cfg.seed, cfg.n_trail, cfg.n_test, cfg.n_test_labelled)
    if cache_dir is not None:
        save_trails(cache_dir, ds)
        (cache_dir / "cache_key.json").write_text(json.dumps(key))
    return validate_dataset(ds.T, ds.T_labels, ds.G, ds.G_labels, ds.G_true,
                            f"simulator (seed {cfg.seed})")


def zigzag_grids(ds: Dataset, cfg: EvalConfig, path: str | Path | None = None) -> dict:
    """Zig-zag descriptor grids (n, 30, 380, 8) and true terrain (30, 380), from file or drawn."""
    from terrain_som.sim.scenarios import TrailsDataset, generate_zigzag
    if path is not None:
        with np.load(path) as z:
            zz = {k: z[k] for k in ("descriptors", "terrain")}
        d = zz["descriptors"]
        if d.ndim != 4 or d.shape[1:] != PAPER_GRID_SHAPE + (8,):
            raise ValueError(f"{path}: descriptors must be (n, 30, 380, 8), got {d.shape}")
        zz["descriptors"] = d[:cfg.n_grids]
        return zz
    trails = TrailsDataset(ds.T, ds.T_labels, ds.G, ds.G_labels, ds.G_true, cfg.seed, math.nan)
    return generate_zigzag(cfg.seed, trails, cfg.n_grids)


# ----------------------------------------------------------------------------- models


def _progress(cfg: EvalConfig, total: int, desc: str):
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, file=sys.stderr, disable=not cfg.progress,
                leave=False, dynamic_ncols=True)


def classification_prototypes(protos: np.ndarray, cluster_labels: np.ndarray) -> np.ndarray:
    """Prototypes whose cost part is replaced by their cluster's mean cost (classification)."""
    P = np.asarray(protos, dtype=np.float64).copy()
    for c in np.unique(cluster_labels):
        sel = cluster_labels == c
        P[sel, 5:] = P[sel, 5:].mean(axis=0)
    return P


def predict_nearest(protos: np.ndarray, F: np.ndarray, k: int) -> np.ndarray:
    """(m, 3) costs of the k nearest prototypes in d_sa (IDW, terrain_som.core.som.estimator.knn_predict)."""
    return knn_predict(protos, F, k=k, inputs=FEATURES)


def _unique_rows(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    uniq, inv = np.unique(X, axis=0, return_inverse=True)
    return uniq, inv.reshape(-1)


def _time_predict(protos: np.ndarray, F: np.ndarray, repeat: int = 3) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        predict_nearest(protos, F, 3)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _minisom_seconds(T: np.ndarray, n: int, epochs: int, target_epochs: int,
                     seed: int) -> float | None:
    try:
        from minisom import MiniSom
    except ImportError:  # pragma: no cover - optional peer
        return None
    ms = MiniSom(n, n, T.shape[1], sigma=10.0, learning_rate=0.99,
                 neighborhood_function="gaussian", random_seed=seed)
    ms.random_weights_init(T)
    t0 = time.perf_counter()
    ms.train(T, epochs * T.shape[0], random_order=True)
    return (time.perf_counter() - t0) * target_epochs / epochs


def _ratio_block(pred: np.ndarray, mu: np.ndarray, sd: np.ndarray) -> list[float]:
    return [float(v) for v in correctness_ratio(pred, mu, sd)]


def _summary(per_trial: list[list[float]]) -> dict:
    a = np.asarray(per_trial, dtype=np.float64).reshape(len(per_trial), -1)
    return {"mean": a.mean(axis=0).tolist(), "std": a.std(axis=0).tolist(),
            "trials": a.tolist()}


def run_evaluation(ds: Dataset, zz: dict, cfg: EvalConfig) -> tuple[dict, dict]:
    """Run the whole protocol; return (JSON-able results, arrays for the figures)."""
    t_start = time.perf_counter()
    n_lab = len(TERRAINS)
    T, G = ds.T, ds.G
    F_T, C_T = T[:, FEATURES], T[:, 5:]
    F_G = G[:, FEATURES]
    lab_T = ds.T_labels
    lab_mask = ds.G_labels >= 0
    true_mask = ds.G_true >= 0
    ref_mu, ref_sd, ref_counts = reference_model(C_T, lab_T, n_lab)
    if np.any(np.isnan(ref_mu[ds.G_labels[lab_mask]])):
        raise ValueError("a labelled test descriptor has a terrain absent from the trail")
    mu_ref_G = ref_mu[ds.G_labels[lab_mask]]
    sd_ref_G = ref_sd[ds.G_labels[lab_mask]]
    mu_true_G = reference_means()[ds.G_true[true_mask]]
    sd_true_G = reference_stds()[ds.G_true[true_mask]]
    timings: dict = {}
    preds: dict[str, np.ndarray] = {}

    # --- Gaussian processes
    n_terr = int(np.unique(lab_T[lab_T >= 0]).size)
    bar = _progress(cfg, n_terr + 1, "GP fitting")
    gptt = TerrainGPModel(cfg.gp_kernel, cfg.gp_tt_subset, cfg.seed, cfg.gp_max_iter,
                          cfg.gp_tt_select).fit(F_T, C_T, lab_T, progress=lambda: bar.update(1))
    gp = GPCostModel(cfg.gp_kernel, cfg.gp_subset, cfg.seed, cfg.gp_max_iter).fit(F_T, C_T)
    bar.update(1)
    bar.close()
    tt_mean, tt_std, tt_pick = gptt.predict(F_G)
    t0 = time.perf_counter()
    gp_mean, _ = gp.predict(F_G)
    gp_pred_s = time.perf_counter() - t0
    preds["GP_tt"], preds["GP"] = tt_mean, gp_mean
    timings["gp_learn_s"] = gp.fit_seconds_
    timings["gp_tt_learn_s"] = gptt.fit_seconds_
    timings["gp_predict_ms_per_cost"] = 1e3 * gp_pred_s / (len(F_G) * 3)
    gp_info = {"kernel": cfg.gp_kernel, "gp_train_size": gp.n_train_,
               "gp_tt_train_sizes": {TERRAINS[k]: m.n_train_ for k, m in gptt.models_.items()},
               "gp_kernels": gp.kernels(),
               "gp_tt_kernels": {TERRAINS[k]: m.kernels() for k, m in gptt.models_.items()},
               "convergence_warnings": gp.convergence_warnings_ + sum(
                   m.convergence_warnings_ for m in gptt.models_.values()),
               "gp_tt_choice_counts": {
                   c: {TERRAINS[k]: int((tt_pick[:, j] == k).sum()) for k in gptt.terrains}
                   for j, c in enumerate(COSTS)}}

    # --- clustering of the trail descriptors (Table 5, clustering-classification)
    t0 = time.perf_counter()
    cl_T = select_clusters(T, n_init=cfg.cluster_n_init, seed=cfg.seed)
    timings["cluster_trail_s"] = time.perf_counter() - t0
    lab_sel = lab_T >= 0
    table5 = terrain_ratio_table(cl_T.labels[lab_sel], lab_T[lab_sel], n_lab)
    cl_centres = cl_T.centers  # k-means centres = cluster means of all 8 dimensions
    preds["clustering_classification"] = predict_nearest(cl_centres, F_G, 1)

    # --- SOM trials
    SelfOrganizingMap(2, 2, 8).fit(T[:10], epochs=1).predict(F_G[:4])  # numba warm-up
    som_models: dict[int, list[np.ndarray]] = {n: [] for n in cfg.lattices}
    cls_models: list[np.ndarray] = []
    r_ref: dict[str, list] = {}
    r_gptt: dict[str, list] = {}
    r_all: dict[str, list] = {}
    r_true: dict[str, list] = {}
    learn_s: dict[int, list[float]] = {n: [] for n in cfg.lattices}
    cls_lattice = 10 if 10 in cfg.lattices else min(cfg.lattices)
    cls_key = f"SOM_classification_{cls_lattice}"
    table6 = None
    cl_P0 = None
    bar = _progress(cfg, cfg.trials * len(cfg.lattices), "SOM trials")
    for trial in range(cfg.trials):
        seed = trial + 1000 * cfg.seed
        for n in cfg.lattices:
            som = SelfOrganizingMap(n, n, 8, seed=seed)
            t0 = time.perf_counter()
            som.fit(T, epochs=cfg.epochs)
            learn_s[n].append(time.perf_counter() - t0)
            P = som.prototypes
            som_models[n].append(P)
            for k, key in ((1, f"SOM_{n}"), (3, f"SOM3_{n}")):
                pred = predict_nearest(P, F_G, k)
                if trial == 0:
                    preds[key] = pred
                _collect(key, pred, r_ref, r_gptt, r_all, r_true, lab_mask, true_mask,
                         mu_ref_G, sd_ref_G, tt_mean, tt_std, mu_true_G, sd_true_G)
            if n == cls_lattice:
                t0 = time.perf_counter()
                cl_P = select_clusters(P, n_init=cfg.cluster_n_init, seed=cfg.seed)
                timings.setdefault("cluster_prototypes_s", []).append(time.perf_counter() - t0)
                Pc = classification_prototypes(P, cl_P.labels)
                cls_models.append(Pc)
                pred = predict_nearest(Pc, F_G, 1)
                if trial == 0:
                    preds[cls_key] = pred
                    proto_lab = label_prototypes(P, T[lab_sel], lab_T[lab_sel])
                    table6 = terrain_ratio_table(cl_P.labels, proto_lab, n_lab)
                    cl_P0 = cl_P
                    som0 = som
                _collect(cls_key, pred, r_ref, r_gptt, r_all, r_true, lab_mask, true_mask,
                         mu_ref_G, sd_ref_G, tt_mean, tt_std, mu_true_G, sd_true_G)
            bar.update(1)
    bar.close()
    for key in ("GP_tt", "GP", "clustering_classification"):
        _collect(key, preds[key], r_ref, r_gptt, r_all, r_true, lab_mask, true_mask,
                 mu_ref_G, sd_ref_G, tt_mean, tt_std, mu_true_G, sd_true_G)
    for d in (r_gptt, r_all):
        d.pop("GP_tt", None)  # the reference itself
    timings["som_learn_s"] = {str(n): float(np.mean(v)) for n, v in learn_s.items()}
    timings["som_learn_s_std"] = {str(n): float(np.std(v)) for n, v in learn_s.items()}
    reps = max(1, 200_000 // len(F_G))
    F_big = np.tile(F_G, (reps, 1))
    timings["som_predict_us"] = {str(n): 1e6 * _time_predict(som_models[n][0], F_big)
                                 / len(F_big) for n in cfg.lattices}
    timings["som_predict_n"] = int(len(F_big))
    if "cluster_prototypes_s" in timings:
        timings["cluster_prototypes_s"] = float(np.mean(timings["cluster_prototypes_s"]))
    bar = _progress(cfg, len(cfg.lattices), "MiniSom")
    mini = {}
    for n in cfg.lattices:
        s = _minisom_seconds(T, n, cfg.minisom_epochs, cfg.epochs, cfg.seed)
        mini[str(n)] = s
        bar.update(1)
    bar.close()
    timings["minisom_learn_s"] = mini
    timings["minisom_epochs_run"] = cfg.minisom_epochs

    # --- paths on the zig-zag grids (Table 4)
    paths, path_art = _paths(zz, ref_mu, gptt, gp, cl_centres, som_models, cls_models,
                             cls_key, cfg)
    timings["paths_s"] = path_art.pop("seconds")

    results = {
        "config": {k: (list(v) if isinstance(v, tuple) else v)
                   for k, v in asdict(cfg).items()},
        "dataset": {"source": ds.source, "T_all": int(len(T)), "G": int(len(G)),
                    "G_labelled": int(lab_mask.sum()), "G_true_known": int(true_mask.sum()),
                    "trail_counts": {TERRAINS[k]: int(c) for k, c in enumerate(ref_counts)},
                    "n_grids": int(len(zz["descriptors"]))},
        "M_ref": {"mean": _nan_to_none(ref_mu), "std": _nan_to_none(ref_sd),
                  "units": list(COST_UNITS)},
        "gp": gp_info,
        "R_ref": {k: _summary(v) for k, v in r_ref.items()},
        "R_gptt": {k: _summary(v) for k, v in r_gptt.items()},
        "R_all": {k: _summary(v) for k, v in r_all.items()},
        "R_true": {k: _summary(v) for k, v in r_true.items()} if true_mask.any() else {},
        "table5": {"n_clusters": cl_T.n_clusters, "table": table5.tolist(),
                   "db_scores": {str(k): v for k, v in cl_T.db_scores.items()}},
        "table6": {"n_clusters": cl_P0.n_clusters, "lattice": cls_lattice,
                   "table": table6.tolist(),
                   "db_scores": {str(k): v for k, v in cl_P0.db_scores.items()}},
        "paths": paths,
        "timings": timings,
        "paper": PAPER,
    }
    results["checks"] = sanity_checks(results)
    results["runtime_s"] = time.perf_counter() - t_start
    artifacts = {"G": G, "G_labels": ds.G_labels, "preds": preds, "ref_mu": ref_mu,
                 "umatrix": som0.umatrix(), "proto_clusters": cl_P0.labels,
                 "cls_lattice": cls_lattice, **path_art}
    return results, artifacts


def _nan_to_none(a: np.ndarray) -> list:
    return [[None if math.isnan(v) else float(v) for v in row] for row in np.asarray(a)]


def _collect(key, pred, r_ref, r_gptt, r_all, r_true, lab_mask, true_mask,
             mu_ref_G, sd_ref_G, tt_mean, tt_std, mu_true_G, sd_true_G) -> None:
    r_ref.setdefault(key, []).append(_ratio_block(pred[lab_mask], mu_ref_G, sd_ref_G))
    r_gptt.setdefault(key, []).append(
        _ratio_block(pred[lab_mask], tt_mean[lab_mask], tt_std[lab_mask]))
    r_all.setdefault(key, []).append(_ratio_block(pred, tt_mean, tt_std))
    if true_mask.any():
        r_true.setdefault(key, []).append(_ratio_block(pred[true_mask], mu_true_G, sd_true_G))


def reference_path_evaluation(predicted_c1: np.ndarray, reference_c1: np.ndarray) -> dict:
    """Table 4 numbers of one grid: plan on predicted c1, price with reference c1 [W * cells]."""
    ev = evaluate_on_reference(predicted_c1, reference_c1, PAPER_START, PAPER_GOAL)
    return {"C_pred": ev.predicted_cost, "C": ev.cost, "C_ref": ev.reference_cost,
            "delta": ev.delta_percent, "cells": ev.path.cells,
            "ref_cells": ev.reference_path.cells}


def _paths(zz: dict, ref_mu: np.ndarray, gptt: TerrainGPModel, gp: GPCostModel,
           cl_centres: np.ndarray, som_models: dict, cls_models: list, cls_key: str,
           cfg: EvalConfig) -> tuple[dict, dict]:
    t0 = time.perf_counter()
    desc = np.asarray(zz["descriptors"], dtype=np.float64)
    terrain = np.asarray(zz["terrain"], dtype=np.int64)
    if np.any(np.isnan(ref_mu[terrain, 0])):
        raise ValueError("the zig-zag grid has a terrain that the labelled trail lacks")
    ref_c1 = ref_mu[terrain, 0]
    n_grids = desc.shape[0]
    flat = desc[..., FEATURES].reshape(-1, 5)
    uniq, inv = _unique_rows(flat)  # grid descriptors repeat: predict each once
    per_cell: dict[str, np.ndarray] = {"M_ref": np.broadcast_to(ref_c1, desc.shape[:3])}
    per_cell["GP_tt"] = gptt.predict(uniq)[0][inv, 0].reshape(desc.shape[:3])
    per_cell["GP"] = gp.predict(uniq)[0][inv, 0].reshape(desc.shape[:3])
    per_cell["clustering_classification"] = predict_nearest(
        cl_centres, uniq, 1)[inv, 0].reshape(desc.shape[:3])

    def trial_grids(models: list[np.ndarray], k: int) -> np.ndarray:
        # grid g uses the model of trial g mod trials
        out = np.empty(desc.shape[:3])
        cache: dict[int, np.ndarray] = {}
        for g in range(n_grids):
            t = g % len(models)
            if t not in cache:
                cache[t] = predict_nearest(models[t], uniq, k)[:, 0]
            out[g] = cache[t][inv].reshape(desc.shape[:3])[g]
        return out

    for n, models in som_models.items():
        per_cell[f"SOM_{n}"] = trial_grids(models, 1)
        per_cell[f"SOM3_{n}"] = trial_grids(models, 3)
    per_cell[cls_key] = trial_grids(cls_models, 1)
    out: dict[str, dict] = {}
    first: dict[str, dict] = {}
    bar = _progress(cfg, n_grids, "path grids")
    for g in range(n_grids):
        for key, grids in per_cell.items():
            ev = reference_path_evaluation(grids[g], ref_c1)
            rec = out.setdefault(key, {"C": [], "C_pred": [], "delta": []})
            rec["C"].append(ev["C"])
            rec["C_pred"].append(ev["C_pred"])
            rec["delta"].append(ev["delta"])
            if g == 0:
                first[key] = ev
        bar.update(1)
    bar.close()
    for rec in out.values():
        rec["C_mean"], rec["C_std"] = mean_std(rec["C"])
        rec["delta_mean"], rec["delta_std"] = mean_std(rec["delta"])
    paths = {"models": out, "reference_optimum": float(first["M_ref"]["C_ref"]),
             "start_row_col": list(PAPER_START), "goal_row_col": list(PAPER_GOAL),
             "unit": "W * cells (c1 [W], unit cell size)",
             "predictions_per_grid": int(np.prod(desc.shape[1:3])),
             "unique_descriptors": int(len(uniq))}
    art = {"terrain": terrain, "first_paths": first, "seconds": time.perf_counter() - t0}
    return paths, art


# ----------------------------------------------------------------------------- checks


def sanity_checks(res: dict) -> dict[str, bool]:
    """Evaluate the CI checks: SOM3 beats SOM on R(c1), SOM3 10x10 Delta < 3 %, consistency."""
    checks: dict[str, bool] = {}
    for n in res["config"]["lattices"]:
        a, b = res["R_ref"].get(f"SOM3_{n}"), res["R_ref"].get(f"SOM_{n}")
        if a and b:
            checks[f"SOM3_{n} beats SOM_{n} on R(c1) vs M_ref"] = a["mean"][0] > b["mean"][0]
    som3 = res["paths"]["models"].get("SOM3_10")
    if som3 is not None:
        checks[f"SOM3_10 path Delta < {MAX_SOM3_DELTA_PERCENT:g} %"] = (
            som3["delta_mean"] < MAX_SOM3_DELTA_PERCENT)
    checks["Table 5 and 6 sum to 100 %"] = (table_is_consistent(res["table5"]["table"])
                                            and table_is_consistent(res["table6"]["table"]))
    checks["Table 5/6 row count = chosen cluster count"] = (
        len(res["table5"]["table"]) == res["table5"]["n_clusters"]
        and len(res["table6"]["table"]) == res["table6"]["n_clusters"])
    ratios = [v for block in ("R_ref", "R_gptt", "R_all", "R_true")
              for s in res[block].values() for row in s["trials"] for v in row]
    checks["every R in [0, 100] %"] = bool(ratios) and all(0.0 <= v <= 100.0 for v in ratios)
    deltas = [d for rec in res["paths"]["models"].values() for d in rec["delta"]]
    checks["every path Delta >= 0 (reference optimum is optimal)"] = all(
        d >= -1e-9 for d in deltas)
    checks["M_ref as predictor gives Delta = 0"] = all(
        abs(d) <= 1e-9 for d in res["paths"]["models"]["M_ref"]["delta"])
    n_trials = res["config"]["trials"]
    checks["every SOM model has one R per trial"] = all(
        len(s["trials"]) == n_trials for k, s in res["R_ref"].items() if k.startswith("SOM"))
    return checks


# ----------------------------------------------------------------------------- report


def _fmt(v: float | None, nd: int = 1) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if abs(v) < 0.5 * 10.0 ** -nd:
        v = 0.0  # no "-0.00" for round-off below the printed precision
    return f"{v:.{nd}f}"


def _pm(m: float, s: float, nd: int = 1) -> str:
    return f"{_fmt(m, nd)} ± {_fmt(s, nd)}"


def _ratio_table(block: dict, paper: dict, title: str) -> list[str]:
    lines = [title, "", "| model | " + " | ".join(f"{c} ours | {c} paper" for c in COSTS) + " |",
             "|---|" + "---|---|" * 3]
    for key, s in block.items():
        p = paper.get(key)
        cells = []
        for j in range(3):
            cells.append(_pm(s["mean"][j], s["std"][j]))
            cells.append(_fmt(p[j]) if p else "-")
        lines.append(f"| {MODEL_NAMES.get(key, key)} (`{key}`) | " + " | ".join(cells) + " |")
    return lines + [""]


def _t_table(table: list[list[float]], paper: list[list[float]], title: str) -> list[str]:
    head = "| cluster | " + " | ".join(f"`{t}`" for t in TERRAINS) + " | sum |"
    lines = [title, "", head, "|---|" + "---|" * (len(TERRAINS) + 1)]
    for i, row in enumerate(table):
        lines.append(f"| {i + 1} | " + " | ".join(_fmt(v) for v in row)
                     + f" | {_fmt(sum(row))} |")
    lines += [f"| total | {' | '.join(_fmt(sum(col)) for col in zip(*table))} | "
              f"{_fmt(sum(map(sum, table)))} |", "",
              f"Paper ({len(paper)} clusters):", "", head,
              "|---|" + "---|" * (len(TERRAINS) + 1)]
    for i, row in enumerate(paper):
        lines.append(f"| {i + 1} | " + " | ".join(_fmt(v) for v in row)
                     + f" | {_fmt(sum(row))} |")
    return lines + [""]


def render_markdown(res: dict) -> str:
    """Render the Markdown report of a results dict (all numbers come from ``res``)."""
    cfg, ds, tm, paper = res["config"], res["dataset"], res["timings"], res["paper"]
    mode = "quick (CI sanity run)" if cfg["quick"] else "full protocol"
    L = ["# terrain_som evaluation (Faigl and Prágr, Tables 2-6)", "",
         f"Mode: **{mode}**; runtime {res['runtime_s']:.1f} s on this machine.", "",
         f"Data: {ds['source']}; T_all = {ds['T_all']} descriptors (paper 2177), "
         f"G = {ds['G']} (paper 4355), {ds['G_labelled']} labelled (paper 1153), "
         f"{ds['n_grids']} zig-zag grids. SOM: lattices "
         f"{', '.join(f'{n}x{n}' for n in cfg['lattices'])}, {cfg['epochs']} epochs, "
         f"{cfg['trials']} trials (paper 20). GP ({cfg['gp_kernel']} ARD + white noise, "
         f"scikit-learn; paper GPy): M_GP on {res['gp']['gp_train_size']} descriptors of "
         f"T_all, M_GP^tt per terrain on "
         f"{', '.join(str(v) for v in res['gp']['gp_tt_train_sizes'].values())}; at most "
         f"{cfg['gp_max_iter']} L-BFGS-B iterations per GP "
         f"({res['gp']['convergence_warnings']} fits stopped early or at a bound); M_GP^tt "
         f"picks the terrain GP of lowest {cfg['gp_tt_select']} variance.", "",
         "Costs are in SI units: c1 [W], c2 [m/s], c3 [rad^2] (the paper prints c2 and c3 "
         "times 100). Correctness ratios R [%] (eq. 2) do not depend on that scale. "
         "Ours: mean ± standard deviation over the trials (GP and clustering models are "
         "deterministic, so their standard deviation is 0).", ""]
    L += _ratio_table(res["R_ref"], paper["table2_R_ref"],
                      "## Table 2 (top): R against M_ref, labelled test descriptors")
    L += _ratio_table(res["R_gptt"], paper["table2_R_gptt"],
                      "## Table 2 (bottom): R against M_GP^tt, labelled test descriptors")
    L += _ratio_table(res["R_all"], paper["table3_R_all"],
                      "## Table 3: R_all against M_GP^tt, all test descriptors")
    if res["R_true"]:
        L += _ratio_table(res["R_true"], {},
                          "## R against the true cost model (Table 1, simulator truth), "
                          "every test descriptor")
    p = res["paths"]
    L += ["## Table 4: path costs with c1 on the 380 x 30 zig-zag grids", "",
          f"Start (x, y) = (0, 10), goal (379, 15), 8-neighbourhood, eq. (4); costs in "
          f"{p['unit']}. C = cost of the model's optimal path priced with M_ref; "
          f"Delta = 100 (C - C_ref) / C_ref. Reference optimum C_ref of grid 1: "
          f"{_fmt(p['reference_optimum'])}.", "",
          "| model | C ours | sigma_C ours | Delta ours [%] | sigma_Delta ours [%] | "
          "C paper | sigma_C paper | Delta paper [%] | sigma_Delta paper [%] |",
          "|---|---|---|---|---|---|---|---|---|"]
    for key, rec in p["models"].items():
        pp = paper["table4_paths"].get(key)
        ours = [_fmt(rec["C_mean"]), _fmt(rec["C_std"]), _fmt(rec["delta_mean"], 2),
                _fmt(rec["delta_std"], 2)]
        theirs = [_fmt(v) for v in pp] if pp else ["-"] * 4
        L.append(f"| {MODEL_NAMES.get(key, key)} (`{key}`) | " + " | ".join(ours + theirs)
                 + " |")
    L.append("")
    t5, t6 = res["table5"], res["table6"]
    L += _t_table(t5["table"], paper["table5_trail"],
                  f"## Table 5: T_i,l [%] of the clustered trail descriptors "
                  f"({t5['n_clusters']} clusters chosen by Davies-Bouldin; paper "
                  f"{paper['table5_clusters']})")
    L += _t_table(t6["table"], paper["table6_prototypes"],
                  f"## Table 6: T_i,l [%] of the clustered {t6['lattice']}x{t6['lattice']} "
                  f"prototypes, trial 1 ({t6['n_clusters']} clusters; paper "
                  f"{paper['table6_clusters']})")
    pt = paper["timings"]
    L += ["## Timings (this run; paper: C++ SOM and GPy on an i7-8550U)", "",
          "| quantity | lattice | ours | MiniSom | paper |", "|---|---|---|---|---|"]
    for n in cfg["lattices"]:
        m = tm["minisom_learn_s"].get(str(n))
        mtxt = "-" if m is None else (f"{m:.2f} (scaled from {tm['minisom_epochs_run']} "
                                      f"epochs)")
        L.append(f"| SOM learning [s] | {n}x{n} | {tm['som_learn_s'][str(n)]:.3f} | {mtxt} | "
                 f"{_fmt(pt['som_learn_s'].get(str(n)))} |")
    for n in cfg["lattices"]:
        L.append(f"| SOM prediction k=3 [us/descriptor] | {n}x{n} | "
                 f"{tm['som_predict_us'][str(n)]:.3f} | - | "
                 f"{_fmt(pt['som_predict_us'].get(str(n)))} |")
    L += [f"| M_GP learning [s] ({res['gp']['gp_train_size']} descriptors, 3 GPs) | - | "
          f"{tm['gp_learn_s']:.2f} | - | {pt['gp_learn_s']} (all 2177) |",
          f"| M_GP^tt learning [s] (3 x {len(res['gp']['gp_tt_train_sizes'])} GPs) | - | "
          f"{tm['gp_tt_learn_s']:.2f} | - | - |",
          f"| M_GP prediction [ms/descriptor/cost] | - | {tm['gp_predict_ms_per_cost']:.4f} | "
          f"- | {pt['gp_predict_ms']} |", "",
          "MiniSom runs its own online rule (asymptotic decay of sigma and learning rate from "
          "sigma = 10, lr = 0.99, Gaussian neighbourhood) on the same descriptors; its time "
          "for one or a few epochs is scaled linearly to the paper's epoch count. SOM "
          "prediction timing uses numba's thread pool on "
          f"{tm['som_predict_n']} descriptors.", "",
          "## Figures", "",
          "- Fig. 2 style: ![predicted c2](fig2_predicted_c2.png)",
          "- Fig. 4 style: ![paths](fig4_paths.png)",
          "- Fig. 5 style: ![U-matrix](fig5_umatrix.png)", "",
          "## Sanity checks", ""]
    for name, ok in res["checks"].items():
        L.append(f"- {'PASS' if ok else 'FAIL'}: {name}")
    L += ["", "## Where results may differ from the paper", "",
          "- Data are simulated (descriptor model and Table 1 cost draws), not the robot's "
          "recordings; T_all and G are independent draws of the same terrains.",
          "- GPs are scikit-learn's (z-scored inputs, ARD kernel, one optimizer start, "
          "training subsets as listed) instead of GPy on all descriptors; predictive "
          "standard deviations include the fitted noise (GPy's default).",
          "- Table 6 and the classification models use one k-means/Davies-Bouldin run per "
          "trial; the paper reports one selected SOM.", ""]
    return "\n".join(L)


def write_report(res: dict, art: dict, out: Path, figures: bool = True) -> list[Path]:
    """Write report.md, report.json and (optionally) the three PNGs into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    written = []
    if figures:
        from terrain_som.eval import figures as fig
        written += [fig.fig2_predicted_c2(art, out / "fig2_predicted_c2.png"),
                    fig.fig4_paths(art, res["paths"], out / "fig4_paths.png"),
                    fig.fig5_umatrix(art, out / "fig5_umatrix.png")]
    (out / "report.json").write_text(json.dumps(res, indent=1, allow_nan=True))
    (out / "report.md").write_text(render_markdown(res))
    return [out / "report.md", out / "report.json", *written]


# ----------------------------------------------------------------------------- CLI


def _positive(v: str) -> int:
    i = int(v)
    if i < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return i


def build_parser() -> argparse.ArgumentParser:
    """Argument parser of ``terrain_som evaluate``."""
    ap = argparse.ArgumentParser(
        prog="terrain_som evaluate",
        description="Reproduce the evaluation of Faigl and Pragr (Tables 2-6, Figs. 2, 4, 5) "
                    "on the simulator's data sets or on a data set in the documented layout.")
    ap.add_argument("--out", required=True, type=Path, help="output directory")
    ap.add_argument("--quick", action="store_true",
                    help="CI mode: 3 trials, 5 grids, GP subsets 300/100 (< 2 min)")
    ap.add_argument("--trails", type=Path, default=None,
                    help="external data set: trails.npz, or a directory with T_all.csv + G.csv")
    ap.add_argument("--zigzag", type=Path, default=None,
                    help="zigzag.npz of 'terrain_som simulate zigzag' (default: drawn from "
                         "the trail)")
    ap.add_argument("--trials", type=_positive, help="SOM trials (full 20, quick 3)")
    ap.add_argument("--grids", type=_positive, help="zig-zag grids (full 20, quick 5)")
    ap.add_argument("--lattices", type=_positive, nargs="+", help="SOM sizes (10 20 30)")
    ap.add_argument("--epochs", type=_positive, help="SOM epochs (300)")
    ap.add_argument("--gp-subset", type=_positive, help="M_GP training size (1000 / 300)")
    ap.add_argument("--gp-tt-subset", type=_positive,
                    help="per-terrain M_GP^tt training size (all / 100)")
    ap.add_argument("--kernel", choices=("rbf", "matern"), help="GP kernel (rbf)")
    ap.add_argument("--gp-max-iter", type=_positive, help="L-BFGS-B iterations per GP (200 / 30)")
    ap.add_argument("--gp-tt-select", choices=SELECT_RULES,
                    help="M_GP^tt rule: lowest relative (default), latent or predictive variance")
    ap.add_argument("--cluster-n-init", type=_positive, help="k-means restarts (10 / 3)")
    ap.add_argument("--minisom-epochs", type=_positive, help="MiniSom epochs run (5 / 1)")
    ap.add_argument("--seed", type=int, default=0, help="simulator and model seed")
    ap.add_argument("--n-trail", type=_positive, help="simulated T_all size (2177)")
    ap.add_argument("--n-test", type=_positive, help="simulated G size (4355)")
    ap.add_argument("--n-test-labelled", type=_positive, help="labelled part of G (1153)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    ap.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    return ap


def config_from_args(args: argparse.Namespace) -> EvalConfig:
    """EvalConfig of the parsed CLI arguments (quick or full defaults, then overrides)."""
    cfg = quick_config() if args.quick else EvalConfig()
    for attr, val in (("trials", args.trials), ("n_grids", args.grids),
                      ("lattices", tuple(args.lattices) if args.lattices else None),
                      ("epochs", args.epochs), ("gp_subset", args.gp_subset),
                      ("gp_tt_subset", args.gp_tt_subset), ("gp_kernel", args.kernel),
                      ("gp_max_iter", args.gp_max_iter), ("gp_tt_select", args.gp_tt_select),
                      ("cluster_n_init", args.cluster_n_init),
                      ("minisom_epochs", args.minisom_epochs), ("n_trail", args.n_trail),
                      ("n_test", args.n_test), ("n_test_labelled", args.n_test_labelled)):
        if val is not None:
            setattr(cfg, attr, val)
    cfg.seed = args.seed
    cfg.progress = not args.no_progress
    cfg.figures = not args.no_figures
    return cfg


def main(argv: list[str] | None = None) -> int:
    """Run ``terrain_som evaluate``; 0 if all sanity checks pass, 1 otherwise, 2 on bad input."""
    args = build_parser().parse_args(argv)
    cfg = config_from_args(args)
    t0 = time.perf_counter()
    try:
        if args.trails is not None:
            ds = load_dataset(args.trails)
        else:
            ds = simulated_dataset(cfg, args.out / "data")
        zz = zigzag_grids(ds, cfg, args.zigzag)
        res, art = run_evaluation(ds, zz, cfg)
    except ValueError as exc:
        print(f"terrain_som evaluate: {exc}", file=sys.stderr)
        return 2
    res["runtime_s"] = time.perf_counter() - t0  # including data generation / loading
    paths = write_report(res, art, args.out, cfg.figures)
    print(render_markdown(res))
    print(f"wrote {', '.join(str(p) for p in paths)}", file=sys.stderr)
    failed = [k for k, ok in res["checks"].items() if not ok]
    if failed:
        print("sanity checks failed: " + "; ".join(failed), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
