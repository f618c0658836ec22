"""The descriptor profiles side by side: what the SOM predicts per terrain with each.

Per profile (``paper``, ``extended``) and trial, a 10 x 10 SOM fitted on T_all predicts
G with k = 3: per-terrain mean predicted c1 [W] against Table 1, Spearman's rank
correlation, terrain types, path Delta [%].  Both profiles describe the same simulated
cells.  See docs/design/evaluation.md.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from terrain_som.core.descriptor import get_profile
from terrain_som.core.table1 import TABLE1, TERRAINS

#: Lattice side of the comparison (the paper's 10 x 10, M_SOM3).
LATTICE = 10


@dataclass
class ProfileScore:
    """One profile's numbers (mean over trials; the per-trial lists in ``*_trials``).

    per_terrain: terrain -> [mean predicted c1 [W], sd within the terrain [W]].
    """

    profile: str
    dim: int
    per_terrain: dict = field(default_factory=dict)
    rank_correlation: float = math.nan
    rank_correlation_trials: list = field(default_factory=list)
    max_abs_error: float = math.nan
    n_types: float = math.nan
    n_types_trials: list = field(default_factory=list)
    delta_percent: float = math.nan
    delta_trials: list = field(default_factory=list)


def profile_score(
    ds, zz: dict | None, profile: str, trials: int, epochs: int, seed: int, n_init: int
):
    """Score ``profile`` on the data set ``ds`` (descriptors of that profile); see module doc."""
    from scipy.stats import spearmanr

    from terrain_som.core.planner import evaluate_on_reference
    from terrain_som.core.som.scaled import som_class_for
    from terrain_som.core.terrain_clustering import clustering_space, identify_types
    from terrain_som.eval.metrics import reference_model

    prof = get_profile(profile)
    cls = som_class_for(prof)
    T, G = ds.T, ds.G
    F_G = G[:, prof.feature_slice]
    truth = ds.G_true
    table1 = np.array([TABLE1[t].c1 for t in TERRAINS])
    ref_mu, _, _ = reference_model(T[:, prof.cost_slice], ds.T_labels, len(TERRAINS))
    out = ProfileScore(prof.name, prof.dim)
    means = np.full((trials, len(TERRAINS)), np.nan)
    sds = np.full((trials, len(TERRAINS)), np.nan)
    models = []
    for trial in range(trials):
        som = cls(LATTICE, LATTICE, dim=prof.dim, seed=trial + 1000 * seed)
        som.fit(T, epochs=epochs)
        models.append(som)
        c1 = np.asarray(som.predict(F_G, k=3, inputs=prof.feature_slice))[:, 0]
        for i in range(len(TERRAINS)):
            m = truth == i
            if m.any():
                means[trial, i], sds[trial, i] = c1[m].mean(), c1[m].std()
        ok = np.isfinite(means[trial])
        out.rank_correlation_trials.append(
            float(spearmanr(means[trial, ok], table1[ok]).statistic)
        )
        types = identify_types(clustering_space(som), seed=seed, n_init=n_init)
        out.n_types_trials.append(int(len(np.unique(types.labels))))
    for i, t in enumerate(TERRAINS):
        if np.isfinite(means[:, i]).any():
            out.per_terrain[t] = [float(np.nanmean(means[:, i])), float(np.nanmean(sds[:, i]))]
    errs = [abs(v[0] - TABLE1[t].c1) for t, v in out.per_terrain.items()]
    out.max_abs_error = float(max(errs)) if errs else math.nan
    out.rank_correlation = float(np.mean(out.rank_correlation_trials))
    out.n_types = float(np.mean(out.n_types_trials))
    if zz is not None:
        desc = np.asarray(zz['descriptors'], dtype=np.float64)
        terrain = np.asarray(zz['terrain'], dtype=np.int64)
        ref_c1 = ref_mu[terrain, 0]
        for g in range(desc.shape[0]):
            som = models[g % len(models)]
            F = desc[g][..., prof.feature_slice].reshape(-1, prof.n_features)
            uniq, inv = np.unique(F, axis=0, return_inverse=True)
            pred = np.asarray(som.predict(uniq, k=3, inputs=prof.feature_slice))[:, 0]
            grid = pred[inv.reshape(-1)].reshape(terrain.shape)
            out.delta_trials.append(float(evaluate_on_reference(grid, ref_c1).delta_percent))
        out.delta_percent = float(np.mean(out.delta_trials))
    return out


def compare_profiles(ds, zz: dict, cfg, simulated: bool = True) -> dict:
    """Scores of the paper profile on ``ds``/``zz`` and, for simulated data, of ``extended``.

    ``cfg`` is the protocol's :class:`terrain_som.eval.protocol.EvalConfig` (trials,
    epochs, seed, data-set sizes, k-means restarts).  Returns {profile: ProfileScore}.
    """
    from terrain_som.eval.datasets import validate_dataset
    from terrain_som.sim.scenarios import TrailsDataset, generate_trails, generate_zigzag

    common = dict(trials=cfg.trials, epochs=cfg.epochs, seed=cfg.seed, n_init=cfg.cluster_n_init)
    scores = {'paper': profile_score(ds, zz, 'paper', **common)}
    if simulated:
        ext = generate_trails(
            cfg.seed, cfg.n_trail, cfg.n_test, cfg.n_test_labelled, profile='extended'
        )
        ds_ext = validate_dataset(
            ext.T,
            ext.T_labels,
            ext.G,
            ext.G_labels,
            ext.G_true,
            'simulator (extended)',
            'extended',
        )
        trails = TrailsDataset(
            ds_ext.T, ds_ext.T_labels, ds_ext.G, ds_ext.G_labels, ds_ext.G_true, cfg.seed, 0.1
        )
        zz_ext = generate_zigzag(cfg.seed, trails, cfg.n_grids)
        scores['extended'] = profile_score(ds_ext, zz_ext, 'extended', **common)
    return scores


def scores_to_json(scores: dict) -> dict:
    """JSON-able form of :func:`compare_profiles`'s result."""
    return {k: asdict(v) for k, v in scores.items()}


def profiles_markdown(scores: dict) -> str:
    """Render the side-by-side section of report.md."""
    names = list(scores)
    head = ' | '.join(f'{n} ({scores[n].dim}-D): mean (sd) [W]' for n in names)
    lines = [
        '## Descriptor profiles side by side (M_SOM3, 10 x 10)',
        '',
        'Mean predicted c1 of the test descriptors of each terrain (sd within the '
        'terrain), mean over the trials; `paper` is d_sa unnormalised, `extended` adds '
        'L*, roughness and inclination and scales every dimension '
        '(terrain_som.core.som.scaled).',
        '',
        f'| terrain | Table 1 c1 [W] | {head} |',
        '|---|---:|' + '---:|' * len(names),
    ]
    for t in sorted(TERRAINS, key=lambda t: -TABLE1[t].c1):
        cells = []
        for n in names:
            v = scores[n].per_terrain.get(t)
            cells.append('-' if v is None else f'{v[0]:.2f} ({v[1]:.2f})')
        lines.append(f'| {TABLE1[t].name} | {TABLE1[t].c1:.1f} | ' + ' | '.join(cells) + ' |')

    def row(label, fmt, attr):
        return f'| {label} | | ' + ' | '.join(fmt(getattr(scores[n], attr)) for n in names) + ' |'

    lines += [
        row('largest abs. error vs Table 1 [W]', lambda v: f'{v:.2f}', 'max_abs_error'),
        row('rank correlation (Spearman, 7 terrains)', lambda v: f'{v:.2f}', 'rank_correlation'),
        row(
            'terrain types (prototypes in descriptor units, k-means + DB)',
            lambda v: f'{v:.1f}',
            'n_types',
        ),
        row('zig-zag path Delta [%]', lambda v: f'{v:.2f}', 'delta_percent'),
        '',
    ]
    return '\n'.join(lines)
