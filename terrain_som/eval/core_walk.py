"""A simulated mission through the ROS-free cores: survey, learn, predict, plan, score.

What each descriptor profile can learn on a simulated world without DDS or nodes:
camera-like points per cell into a feature grid, the scenario's gait cycles into an
online learner, predicted cost grids (online and batch model), eq. (4) paths on the
predicted and the true c1.  Costs in SI units, positions in m (odom).
See docs/design/evaluation.md.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from terrain_som.core.descriptor import get_profile
from terrain_som.core.grid import GridGeometry
from terrain_som.core.table1 import TABLE1, TERRAINS
from terrain_som.eval.paths import PathComparison

#: Body poses given to the learner per gait cycle (every 0.5 s of the 10 s cycle).
POSES_PER_CYCLE = 21


@dataclass
class WalkScore(PathComparison):
    """What one profile learned on one scenario (costs in W, path costs in W m).

    per_terrain: terrain -> (mean predicted c1, sd over its cells, cells);
    rank_correlation: Spearman's rho of the terrains' mean predicted c1 with Table 1
    (NaN with fewer than 3 terrains); path_share: terrain -> share of the planned path's
    cells on it; batch_*: the same path scored for the batch model.
    """

    profile: str
    samples: int = 0
    refit_point: int = 0
    per_terrain: dict = field(default_factory=dict)
    rank_correlation: float = math.nan
    path_cost_true: float = math.nan
    optimum_cost_true: float = math.nan
    path_share: dict = field(default_factory=dict)
    batch_path_cost_true: float = math.nan
    n_types: int = 0


def survey_grid(world, seed: int, resolution: float = 0.1, range_m=(0.5, 1.5)):
    """FeatureGrid over ``world`` with camera-like points in every cell (module doc)."""
    from terrain_som.core.features import FeatureGrid
    from terrain_som.sim.camera import CameraModel, point_sd
    from terrain_som.sim.world import lab_to_rgb

    x0, y0, x1, y1 = world.extent
    nx, ny = int(round((x1 - x0) / resolution)), int(round((y1 - y0) / resolution))
    geometry = GridGeometry(resolution, (x0, y0), (ny, nx))
    grid = FeatureGrid.from_geometry(geometry)
    rng = np.random.default_rng([seed, 40])
    cam = CameraModel()
    cam_height = 0.25
    iy, ix = np.mgrid[0:ny, 0:nx]
    iy, ix = iy.ravel(), ix.ravel()
    r = rng.uniform(*range_m, iy.size)
    sin_b = np.minimum(1.0, cam_height / r)
    n = np.clip(np.rint(resolution**2 * sin_b / (r / cam.fx) ** 2), 8, 800).astype(int)
    cell = np.repeat(np.arange(iy.size), n)
    x = x0 + (ix[cell] + rng.uniform(0, 1, cell.size)) * resolution
    y = y0 + (iy[cell] + rng.uniform(0, 1, cell.size)) * resolution
    z = world.height_at(x, y)
    az = rng.uniform(0, 2 * np.pi, iy.size)[cell]
    cos_b = np.sqrt(1 - sin_b[cell] ** 2)
    ray = np.stack([cos_b * np.cos(az), cos_b * np.sin(az), -sin_b[cell]], 1)
    sd = cam.depth_noise_a + cam.depth_noise_b * r[cell] ** 2
    xyz = np.stack([x, y, z], 1) + (sd * rng.standard_normal(cell.size))[:, None] * ray
    lab = world.lab_at(x, y)
    lab[:, 0] *= 1.0 + cam.light_sd * rng.standard_normal(iy.size)[cell]
    lab += rng.standard_normal(lab.shape) * point_sd(world, xyz)
    grid.integrate_cloud(xyz, lab_to_rgb(lab))
    return grid


def truth_labels(world, geometry: GridGeometry) -> np.ndarray:
    """(ny, nx) true terrain index of every cell centre."""
    ny, nx = geometry.shape
    xs, ys = geometry.axis_centres()
    X, Y = np.meshgrid(xs, ys)
    return np.asarray(world.terrain_at(X, Y)).reshape(ny, nx)


def learn_walk(sim, grid, profile: str, state_dir: Path, seed: int = 0, **learner_kw):
    """OnlineLearner of ``profile`` fed the grid's features and ``sim``'s gait cycles."""
    from terrain_som.core.learning.learner import OnlineLearner
    from terrain_som.sim.robot import GAIT_CYCLE_S

    learner = OnlineLearner(
        state_dir,
        geometry=grid.geometry,
        seed=seed,
        background=False,
        profile=profile,
        **learner_kw,
    )
    learner.observe_features(grid.descriptors())
    for c in sim.cycles:
        t0 = c.index * GAIT_CYCLE_S
        s = np.linspace(c.s_start, c.s_end, POSES_PER_CYCLE)
        t = np.linspace(t0, t0 + GAIT_CYCLE_S, POSES_PER_CYCLE)
        x, y, _ = sim.route.pose(s)
        for ti, xi, yi in zip(t, x, y):
            learner.observe_pose(float(ti), float(xi), float(yi))
        learner.add_gait_cycle(t0, t0 + GAIT_CYCLE_S, *c.targets)
    learner.wait_for_refit()
    return learner


def predicted_c1(model, grid, profile: str, k: int = 3) -> np.ndarray:
    """(ny, nx) predicted c1 [W] of every cell with features (NaN elsewhere)."""
    from terrain_som.core.costmap import model_inputs, predict_cost_grid

    image, table = model_inputs(grid.feature_image(profile), model)
    return predict_cost_grid(image, table, k=k).costs[..., 0]


def score_walk(
    sim,
    profile: str = 'paper',
    seed: int = 0,
    state_dir: Path | None = None,
    start: tuple[float, float] | None = None,
    goal: tuple[float, float] | None = None,
    **learner_kw,
) -> WalkScore:
    """Survey, learn, predict and plan on ``sim`` with ``profile``; see the module doc.

    ``start``/``goal`` [m] default to the scenario's demo pair; ``learner_kw`` go to the
    learner (e.g. ``epochs``, ``retrain_every``).
    """
    from scipy.stats import spearmanr

    from terrain_som.core.learning.schedule import default_som_class
    from terrain_som.core.planner import path_cost, plan

    prof = get_profile(profile)
    demo = sim.ground_truth()['demo']
    start = tuple(demo['start']) if start is None else start
    goal = tuple(demo['goal']) if goal is None else goal
    grid = survey_grid(sim.world, seed)
    geo = grid.geometry
    labels = truth_labels(sim.world, geo)
    true_c1 = np.array([TABLE1[t].c1 for t in TERRAINS])[labels]
    with tempfile.TemporaryDirectory() as tmp:
        learner = learn_walk(sim, grid, prof.name, Path(state_dir or tmp), seed, **learner_kw)
        try:
            _, X = learner.trail()
            model, types = learner.model, learner.terrain_types
            out = WalkScore(prof.name, learner.n_samples, learner.base)
        finally:
            learner.close()
    epochs = learner.settings.epochs
    batch = default_som_class(prof)(seed=seed, dim=prof.dim).fit(X, epochs=epochs)
    c1 = predicted_c1(model, grid, prof.name)
    seen = []
    for i, t in enumerate(TERRAINS):
        m = (labels == i) & np.isfinite(c1)
        if m.any():
            out.per_terrain[t] = (float(c1[m].mean()), float(c1[m].std()), int(m.sum()))
            seen.append(t)
    if len(seen) >= 3:
        rho = spearmanr([out.per_terrain[t][0] for t in seen], [TABLE1[t].c1 for t in seen])
        out.rank_correlation = float(rho.statistic)
    s_cell, g_cell = geo.cell(*start), geo.cell(*goal)
    res = geo.resolution
    optimum = plan(true_c1, s_cell, g_cell, resolution=res)
    out.optimum_cost_true = optimum.cost
    for which, costs in (('online', c1), ('batch', predicted_c1(batch, grid, prof.name))):
        p = plan(costs, s_cell, g_cell, resolution=res, unknown=float(np.nanmax(costs)))
        if not p.ok:
            continue
        cost = path_cost(true_c1, p.cells, res)
        if which == 'online':
            out.path_cost_true = cost
            on = labels[p.cells[:, 0], p.cells[:, 1]]
            out.path_share = {TERRAINS[int(i)]: float(np.mean(on == i)) for i in np.unique(on)}
        else:
            out.batch_path_cost_true = cost
    out.n_types = 0 if types is None else len(np.unique(types.labels))
    return out


def walk_markdown(scores: list[WalkScore], title: str) -> str:
    """Markdown table of several profiles' :class:`WalkScore` on one scenario."""
    names = [s.profile for s in scores]
    lines = [
        f'### {title}',
        '',
        '| terrain | Table 1 c1 [W] | ' + ' | '.join(f'{n}: mean (sd) [W]' for n in names) + ' |',
        '|---|---:|' + '---:|' * len(names),
    ]
    seen = [t for t in TERRAINS if any(t in s.per_terrain for s in scores)]
    for t in sorted(seen, key=lambda t: -TABLE1[t].c1):
        cells = []
        for s in scores:
            m = s.per_terrain.get(t)
            cells.append('-' if m is None else f'{m[0]:.2f} ({m[1]:.2f})')
        lines.append(f'| {TABLE1[t].name} | {TABLE1[t].c1:.1f} | ' + ' | '.join(cells) + ' |')

    def row(label: str, fmt, values) -> str:
        return f'| {label} | | ' + ' | '.join(fmt(v) for v in values) + ' |'

    lines += [
        row(
            'rank correlation (Spearman)',
            lambda v: f'{v:.2f}',
            [s.rank_correlation for s in scores],
        ),
        row(
            'path Delta vs true optimum [%]',
            lambda v: f'{v:.2f}',
            [s.delta_percent for s in scores],
        ),
        row(
            'online vs batch model, path cost [%]',
            lambda v: f'{v:+.2f}',
            [s.online_vs_batch_percent for s in scores],
        ),
        row('terrain types (k-means + DB)', str, [s.n_types for s in scores]),
        row('training descriptors', str, [s.samples for s in scores]),
        '',
    ]
    return '\n'.join(lines)
