"""The ``trails`` scenario: labelled descriptors of simulated terrain trails, T_all and G.

Each descriptor d = (s1, s2, s3, a1, a2, c1, c2, c3) for the ``paper`` profile: d_sa
from ``core.features`` on camera-like points of one ``patch_size`` [m] cell of a terrain
strip, costs drawn from the per-cycle cost model.  Files: :mod:`.trails_io`.
See docs/design/sim.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terrain_som.core.table1 import TERRAINS, terrain_index
from terrain_som.sim.camera import CameraModel
from terrain_som.sim.robot import CostModel
from terrain_som.sim.world import (
    MATERIALS,
    TERRAIN_MODELS,
    bilinear,
    lab_to_rgb,
    make_terrain_patch,
)


def sample_cell_points(
    patch,
    cx: float,
    cy: float,
    size: float,
    range_m: float,
    rng: np.random.Generator,
    camera: CameraModel | None = None,
    cam_height: float = 0.25,
) -> tuple[np.ndarray, np.ndarray]:
    """Camera-like points (xyz (N, 3) m, rgb (N, 3) uint8) of a size x size cell at (cx, cy).

    The count follows the pixel footprint of ``camera`` seen from ``range_m`` [m] and
    ``cam_height`` [m]; each point gets the depth noise along its viewing ray, the
    material's colour noise and a lighting gain.
    """
    camera = camera or CameraModel()
    alpha = 1.0 / camera.fx  # [rad] per pixel
    sin_b = min(1.0, cam_height / range_m)
    n = int(np.clip(round(size * size * sin_b / (range_m * alpha) ** 2), 8, 800))
    x = cx + rng.uniform(-0.5, 0.5, n) * size
    y = cy + rng.uniform(-0.5, 0.5, n) * size
    z = bilinear(patch.height, patch.x0, patch.y0, patch.res, x, y)
    az = rng.uniform(0, 2 * np.pi)
    cos_b = np.sqrt(1 - sin_b**2)
    ray = np.array([cos_b * np.cos(az), cos_b * np.sin(az), -sin_b])
    sd = camera.depth_noise_a + camera.depth_noise_b * range_m**2
    xyz = np.stack([x, y, z], 1) + sd * rng.standard_normal(n)[:, None] * ray
    ix = np.clip(((x - patch.x0) / patch.res).astype(int), 0, patch.height.shape[1] - 1)
    iy = np.clip(((y - patch.y0) / patch.res).astype(int), 0, patch.height.shape[0] - 1)
    lab = patch.lab[iy, ix].astype(np.float64)
    lab[:, 0] *= 1.0 + camera.light_sd * rng.standard_normal()
    lab += rng.standard_normal(lab.shape) * MATERIALS[TERRAIN_MODELS[patch.terrain][2]].point_sd
    return xyz, lab_to_rgb(lab)


def terrain_descriptors(
    terrain: str,
    n: int,
    rng: np.random.Generator,
    patch_size: float = 0.1,
    cost_model: CostModel | None = None,
    range_m: tuple[float, float] = (0.5, 1.5),
    profile: str | None = None,
) -> np.ndarray:
    """(n, dim) descriptors of consecutive cells along one simulated trail of ``terrain``.

    ``profile`` (default ``paper``: (n, 8) d_sa + costs) chooses the features; the random
    draws do not depend on it, so every profile describes the same cells and costs.
    """
    from terrain_som.core.descriptor import get_profile
    from terrain_som.core.features import points_descriptor, points_features

    prof = get_profile(profile)
    if n < 0 or patch_size <= 0:
        raise ValueError(f'need n >= 0 and patch_size > 0, got {n}, {patch_size}')
    cost_model = cost_model or CostModel()
    nf = prof.n_features
    out = np.empty((n, prof.dim))
    if n == 0:
        return out
    margin = 0.1
    strip = make_terrain_patch(
        terrain, 0.0, 0.0, patch_size + 2 * margin, n * patch_size + 2 * margin, rng
    )
    out[:, nf:] = cost_model.draw(terrain, rng, n)
    for i in range(n):
        r = rng.uniform(*range_m)
        xyz, rgb = sample_cell_points(
            strip, margin + (i + 0.5) * patch_size, margin + 0.5 * patch_size, patch_size, r, rng
        )
        if prof.name == 'paper':
            out[i, :5] = points_descriptor(xyz, rgb)
        else:
            out[i, :nf] = prof.select(points_features(xyz, rgb))
    return out


def _split(total: int, parts: int) -> list[int]:
    base, extra = divmod(total, parts)
    return [base + (1 if i < extra else 0) for i in range(parts)]


@dataclass
class TrailsDataset:
    """Labelled trail T (n, 8) with labels, and the test set G with labels (-1 unlabelled)."""

    T: np.ndarray
    T_labels: np.ndarray
    G: np.ndarray
    G_labels: np.ndarray
    G_true: np.ndarray
    seed: int
    patch_size: float


def generate_trails(
    seed: int = 0,
    n_trail: int = 2177,
    n_test: int = 4355,
    n_test_labelled: int = 1153,
    patch_size: float = 0.1,
    profile: str | None = None,
) -> TrailsDataset:
    """T_all (the seven terrains' trails concatenated in Table 1 order) and the test set G.

    ``profile`` (default ``paper``) chooses the descriptor layout (same cells and costs).

    G holds ``n_test`` descriptors (terrain blocks in Table 1 order, from trails distinct
    from T_all) of which ``n_test_labelled`` (random, split evenly per terrain) keep
    their label; the others have label -1 but their true terrain in ``G_true``.
    """
    if not 0 <= n_test_labelled <= n_test:
        raise ValueError(f'need 0 <= n_test_labelled <= n_test, got {n_test_labelled}, {n_test}')
    rng = np.random.default_rng([seed, 10])
    t_parts, t_labels = [], []
    for t, n in zip(TERRAINS, _split(n_trail, len(TERRAINS))):
        t_parts.append(terrain_descriptors(t, n, rng, patch_size, profile=profile))
        t_labels.append(np.full(n, terrain_index(t)))
    g_parts, g_true, g_labels = [], [], []
    for t, n, m in zip(
        TERRAINS, _split(n_test, len(TERRAINS)), _split(n_test_labelled, len(TERRAINS))
    ):
        if m > n:
            raise ValueError('too many labelled test descriptors for the per-terrain split')
        g_parts.append(terrain_descriptors(t, n, rng, patch_size, profile=profile))
        g_true.append(np.full(n, terrain_index(t)))
        lab = np.full(n, -1)
        lab[rng.choice(n, m, replace=False)] = terrain_index(t)
        g_labels.append(lab)
    return TrailsDataset(
        np.concatenate(t_parts),
        np.concatenate(t_labels),
        np.concatenate(g_parts),
        np.concatenate(g_labels),
        np.concatenate(g_true),
        seed,
        patch_size,
    )
